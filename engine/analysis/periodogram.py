"""What the telluric error looks like: false-planet power, uncertainty, sensitivity, chromaticity.

Functions on a :class:`~engine.sim.result.SimulationResult` (or on plain arrays) that a
planet hunter asks of a telluric RV error, all computed from the cached per-order,
per-night RVs (docs/analysis.md):

1. **Periodogram** (:func:`periodogram`, :func:`range_periodogram`): the generalised
   Lomb-Scargle periodogram (Zechmeister & Kuerster 2009; ``astropy.timeseries.LombScargle``
   with a floating mean) of the nightly weighted RV of a range,

       P(f) = 1 - chi^2(f) / chi^2_0,   chi^2(f) = min_{c, a, b} sum_n (v_n - c - a sin 2pi f t_n
                                                               - b cos 2pi f t_n)^2,

   its strongest peak with semi-amplitude ``K = sqrt(a^2 + b^2)`` and false-alarm
   probability (Baluev 2008, white-noise null), the power and K at one year and its
   harmonics ``P = 365.25 d / k`` where BC-locked errors alias, and the best-fit 1-year
   sine (:func:`fit_sine`) to compare with planets (:func:`planet_signal`).
2. **Uncertainty of the RMS** (:func:`bootstrap_rms`, :func:`budget_uncertainty`): a
   moving-block bootstrap (Kuensch 1989) over the time-ordered nights, block length by
   the automatic rule of Politis & White (2004) with the correction of Patton, Politis &
   White (2009) (:func:`optimal_block_length`); :func:`seed_ensemble` re-runs the
   nights model with other seeds (the reference the bootstrap is tested against).
3. **Sensitivity to conditions** (:func:`sensitivity`): RMS per PWV and airmass tercile,
   OLS slopes d(RV)/d(PWV), d(RV)/d(X) with block-bootstrap standard errors, and the RMS
   a site with ``pwv_scale`` x the PWV would see, by re-weighting the nights.
4. **Chromatic index** (:func:`chromatic_index`): per night the slope of the per-order RV
   against ln(lambda) (CARMENES' CRX, Zechmeister et al. 2018) and its correlation with
   the nightly RV.

Pure numpy/scipy/astropy; no web code.  Every result is a frozen dataclass.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypedDict, Unpack

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.sim.budgets import budget
from engine.sim.result import BudgetError, SimulationResult
from engine.sim.setup.ranges import WavelengthRange

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "DAYS_PER_YEAR", "HOSTS", "Periodogram", "PeriodogramOptions", "PeriodogramPeak", "PlanetSignal",
    "SineFit", "as_mapping", "fit_sine", "nightly_series", "periodogram", "planet_signal",
    "range_periodogram",
]

FloatArray = NDArray[np.float64]

DAYS_PER_YEAR = 365.25  #: Julian year, days (the BC period)


# ----------------------------------------------------------------------------- planets


@dataclass(frozen=True)
class PlanetSignal:
    """The RV signal of a planet on a circular orbit at the habitable-zone distance.

    ``a = sqrt(L / L_sun)`` au (Earth's insolation), ``P = 2 pi sqrt(a^3 / G (M + m))`` and
    ``K = (2 pi G / P)^(1/3) m / (M + m)^(2/3)`` (edge-on, e = 0; e.g. Lovis & Fischer 2010,
    eq. 14), with astropy's IAU 2015 constants.
    """

    host: str
    mass_msun: float
    luminosity_lsun: float
    planet_mass_mearth: float
    a_au: float
    period_d: float
    k_m_s: float
    reference: str


#: Hosts of the two star presets: (mass M_sun, luminosity L_sun, what the numbers are).
HOSTS: dict[str, tuple[float, float, str]] = {
    "G2V": (1.0, 1.0, "the Sun"),
    "M2V": (0.39, 0.021, "HD 95735 (Gl 411, M2 V): M = 0.39 M_sun, L = 0.021 L_sun, approximate "
                         "literature values of the RV standard the M2V preset matches"),
}


def planet_signal(host: str = "G2V", *, mass_msun: float | None = None, luminosity_lsun: float | None = None,
                  planet_mass_mearth: float = 1.0) -> PlanetSignal:
    """Semi-amplitude and period of an Earth-mass planet in the habitable zone of ``host``.

    Parameters
    ----------
    host : str
        ``"G2V"`` (the Sun: K = 8.9 cm/s at P = 365.25 d) or ``"M2V"`` (see :data:`HOSTS`),
        or any label when ``mass_msun`` and ``luminosity_lsun`` are given.
    mass_msun, luminosity_lsun : float, optional
        Override the host's mass and luminosity.
    planet_mass_mearth : float
        Planet mass (Earth masses).
    """
    import astropy.units as u
    from astropy.constants import G, M_earth, M_sun

    if mass_msun is None or luminosity_lsun is None:
        if host not in HOSTS:
            raise BudgetError("host", host,
                              f"unknown host; choose from {list(HOSTS)} or give mass and luminosity")
        m0, l0, ref = HOSTS[host]
        mass_msun = m0 if mass_msun is None else mass_msun
        luminosity_lsun = l0 if luminosity_lsun is None else luminosity_lsun
    else:
        ref = "given mass and luminosity"
    if not (mass_msun > 0 and luminosity_lsun > 0 and planet_mass_mearth > 0):
        raise BudgetError("mass_msun", mass_msun, "mass, luminosity and planet mass must be > 0")
    a = math.sqrt(luminosity_lsun) * u.au
    mp = planet_mass_mearth * M_earth
    mtot = mass_msun * M_sun + mp
    period = (2.0 * math.pi * np.sqrt(a**3 / (G * mtot))).to(u.day)
    k = ((2.0 * math.pi * G / period) ** (1.0 / 3.0) * mp / mtot ** (2.0 / 3.0)).to(u.m / u.s)
    return PlanetSignal(host=host, mass_msun=float(mass_msun), luminosity_lsun=float(luminosity_lsun),
                        planet_mass_mearth=float(planet_mass_mearth), a_au=float(a.to_value(u.au)),
                        period_d=float(period.to_value(u.day)), k_m_s=float(k.to_value(u.m / u.s)),
                        reference=ref)


# ----------------------------------------------------------------------------- sine fit


@dataclass(frozen=True)
class SineFit:
    """Least-squares ``v = c + a sin(2 pi t / P) + b cos(2 pi t / P)`` at a fixed period.

    ``k_m_s = sqrt(a^2 + b^2)``; ``k_err_m_s`` from the white-noise covariance
    ``s^2 (A^T A)^-1``, ``s^2 = RSS / (n - 3)`` (an underestimate for correlated errors).
    """

    period_d: float
    k_m_s: float
    k_err_m_s: float
    phase_rad: float
    offset_m_s: float


def fit_sine(t_d: FloatArray, v_m_s: FloatArray, period_d: float) -> SineFit:
    """Best-fit sine of period ``period_d`` to ``v(t)`` (linear least squares, :func:`numpy.linalg.lstsq`)."""
    t, v = _finite_pair(t_d, v_m_s)
    if t.size < 4:
        raise BudgetError("nights", t.size, "need at least 4 finite nights to fit a sine")
    w = 2.0 * math.pi * t / period_d
    a = np.column_stack([np.ones_like(t), np.sin(w), np.cos(w)])
    theta, _, _, _ = np.linalg.lstsq(a, v, rcond=None)
    resid = v - a @ theta
    s2 = float(resid @ resid) / max(t.size - 3, 1)
    cov = s2 * np.linalg.pinv(a.T @ a)
    c, sa, cb = (float(x) for x in theta)
    k = math.hypot(sa, cb)
    if k > 0:
        var = (sa * sa * cov[1, 1] + cb * cb * cov[2, 2] + 2 * sa * cb * cov[1, 2]) / (k * k)
    else:
        var = 0.5 * (cov[1, 1] + cov[2, 2])
    return SineFit(period_d=float(period_d), k_m_s=k, k_err_m_s=math.sqrt(max(var, 0.0)),
                   phase_rad=math.atan2(cb, sa), offset_m_s=c)


def _finite_pair(t: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(t, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    ok = np.isfinite(t) & np.isfinite(v)
    return t[ok], v[ok]


# ----------------------------------------------------------------------------- periodogram


@dataclass(frozen=True)
class PeriodogramPeak:
    """One period of the periodogram: its power, the sine's K there and the FAP of that power."""

    period_d: float
    power: float
    k_m_s: float
    fap: float


@dataclass(frozen=True)
class Periodogram:
    """Generalised Lomb-Scargle periodogram of a nightly RV series (see module notes).

    Attributes
    ----------
    frequency_per_d, power : ndarray
        The grid (cycles per day) and the normalised power (``"standard"``: 0..1).
    best : PeriodogramPeak
        The strongest peak, its period refined between grid points.
    yearly : tuple of PeriodogramPeak
        At ``365.25 d / k``, ``k = 1..n_harmonics``.
    one_year : SineFit
        The best-fit 1-year sine.
    n_nights, baseline_d : int, float
    min_period_d, max_period_d : float
        The searched periods.
    """

    frequency_per_d: FloatArray
    power: FloatArray
    best: PeriodogramPeak
    yearly: tuple[PeriodogramPeak, ...]
    one_year: SineFit
    n_nights: int
    baseline_d: float
    min_period_d: float
    max_period_d: float

    @property
    def mimics(self) -> str:
        """"mimics a planet of K = x m/s at P = y d (FAP z)"."""
        b = self.best
        return (f"mimics a planet of K = {b.k_m_s:.3g} m/s at P = {b.period_d:.4g} d "
                f"(false-alarm probability {b.fap:.2g})")


class PeriodogramOptions(TypedDict, total=False):
    """The keyword options of :func:`periodogram` (for :func:`range_periodogram`)."""

    min_period_d: float
    max_period_d: float | None
    samples_per_peak: int
    n_harmonics: int


def periodogram(t_d: FloatArray, v_m_s: FloatArray, *, min_period_d: float = 2.0,
                max_period_d: float | None = None, samples_per_peak: int = 20,
                n_harmonics: int = 3) -> Periodogram:
    """The generalised Lomb-Scargle periodogram of ``v(t)`` and what a planet search would report.

    Parameters
    ----------
    t_d, v_m_s : ndarray
        Night times (days) and RVs (m/s); non-finite nights are dropped.
    min_period_d : float
        Shortest period searched (2 d: the Nyquist period of nightly sampling).
    max_period_d : float, optional
        Longest period; default ``1.25 max(baseline, 365.25 d)`` so the year is inside.
    samples_per_peak : int
        Grid points per peak width ``1 / baseline``; the best peak is then refined with
        :func:`scipy.optimize.minimize_scalar` between its grid neighbours.
    n_harmonics : int
        Yearly harmonics reported (``365.25 / k`` d, k = 1..n).

    Notes
    -----
    FAPs are Baluev's (2008) analytic upper bound for white noise over the searched band
    (``LombScargle.false_alarm_probability(method="baluev")``): the test a planet search
    applies.  Telluric errors are not white, which is exactly what makes a small FAP a
    false planet.
    """
    from astropy.timeseries import LombScargle
    from scipy.optimize import minimize_scalar

    t, v = _finite_pair(t_d, v_m_s)
    if t.size < 8:
        raise BudgetError("nights", t.size, "need at least 8 finite nights for a periodogram")
    baseline = float(t.max() - t.min())
    if not baseline > 0:
        raise BudgetError("nights", t.size, "all nights at one time")
    pmax = 1.25 * max(baseline, DAYS_PER_YEAR) if max_period_d is None else float(max_period_d)
    if not 0 < min_period_d < pmax:
        raise BudgetError("min_period_d", min_period_d, f"must be in (0, max_period_d={pmax:g})")
    fmin, fmax = 1.0 / pmax, 1.0 / min_period_d
    if np.ptp(v) == 0.0:  # a constant series: no power anywhere
        freq = np.linspace(fmin, fmax, 16)
        zero = PeriodogramPeak(pmax, 0.0, 0.0, 1.0)
        yearly = tuple(PeriodogramPeak(DAYS_PER_YEAR / k, 0.0, 0.0, 1.0) for k in range(1, n_harmonics + 1))
        return Periodogram(freq, np.zeros_like(freq), zero, yearly, fit_sine(t, v, DAYS_PER_YEAR),
                           int(t.size), baseline, float(min_period_d), pmax)
    ls = LombScargle(t, v, fit_mean=True, center_data=True, normalization="standard")
    df = 1.0 / (samples_per_peak * baseline)
    freq = np.arange(fmin, fmax + 0.5 * df, df)
    power = np.asarray(ls.power(freq), dtype=np.float64)
    k = int(np.argmax(power))
    lo, hi = freq[max(k - 1, 0)], freq[min(k + 1, freq.size - 1)]
    best_f, best_p = float(freq[k]), float(power[k])
    if hi > lo:
        opt = minimize_scalar(lambda f: -float(ls.power(f)), bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-6 * df})
        if -opt.fun > best_p:
            best_f, best_p = float(opt.x), float(-opt.fun)

    def fap(p: float) -> float:
        return float(np.clip(ls.false_alarm_probability(p, method="baluev", minimum_frequency=fmin,
                                                        maximum_frequency=fmax), 0.0, 1.0))

    def peak(f: float, p: float) -> PeriodogramPeak:
        return PeriodogramPeak(period_d=1.0 / f, power=p, k_m_s=fit_sine(t, v, 1.0 / f).k_m_s, fap=fap(p))

    yearly = tuple(peak(k_ / DAYS_PER_YEAR, float(ls.power(k_ / DAYS_PER_YEAR)))
                   for k_ in range(1, n_harmonics + 1))
    for a in (freq, power):
        a.setflags(write=False)
    return Periodogram(frequency_per_d=freq, power=power, best=peak(best_f, best_p), yearly=yearly,
                       one_year=fit_sine(t, v, DAYS_PER_YEAR), n_nights=int(t.size), baseline_d=baseline,
                       min_period_d=float(min_period_d), max_period_d=pmax)


def nightly_series(result: SimulationResult, wr: WavelengthRange, method: str, *,
                   snr_weights: float = 400.0) -> FloatArray:
    """The weighted nightly RV of ``method`` over ``wr`` (:func:`engine.sim.budget`'s ``v_n``).

    Raises
    ------
    BudgetError
        ``method`` is not in the result, or ``wr`` holds no order centre (field ``range``).
    """
    (row,) = budget(result, [wr], snr_weights=snr_weights, methods=[method])
    if row.n_orders == 0:
        raise BudgetError("range", wr.id, "holds no order centre of this simulation; widen it")
    return np.asarray(row.nightly_rv_m_s[method], dtype=np.float64)


def range_periodogram(result: SimulationResult, wr: WavelengthRange, method: str, *,
                      snr_weights: float = 400.0, **kw: Unpack[PeriodogramOptions]) -> Periodogram:
    """:func:`periodogram` of the nightly weighted RV of ``method`` over ``wr`` (times: night day)."""
    v = nightly_series(result, wr, method, snr_weights=snr_weights)
    return periodogram(np.asarray(result.night_day, dtype=np.float64), v, **kw)


# ----------------------------------------------------------------------------- block bootstrap


# ----------------------------------------------------------------------------- sensitivity


# ----------------------------------------------------------------------------- chromatic index


def as_mapping(obj: DataclassInstance | type[DataclassInstance]) -> Mapping[str, object]:
    """A frozen result as plain values (tuples, floats; arrays as lists) for JSON layers."""
    import dataclasses

    out: dict[str, object] = {}
    for f in dataclasses.fields(obj):
        val = getattr(obj, f.name)
        if dataclasses.is_dataclass(val):
            out[f.name] = as_mapping(val)
        elif isinstance(val, np.ndarray):
            out[f.name] = val.tolist()
        elif isinstance(val, tuple) and val and dataclasses.is_dataclass(val[0]):
            out[f.name] = [as_mapping(v) for v in val]
        else:
            out[f.name] = val
    return out
