"""Optical tellurics (382-927 nm) against molecfit per-species transmissions.

The reference spectra are molecfit/LBLRTM syntheses of a standard atmosphere, one file
per species (H2O alone, O2 alone), vacuum wavelengths sampled uniformly in
ln(lambda) at step 2.5e-6 (0.75 km/s); their airmass, water column and instrument
profile are not recorded.  What can be compared without those numbers:

- **line positions**: offsets (reference - this engine, km/s) of isolated lines, from
  the vertex of a parabola through each line's core (:func:`line_offsets_km_s`) and
  from the centre of a Gaussian fitted to it (:func:`gaussian_line_profiles`);
- **line shapes**: the FWHM of a Gaussian fitted to each isolated line, against the
  line's depth, in both spectra; a curve of growth in which widths rise with depth
  (saturation), so a width mismatch that depends on depth separates the line shape
  (pressure and Doppler widths) from the instrument;
- **band depths at a matched airmass**: O2 is well mixed, so one scale of the zenith
  optical depth (the airmass times the ratio of the two atmospheres' O2 columns),
  fitted in the A band, must reproduce the B and gamma bands' equivalent widths
  ``W = integral (1 - T) dlambda``; their ratio tests the bands' relative line
  strengths and temperature dependence.  Water has a free column per atmosphere, so
  the per-band water scales must agree among the 720, 820 and 900 nm bands.

Each band is fitted with :func:`fit_scale_and_resolution`: the optical-depth scale
and the resolving power of a Gaussian instrument profile (the reference turns out to
be convolved to R ~ 100,000: see ``docs/validation_tellurics.md``).

References: Smette et al. 2015, A&A 576, A77 (molecfit); Clough et al. 2005, JQSRT 91,
233 (LBLRTM); Gordon et al. 2022, JQSRT 277, 107949 (HITRAN2020).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import curve_fit, minimize_scalar
from scipy.signal import find_peaks

from engine.atmosphere.lsf import FWHM_PER_SIGMA, convolve_resolving_power
from engine.atmosphere.validation import FitResult, fit_model, line_offsets_km_s
from engine.constants import C_KM_S
from engine.data.layout import DataDir
from engine.grid import LogGrid

__all__ = [
    "OPTICAL_BANDS",
    "BandFit",
    "LineProfiles",
    "O2Matched",
    "OpticalBand",
    "OpticalComparison",
    "ScaleFit",
    "ScaledModel",
    "depth_ratio_vs_elower",
    "equivalent_width_nm",
    "fit_scale_and_resolution",
    "gaussian_line_profiles",
    "model_at_scale",
    "molecfit_band",
    "molecfit_optical",
    "read_molecfit_fits",
    "unmatched_lines_nm",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OpticalBand:
    """One absorption band of one species (vacuum nm)."""

    name: str
    species: str
    min_nm: float
    max_nm: float


#: the bands of the comparison: O2 gamma, B, A and the 720, 820, 900 nm water bands
#: (the reference ends at 927.4 nm)
OPTICAL_BANDS: tuple[OpticalBand, ...] = (
    OpticalBand("O2 gamma", "o2", 626.0, 634.0),
    OpticalBand("O2 B", "o2", 686.0, 695.0),
    OpticalBand("O2 A", "o2", 759.0, 772.0),
    OpticalBand("H2O 720", "h2o", 714.0, 734.0),
    OpticalBand("H2O 820", "h2o", 810.0, 836.0),
    OpticalBand("H2O 900", "h2o", 890.0, 927.0),
)


def read_molecfit_fits(path: Path) -> tuple[FloatArray, FloatArray]:
    """A molecfit transmission (binary table, ``wave`` or ``lambda`` vacuum Angstrom, ``flux``) -> nm, T.

    The wavelengths are stored as float32 (a rounding of ~0.036 km/s at 760 nm, random
    from sample to sample); when they follow a uniform ln(lambda) step to within half
    a rounding unit, they are replaced by that exact progression.
    """
    from astropy.io import fits

    with fits.open(path) as hdul:
        table = hdul["SPECTRUM"].data if "SPECTRUM" in hdul else hdul[1].data
        wave = np.asarray(table["wave" if "wave" in table.names else "lambda"], dtype=np.float64)
        flux = np.asarray(table["flux"], dtype=np.float64)
    order = np.argsort(wave)
    wave, flux = wave[order], flux[order]
    i = np.arange(wave.size, dtype=np.float64)
    coef = np.polyfit(i, np.log(wave), 1)
    exact = np.exp(np.polyval(coef, i))
    ulp = np.spacing(wave.astype(np.float32)).astype(np.float64)
    if np.all(np.abs(exact - wave) <= ulp):
        wave = exact
    return wave / 10.0, flux


def equivalent_width_nm(wavelength_nm: FloatArray, transmission: FloatArray) -> float:
    """``W = integral (1 - T) dlambda`` (nm), trapezoidal rule on the samples."""
    return float(np.trapezoid(1.0 - np.asarray(transmission), np.asarray(wavelength_nm)))


def fit_scale_and_resolution(
    grid: LogGrid,
    tau: FloatArray,
    wavelength_nm: FloatArray,
    observed: FloatArray,
    *,
    resolving_power: float | None = None,
    r_bounds: tuple[float, float] = (30_000.0, 1_000_000.0),
) -> ScaleFit:
    """Fit ``T = K_R exp(-a tau)`` to ``observed``: the scale ``a`` and the resolving power ``R``.

    The inner least-squares fit of ``a`` at fixed R is :func:`fit_model`; the outer
    search is Brent's bounded minimisation of the residual RMS over ``ln R`` (skipped
    when ``resolving_power`` is given: then only ``a`` is fitted).

    Returns
    -------
    dict
        ``scale``, ``resolving_power``, ``rms`` (fraction of the continuum), ``fit``
        (the :class:`~engine.atmosphere.validation.FitResult` at the optimum).
    """
    taus = {"s": np.asarray(tau, dtype=np.float64)}

    def at(log_r: float) -> FitResult:
        return fit_model(grid, taus, wavelength_nm, observed, resolving_power=math.exp(log_r),
                         groups={"scale": ("s",)}, start={"scale": 1.0})

    if resolving_power is None:
        best = minimize_scalar(lambda lr: at(lr).rms, bounds=tuple(math.log(r) for r in r_bounds),
                               method="bounded", options={"xatol": 1e-3})
        log_r = float(best.x)
    else:
        log_r = math.log(resolving_power)
    fit = at(log_r)
    return {"scale": fit.params["scale"], "resolving_power": math.exp(log_r), "rms": fit.rms, "fit": fit}


class ScaleFit(TypedDict):
    """:func:`fit_scale_and_resolution`: the fitted scale and resolving power, the fit there."""

    scale: float
    resolving_power: float
    #: residual RMS, fraction of the continuum
    rms: float
    fit: FitResult


class ScaledModel(TypedDict):
    """What :func:`model_at_scale` reads of a band's result (a :class:`BandFit` holds it)."""

    grid: LogGrid
    #: zenith optical depth of the species on ``grid``
    tau: FloatArray
    wavelength_nm: FloatArray
    resolving_power: float


class BandFit(TypedDict):
    """One band of :func:`molecfit_band`: the fit, line positions, shapes and depths."""

    scale: float
    resolving_power: float
    rms: float
    resolving_power_free: float
    correlation: float
    unmatched_nm: FloatArray
    offsets_km_s: FloatArray
    profiles: LineProfiles
    temperature: dict[str, float]
    ew_ref_nm: float
    ew_model_nm: float
    grid: LogGrid
    tau: FloatArray
    wavelength_nm: FloatArray
    reference: FloatArray
    model: FloatArray


class O2Matched(TypedDict):
    """An O2 band's equivalent widths at the A band's scale (:func:`molecfit_optical`)."""

    ew_ref_nm: float
    ew_model_nm: float
    ew_ratio: float
    scale_over_a: float


class OpticalComparison(TypedDict):
    """:func:`molecfit_optical`: every band at the reference band's resolving power."""

    resolving_power: float
    bands: dict[str, BandFit]
    o2_with_cia: dict[str, BandFit]
    o2_matched: dict[str, O2Matched]


def unmatched_lines_nm(wavelength_nm: FloatArray, reference: FloatArray, model: FloatArray, *,
                       threshold: float = 0.05) -> FloatArray:
    """Reference absorption the model lacks: minima of ``model - reference`` deeper than ``threshold``.

    Returns the wavelengths (nm) of local maxima of ``model - reference`` above
    ``threshold`` (lines in the reference absent or much weaker in the model).
    """
    excess = np.asarray(model) - np.asarray(reference)
    peaks, _ = find_peaks(excess, height=threshold, distance=5)
    return np.asarray(np.asarray(wavelength_nm, dtype=np.float64)[peaks], dtype=np.float64)


@dataclass(frozen=True)
class LineProfiles:
    """Gaussian fits ``T = c - d exp(-(v - v0)^2 / 2 s^2)`` to isolated lines, both spectra.

    Attributes
    ----------
    centre_nm : ndarray
        Model line centre (nm).
    depth_ref, depth_model : ndarray
        Fitted depths ``d``.
    fwhm_ref_km_s, fwhm_model_km_s : ndarray
        Fitted FWHM ``2 sqrt(2 ln 2) s``.
    offset_km_s : ndarray
        ``v0_ref - v0_model``.
    """

    centre_nm: FloatArray
    depth_ref: FloatArray
    depth_model: FloatArray
    fwhm_ref_km_s: FloatArray
    fwhm_model_km_s: FloatArray
    offset_km_s: FloatArray

    @property
    def width_ratio(self) -> FloatArray:
        """``fwhm_ref / fwhm_model`` per line."""
        return self.fwhm_ref_km_s / self.fwhm_model_km_s


def _gauss(v: FloatArray, d: float, v0: float, s: float, c: float) -> FloatArray:
    return c - d * np.exp(-0.5 * ((v - v0) / s) ** 2)


def gaussian_line_profiles(
    wavelength_nm: FloatArray,
    reference: FloatArray,
    model: FloatArray,
    *,
    min_depth: float = 0.03,
    max_depth: float = 0.95,
    half_width_km_s: float = 4.0,
    isolation_km_s: float = 8.0,
) -> LineProfiles:
    """Fit a Gaussian to each isolated model line in both spectra (same pixels).

    A line is a local minimum of ``model`` of depth in ``[min_depth, max_depth]`` with
    prominence >= ``min_depth`` and no other minimum deeper than 2 % within
    ``isolation_km_s``; the fit uses the pixels within ``half_width_km_s`` of it.
    Fits that fail, give a depth outside (0, 1], move the centre out of the window or
    are wider than the window (blends) are dropped.
    """
    x = np.log(np.asarray(wavelength_nm, dtype=np.float64))
    ref = np.asarray(reference, dtype=np.float64)
    mod = np.asarray(model, dtype=np.float64)
    dv = float(np.median(np.diff(x))) * C_KM_S
    hw = max(3, round(half_width_km_s / dv))
    iso = max(hw, round(isolation_km_s / dv))
    peaks, _ = find_peaks(1.0 - mod, height=(min_depth, max_depth), prominence=min_depth)
    minor, _ = find_peaks(1.0 - mod, height=0.02)
    rows = []
    for p in peaks:
        if p - iso < 0 or p + iso >= x.size:
            continue
        if np.any((np.abs(minor - p) <= iso) & (minor != p)):
            continue
        sl = slice(p - hw, p + hw + 1)
        v = (x[sl] - x[p]) * C_KM_S
        fits = []
        for y in (ref[sl], mod[sl]):
            try:
                popt, _ = curve_fit(_gauss, v, y, p0=[1.0 - y[hw], 0.0, 1.5, 1.0], maxfev=2000)
            except (RuntimeError, ValueError):
                break
            d, v0, s, _c = popt
            if not (0.0 < d <= 1.0 and abs(v0) < half_width_km_s and 0.0 < abs(s) * FWHM_PER_SIGMA
                    < 2.0 * half_width_km_s):  # a line, inside the window, not wider than it
                break
            fits.append((d, v0, abs(s) * FWHM_PER_SIGMA))
        if len(fits) == 2:
            (d_ref, v_ref, w_ref), (d_mod, v_mod, w_mod) = fits
            rows.append((math.exp(x[p]), d_ref, d_mod, w_ref, w_mod, v_ref - v_mod))
    a = np.array(rows, dtype=np.float64).reshape(-1, 6)
    return LineProfiles(*(a[:, k].copy() for k in range(6)))


def depth_ratio_vs_elower(data: DataDir, species: str, profiles: LineProfiles, *,
                          max_depth: float = 0.5) -> dict[str, float]:
    """Slope of ``ln(depth_ref / depth_model)`` against the line's lower-state energy E''.

    For unsaturated lines the depth scales with the line strength, whose temperature
    dependence is ``exp(-c2 E'' / T)`` (:mod:`engine.atmosphere.hitran`), so two
    atmospheres whose effective temperatures differ give
    ``ln(S_ref / S_model) = const - c2 E'' (1/T_ref - 1/T_model)``: a positive slope
    means a warmer reference.  Each fitted line takes the E'' of the strongest line of
    the species within 1 km/s of its centre; lines deeper than ``max_depth`` (whose
    depth no longer scales with strength) are left out.

    Returns
    -------
    dict
        ``slope_per_cm1``, ``correlation``, ``n_lines``, ``delta_inv_t`` (1/T_ref -
        1/T_model, 1/K) and the range ``elower_min``/``elower_max`` (cm-1).
    """
    from engine.atmosphere.synthesis import species_lines
    from engine.constants import C2_CM_K

    c = profiles.centre_nm
    if c.size == 0:
        return {"slope_per_cm1": math.nan, "correlation": math.nan, "n_lines": 0, "delta_inv_t": math.nan,
                "elower_min": math.nan, "elower_max": math.nan}
    lines = species_lines(data, species, 1e7 / (c.max() + 1.0), 1e7 / (c.min() - 1.0))
    wl = 1e7 / lines.nu
    elower = np.full(c.size, np.nan)
    for k, centre in enumerate(c):
        near = np.flatnonzero(np.abs(wl - centre) < centre / C_KM_S)
        if near.size:
            elower[k] = lines.elower[near[np.argmax(lines.sw[near])]]
    y = np.log(profiles.depth_ref / profiles.depth_model)
    ok = np.isfinite(elower) & np.isfinite(y) & (profiles.depth_model < max_depth)
    if ok.sum() < 3:
        return {"slope_per_cm1": math.nan, "correlation": math.nan, "n_lines": int(ok.sum()),
                "delta_inv_t": math.nan, "elower_min": math.nan, "elower_max": math.nan}
    slope, _ = np.polyfit(elower[ok], y[ok], 1)
    return {"slope_per_cm1": float(slope), "correlation": float(np.corrcoef(elower[ok], y[ok])[0, 1]),
            "n_lines": int(ok.sum()), "delta_inv_t": float(-slope / C2_CM_K),
            "elower_min": float(elower[ok].min()), "elower_max": float(elower[ok].max())}


def molecfit_band(data: DataDir, band: OpticalBand, wavelength_nm: FloatArray, transmission: FloatArray, *,
                  site: str = "kitt_peak", month: int = 1, cia: bool = True,
                  resolving_power: float | None = None, pad_nm: float = 1.0) -> BandFit:
    """One band: synthesis of ``band.species`` for ``site``/``month``, fitted to the reference.

    ``cia=False`` removes the collision-induced and other continua of the species
    from the synthesis (lines only), to test whether the reference contains them.
    ``resolving_power`` fixes the instrument profile (else it is fitted); the free
    fit's value is returned as ``resolving_power_free`` either way.

    Returns
    -------
    dict
        ``scale``, ``resolving_power``, ``resolving_power_free``, ``rms``,
        ``correlation`` (Pearson of the transmissions at the fit),
        ``unmatched_nm`` (:func:`unmatched_lines_nm`), ``offsets_km_s`` (parabola vertices),
        ``profiles`` (:class:`LineProfiles`), ``temperature``
        (:func:`depth_ratio_vs_elower`), ``ew_ref_nm``, ``ew_model_nm``
        (at the fitted scale), ``grid``, ``tau`` (zenith optical depth of the species),
        ``wavelength_nm``, ``reference`` and ``model``.
    """
    from engine.atmosphere.continua import continuum_optical_depth, load_continua
    from engine.atmosphere.synthesis import AtmosphereSpec, site_layers, synthesize

    sel = (wavelength_nm > band.min_nm) & (wavelength_nm < band.max_nm)
    wl, ref = wavelength_nm[sel], transmission[sel]
    grid = LogGrid.covering(band.min_nm - pad_nm, band.max_nm + pad_nm)
    spec = AtmosphereSpec(site, month)
    tau_all, _ = synthesize(data, spec, grid, species=(band.species,))
    tau = tau_all[band.species]
    if not cia:
        cont = continuum_optical_depth(load_continua(data.raw("lblrtm_continua")), site_layers(data, spec),
                                       grid.wavelength_nm())
        tau = tau - cont.get(band.species, 0.0)
    free = fit_scale_and_resolution(grid, tau, wl, ref)
    fit = free if resolving_power is None else fit_scale_and_resolution(grid, tau, wl, ref,
                                                                        resolving_power=resolving_power)
    model = fit["fit"].model
    return {
        "scale": fit["scale"], "resolving_power": fit["resolving_power"], "rms": fit["rms"],
        "resolving_power_free": free["resolving_power"],
        "correlation": float(np.corrcoef(ref, model)[0, 1]),
        "unmatched_nm": unmatched_lines_nm(wl, ref, model),
        "offsets_km_s": line_offsets_km_s(wl, ref, model, min_depth=0.05, max_depth=0.9),
        "profiles": (prof := gaussian_line_profiles(wl, ref, model)),
        "temperature": depth_ratio_vs_elower(data, band.species, prof),
        "ew_ref_nm": equivalent_width_nm(wl, ref),
        "ew_model_nm": equivalent_width_nm(wl, model),
        "grid": grid, "tau": tau, "wavelength_nm": wl, "reference": ref, "model": model,
    }


def model_at_scale(result: ScaledModel, scale: float) -> FloatArray:
    """The band's synthesis at optical-depth scale ``scale``, at the fitted R, on the reference pixels."""
    grid: LogGrid = result["grid"]
    conv = convolve_resolving_power(np.exp(-scale * result["tau"]), result["resolving_power"], grid.step)
    out = np.interp(np.log(result["wavelength_nm"]), grid.ln_wavelength(), conv)
    return np.asarray(out, dtype=np.float64)


def molecfit_optical(data: DataDir, h2o_path: Path, o2_path: Path, *, site: str = "kitt_peak", month: int = 1,
                     bands: tuple[OpticalBand, ...] = OPTICAL_BANDS,
                     reference_band: str = "O2 B") -> OpticalComparison:
    """Every band, at one instrument profile, and the O2 band depths at the A band's airmass.

    The resolving power of the reference is fitted in ``reference_band`` (O2 B: no
    continuum, unsaturated cores, no missing lines) and held for every band, so the
    line widths compare the line shapes, not a per-band instrument.  O2 is compared
    as lines only (the reference holds no O2-O2 collision-induced absorption: the
    gamma band's residual drops six-fold without it, see ``docs/validation_tellurics.md``);
    the fits with the continua are kept in ``o2_with_cia``.

    Returns
    -------
    dict
        ``resolving_power`` (of the reference band), ``bands`` ({name:
        :func:`molecfit_band` result}), ``o2_with_cia`` ({O2 band: result with the
        continua}), ``o2_matched`` ({O2 band: ``ew_ref_nm``, ``ew_model_nm`` (at the A
        band's scale), ``ew_ratio``, ``scale_over_a``}).
    """
    ref = {"h2o": read_molecfit_fits(h2o_path), "o2": read_molecfit_fits(o2_path)}
    by_name = {b.name: b for b in bands}
    rb = by_name[reference_band]
    r_ref = molecfit_band(data, rb, *ref[rb.species], site=site, month=month, cia=False)["resolving_power"]
    out: OpticalComparison = {"resolving_power": r_ref, "bands": {}, "o2_with_cia": {}, "o2_matched": {}}
    for b in bands:
        out["bands"][b.name] = molecfit_band(data, b, *ref[b.species], site=site, month=month,
                                             cia=b.species != "o2", resolving_power=r_ref)
        if b.species == "o2":
            out["o2_with_cia"][b.name] = molecfit_band(data, b, *ref["o2"], site=site, month=month, cia=True,
                                                       resolving_power=r_ref)
    if "O2 A" in out["bands"]:
        scale_a = out["bands"]["O2 A"]["scale"]
        for b in bands:
            if b.species != "o2":
                continue
            r = out["bands"][b.name]
            ew_model = equivalent_width_nm(r["wavelength_nm"], model_at_scale(r, scale_a))
            out["o2_matched"][b.name] = {
                "ew_ref_nm": r["ew_ref_nm"], "ew_model_nm": ew_model, "ew_ratio": r["ew_ref_nm"] / ew_model,
                "scale_over_a": r["scale"] / scale_a,
            }
    return out
