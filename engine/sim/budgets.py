"""Caveats of a budget that follow from where the telluric templates come from.

Beyond 1.8 um the products take CH4 and CO2 (and N2O over all of 1.4-2.5 um) from one
NASA PSG per-species transmittance, scaled to each site by a column factor
(:mod:`engine.atmosphere.psg`): ``tau_s^site = k_s^site tau_s^PSG``.  The true
(``site``) and the mismatched (``mismatch_site``, the "K-profile") templates of those
species are therefore the same spectrum times two numbers: no line-shape difference,
only a depth scale ``k^site / k^mismatch``.  The forward model fits one scale per
species (``alpha_s``, for species deeper than ``microtelluric_depth``), which absorbs
that ratio exactly, so ``forward_model_mismatch`` carries no CH4/CO2/N2O mismatch there,
and ``ccf_division_mismatch`` sees only their depth error.  A budget over such ranges
says so in its warnings: the mismatch methods there measure the H2O, O2 and other
species' mismatch, not these three.

Products built on the HITRAN line-by-line route (``telluric-rv data fetch-hitran``;
:mod:`engine.atmosphere.hitran_online`) synthesise those species from their lines at
each site's layers over the fetched range: the result's data provenance then names
the line files (``hitran_lines/<species>/<lo>-<hi>nm``), and the caveat is limited to
what PSG still serves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import SupportsFloat

import numpy as np
from numpy.typing import NDArray

from engine.atmosphere.hitran_online import parse_line_checksum_key
from engine.atmosphere.psg import PSG_RANGE_NM, PSG_SPECIES
from engine.sim.config import SimulationConfig
from engine.sim.result import BudgetError, SimulationResult, _rms
from engine.sim.setup.orders import centres_in_range
from engine.sim.setup.ranges import WavelengthRange

FloatArray = NDArray[np.float64]

__all__ = [
    "MISMATCH_METHODS", "MethodBudget", "RangeBudget", "budget", "dry_species_warnings",
    "finite_or_none", "orders_in_range", "psg_species_ranges", "residual_vs_depth",
]

#: the methods whose templates come from the mismatch site
MISMATCH_METHODS: tuple[str, ...] = ("ccf_division_mismatch", "forward_model_mismatch")


def psg_species_ranges(data_checksums: Mapping[str, str] | None = None) -> dict[str, tuple[float, float]]:
    """Vacuum nm range over which each species' optical depth is PSG's (scaled per site).

    With ``data_checksums`` naming fetched HITRAN line files (``hitran_lines/...``),
    their ranges are taken out: a species they cover entirely is absent; one covered
    at one end keeps the rest; one covered in the middle keeps its whole range (the
    caveat stays, conservatively).
    """
    lo, hi = PSG_RANGE_NM
    spans = {s: (max(lo, start), hi) for s, start in PSG_SPECIES.items()}
    for key in data_checksums or {}:
        parsed = parse_line_checksum_key(str(key))
        if parsed is None or parsed[0] not in spans:
            continue
        s, a, b = parsed
        p0, p1 = spans[s]
        if a <= p0 and b >= p1:
            del spans[s]
        elif a <= p0 < b:
            spans[s] = (b, p1)
        elif a < p1 <= b:
            spans[s] = (p0, a)
    return spans


def dry_species_warnings(config: SimulationConfig, ranges: Sequence[WavelengthRange], *,
                         data_checksums: Mapping[str, str] | None = None,
                         methods: Sequence[str] | None = None) -> tuple[str, ...]:
    """Warnings for the ranges whose CH4/CO2/N2O templates are one PSG spectrum rescaled.

    Parameters
    ----------
    config : SimulationConfig
        ``species``, ``site``, ``mismatch_site``, ``include_tellurics``, ``methods``.
    ranges : sequence of WavelengthRange
        The budget's ranges (``id``, ``min_nm``, ``max_nm``).
    data_checksums : mapping, optional
        The result's data provenance (product id -> sha256).  The caveat is about the
        built telluric products: with other inputs (analytic, user spectra: no
        ``tellurics/...`` product among the checksums) it does not apply.  ``None``
        assumes the products.
    methods : sequence of str, optional
        The methods reported (default ``config.methods``); without a mismatch method
        there is nothing to warn about.

    Returns
    -------
    tuple of str
        One warning per distinct set of affected species, naming its ranges.
    """
    chosen = tuple(methods) if methods is not None else tuple(config.methods)
    mism = [m for m in MISMATCH_METHODS if m in chosen]
    if not mism or not config.include_tellurics or config.site == config.mismatch_site:
        return ()
    if data_checksums is not None and not any(str(k).startswith("tellurics/") for k in data_checksums):
        return ()
    spans = {s: r for s, r in psg_species_ranges(data_checksums).items() if s in config.species}
    groups: dict[tuple[str, ...], list[str]] = {}
    for r in ranges:
        hit = tuple(s for s, (lo, hi) in spans.items() if r.max_nm > lo and r.min_nm < hi)
        if hit:
            groups.setdefault(hit, []).append(str(r.id))
    out = []
    for species, names in groups.items():
        by_onset: dict[float, list[str]] = {}
        for sp in species:
            by_onset.setdefault(spans[sp][0], []).append(sp.upper())
        where = " and ".join(f"{' and '.join(v)} beyond {k:g} nm" for k, v in sorted(by_onset.items(),
                                                                                     reverse=True))
        them = "it" if len(species) == 1 else "them"
        others = [s.upper() for s in config.species if s not in species]
        rest = f", only that of {', '.join(others)}" if others else ""
        parts = []
        if "forward_model_mismatch" in mism:
            parts.append("forward_model_mismatch absorbs that scale exactly in its fitted species scales "
                         "(species deeper than microtelluric_depth)")
        if "ccf_division_mismatch" in mism:
            parts.append("ccf_division_mismatch sees only that depth error")
        out.append(
            f"ranges {', '.join(names)}: {where} {'comes' if len(species) == 1 else 'come'} from one PSG "
            "transmittance scaled per site, so for "
            f"{them} the mismatched templates ({config.mismatch_site}) differ from the true atmosphere "
            f"({config.site}) only by a depth scale: {'; '.join(parts)}. The mismatch budgets there hold no "
            f"line-shape mismatch of {' or '.join(s.upper() for s in species)}{rest}."
        )
    return tuple(out)


@dataclass(frozen=True)
class MethodBudget:
    """A range's telluric RV error for one method (m/s)."""

    rms_m_s: float
    p95_range_m_s: float


@dataclass(frozen=True)
class RangeBudget:
    """The budget of one wavelength range.

    Attributes
    ----------
    name, min_nm, max_nm : range identity
    n_orders : int
        Orders whose centre lies in the range.
    photon_limited_m_s : float
        Photon limit of those orders combined at ``snr_photon``.
    methods : mapping method -> MethodBudget
    nightly_rv_m_s : mapping method -> ndarray (n_nights,)
        The weighted nightly RVs.
    """

    name: str
    min_nm: float
    max_nm: float
    n_orders: int
    photon_limited_m_s: float
    methods: Mapping[str, MethodBudget]
    nightly_rv_m_s: Mapping[str, FloatArray]


def finite_or_none(x: SupportsFloat) -> float | None:
    """``float(x)``, or ``None`` where it is not finite: for JSON outputs, which have no NaN."""
    v = float(x)
    return v if math.isfinite(v) else None


def orders_in_range(result: SimulationResult, min_nm: float, max_nm: float) -> NDArray[np.intp]:
    """Indices of the orders whose centre lies in ``[min_nm, max_nm]`` (:func:`centres_in_range`)."""
    return centres_in_range(result.order_center_nm, min_nm, max_nm)


def budget(
    result: SimulationResult,
    ranges: Sequence[WavelengthRange],
    *,
    snr_photon: float = 100.0,
    snr_weights: float = 400.0,
    methods: Sequence[str] | None = None,
    snr_per_order: Sequence[float] | FloatArray | None = None,
) -> list[RangeBudget]:
    """Error budgets of wavelength ranges from a simulation result (see module notes).

    Parameters
    ----------
    result : SimulationResult
    ranges : sequence of WavelengthRange
    snr_photon : float
        Continuum SNR per pixel of the reported photon limit (fiducial 100).
    snr_weights : float
        Continuum SNR per pixel of the photon term in the order weights (fiducial 400).
    methods : sequence of str, optional
        Subset of the result's methods (default all).
    snr_per_order : array_like (n_orders,), optional
        Continuum SNR per pixel of each order (e.g. ``engine.trade.exposure.snr_per_order``
        for a magnitude and exposure); when given it replaces ``snr_photon`` in the photon
        limit, ``(sum_i (sigma_ph,i(1) / SNR_i)^-2)^(-1/2)``.  The weights keep ``snr_weights``.

    Returns
    -------
    list of RangeBudget
        One per range, in order.  A range holding no order centre gets
        ``n_orders = 0`` and NaN figures.

    Raises
    ------
    BudgetError
        Non-positive SNR or a method the result lacks.
    """
    if not snr_photon > 0.0:
        raise BudgetError("snr_photon", snr_photon, "must be > 0 (SNR per pixel)")
    if not snr_weights > 0.0:
        raise BudgetError("snr_weights", snr_weights, "must be > 0 (SNR per pixel)")
    names = tuple(methods) if methods is not None else result.methods
    for m in names:
        result._method(m)
    sig_w2 = (result.photon_sigma_snr1_m_s / snr_weights) ** 2
    if snr_per_order is None:
        sig_p = result.photon_sigma_snr1_m_s / snr_photon
    else:
        snr_i = np.asarray(snr_per_order, dtype=np.float64)
        if snr_i.shape != (result.n_orders,) or not np.all(snr_i > 0.0):
            raise BudgetError("snr_per_order", snr_i.shape, f"give {result.n_orders} SNRs, all > 0")
        sig_p = result.photon_sigma_snr1_m_s / snr_i
    rms = {m: result.rms_m_s(m) for m in names}
    about = result.config.rms_about
    out: list[RangeBudget] = []
    for r in ranges:
        idx = orders_in_range(result, r.min_nm, r.max_nm)
        mb: dict[str, MethodBudget] = {}
        nightly: dict[str, FloatArray] = {}
        if idx.size == 0:
            for m in names:
                mb[m] = MethodBudget(math.nan, math.nan)
                nightly[m] = np.full(result.n_nights, np.nan)
            out.append(RangeBudget(r.id, r.min_nm, r.max_nm, 0, math.nan, mb, nightly))
            continue
        with np.errstate(divide="ignore"):
            photon = float(1.0 / math.sqrt(float(np.sum(1.0 / sig_p[idx] ** 2))))
        for m in names:
            mb[m], nightly[m] = _weighted_nightly(result.rv_m_s[m][:, idx], rms[m][idx], sig_w2[idx], about)
        out.append(RangeBudget(r.id, r.min_nm, r.max_nm, int(idx.size), photon, mb, nightly))
    return out


def _weighted_nightly(rv: FloatArray, rms: FloatArray, sig_w2: FloatArray, about: str
                      ) -> tuple[MethodBudget, FloatArray]:
    """One method's nightly RV over a range's orders and its RMS / 95 % range.

    ``v_n = sum_i w_i rv_ni / sum_i w_i`` with ``w_i = 1 / (sigma_w,i^2 + RMS_i^2)`` over
    the night's finite orders (an order of NaN RMS weighs 0).
    """
    rm = np.nan_to_num(rms, nan=np.inf)
    w = 1.0 / (sig_w2 + rm * rm)
    ok = np.isfinite(rv)
    if ok.all():
        v = rv @ (w / w.sum())
    else:
        ww = np.where(ok, w[None, :], 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = (np.where(ok, rv, 0.0) * ww).sum(axis=1) / ww.sum(axis=1)
    v.setflags(write=False)
    fin = v[np.isfinite(v)]
    if fin.size == 0:
        return MethodBudget(math.nan, math.nan), v
    lo, hi = np.percentile(fin, [2.5, 97.5])
    return MethodBudget(float(_rms(fin, about)), float(hi - lo)), v


def residual_vs_depth(result: SimulationResult, method: str = "forward_model_mismatch",
                      min_nm: float | None = None, max_nm: float | None = None
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Forward-model flux residual RMS per bin of telluric depth (figure 8).

    Returns
    -------
    centers, rms, count : ndarray (50,)
        Bin centres of the true LSF-convolved telluric depth ``1 - K T``, the RMS of
        the flux residual (data minus best-fit model, continuum units) of all pixels
        and nights in the bin, and the number of pixel-nights (NaN RMS where empty).
    """
    key = f"resid_sumsq__{method}"
    if key not in result.extras:
        raise BudgetError("method", method, "no forward-model residuals for it in this result")
    sel = slice(None) if min_nm is None and max_nm is None else orders_in_range(
        result, min_nm if min_nm is not None else 0.0, max_nm if max_nm is not None else np.inf)
    s = np.asarray(result.extras[key])[sel].sum(axis=0)
    n = np.asarray(result.extras["resid_count"])[sel].sum(axis=0)
    e = np.asarray(result.extras["resid_depth_edges"])
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(n > 0, np.sqrt(s / np.where(n > 0, n, 1.0)), np.nan)
    return 0.5 * (e[1:] + e[:-1]), rms, n
