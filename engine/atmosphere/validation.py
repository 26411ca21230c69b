"""Comparisons of the synthesis with spectra this project did not compute.

Pure functions used by the validation tests and ``bench/plot_validation_tellurics.py``:

- :func:`read_ipac` reads a TAPAS IPAC table (header keywords ``\\key=value``);
- :func:`fit_model` fits one or two optical-depth scales (and optionally a smooth
  continuum) of a synthetic spectrum, convolved with a Gaussian LSF, to an observed
  transmission by least squares;
- :func:`line_offsets_km_s` measures line-position offsets between observed and
  model lines by a parabolic fit to each line's core.
"""

from __future__ import annotations

import gzip
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.signal import find_peaks

from engine.atmosphere.lsf import convolve_resolving_power
from engine.constants import C_KM_S
from engine.data.layout import DataDir
from engine.grid import LogGrid

__all__ = [
    "FitResult", "FtsBandFit", "FtsComparison", "TapasFit", "TapasKFit", "fit_model", "line_offsets_km_s",
    "read_fts_csv", "read_ipac",
]


def _open_text(path: Path) -> list[str]:
    p = Path(path)
    opener = gzip.open if p.suffix == ".gz" else open
    with opener(p, "rt") as fh:
        return fh.read().splitlines()


def read_ipac(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, str], list[str]]:
    """A TAPAS IPAC table: wavelength (as stored, increasing), transmittance, header, column units."""
    header: dict[str, str] = {}
    units: list[str] = []
    rows: list[str] = []
    bars = 0
    for ln in _open_text(path):
        if ln.startswith("\\"):
            key, _, value = ln[1:].partition("=")
            header[key.strip()] = value.strip()
        elif ln.startswith("|"):
            bars += 1
            if bars == 3:
                units = [u.strip() for u in ln.strip("|").split("|")]
        elif ln.strip():
            rows.append(ln)
    data = np.loadtxt(rows)
    order = np.argsort(data[:, 0])
    return data[order, 0], data[order, 1], header, units


def read_fts_csv(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Kitt Peak FTS telluric atlas CSV (``wave`` um vacuum, ``flux``): returns nm, flux."""
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    order = np.argsort(data[:, 0])
    return data[order, 0] * 1e3, data[order, 1]


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_model`.

    Attributes
    ----------
    params : dict
        Fitted scales by name.
    model, observed, residual : ndarray
        On the observed wavelengths (continuum-normalised observation).
    rms : float
        RMS of ``residual`` (fraction of the continuum).
    wavelength_nm : ndarray
    """

    params: Mapping[str, float]
    wavelength_nm: NDArray[np.float64]
    observed: NDArray[np.float64]
    model: NDArray[np.float64]
    residual: NDArray[np.float64]
    rms: float
    meta: Mapping[str, Any] = field(default_factory=dict)


def _continuum(
    ratio: NDArray[np.float64], x: NDArray[np.float64], weight: NDArray[np.float64], n_knots: int
) -> NDArray[np.float64]:
    """Smooth continuum: weighted least-squares linear spline over ``n_knots`` equal intervals."""
    edges = np.linspace(x[0], x[-1], n_knots + 1)
    idx = np.clip(np.searchsorted(edges, x) - 1, 0, n_knots - 1)
    t = (x - edges[idx]) / (edges[idx + 1] - edges[idx])
    a = np.zeros((x.size, n_knots + 1))
    rows = np.arange(x.size)
    a[rows, idx] = 1.0 - t
    a[rows, idx + 1] = t
    sw = np.sqrt(weight)
    coef, *_ = np.linalg.lstsq(a * sw[:, None], ratio * sw, rcond=None)
    return a @ coef


def fit_model(
    grid: LogGrid,
    tau: Mapping[str, NDArray[np.float64]],
    wavelength_nm: NDArray[np.float64],
    observed: NDArray[np.float64],
    *,
    resolving_power: float,
    groups: Mapping[str, tuple[str, ...]],
    start: Mapping[str, float],
    fixed: Mapping[str, tuple[tuple[str, ...], float]] | None = None,
    continuum_knots: int = 0,
    mask: NDArray[np.bool_] | None = None,
) -> FitResult:
    """Least-squares fit of ``exp(-sum_g a_g sum_{s in g} tau_s)`` convolved at R to ``observed``.

    Parameters
    ----------
    grid, tau : LogGrid, mapping
        Native synthesis (zenith optical depths per species).
    wavelength_nm, observed : ndarray
        Observation, vacuum wavelengths inside ``grid``.
    resolving_power : float
        Gaussian LSF of the observation.
    groups : mapping
        Scale name -> species it multiplies (e.g. ``{"water": ("h2o",)}``).
    start : mapping
        Initial value per scale.
    fixed : mapping, optional
        Scales held fixed: name -> (species, value), e.g. ``{"dry": (("o2", "co2"), 1.159)}``.
    continuum_knots : int
        0: the observation is already normalised; n > 0: a linear spline continuum
        with n intervals is fitted to observed/model at each step (weights = model^2, so
        saturated regions do not drive it).
    mask : ndarray of bool, optional
        Observed pixels used in the fit (e.g. excluding unmodelled species).
    """
    names = list(groups)
    fixed = dict(fixed or {})
    x_obs = np.log(wavelength_nm)
    x_grid = grid.ln_wavelength()
    use = np.ones(observed.size, dtype=bool) if mask is None else mask
    fixed_tau = np.zeros(grid.n)
    for species, value in fixed.values():
        for s in species:
            fixed_tau += value * tau[s]
    group_tau = [sum(tau[s] for s in groups[n]) for n in names]

    def model(p: NDArray[np.float64]) -> NDArray[np.float64]:
        total = fixed_tau.copy()
        for a, gt in zip(p, group_tau, strict=True):
            total += a * gt
        conv = convolve_resolving_power(np.exp(-total), resolving_power, grid.step)
        return np.interp(x_obs, x_grid, conv)

    def normalise(m: NDArray[np.float64]) -> NDArray[np.float64]:
        if continuum_knots <= 0:
            return observed
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(m > 1e-3, observed / m, 0.0)
        weight = np.where(use, m**2, 0.0)
        return observed / _continuum(ratio, x_obs, weight, continuum_knots)

    def resid(p: NDArray[np.float64]) -> NDArray[np.float64]:
        m = model(p)
        return (normalise(m) - m)[use]

    fit = least_squares(
        resid, np.array([start[n] for n in names], dtype=np.float64), bounds=(0.0, np.inf), x_scale="jac"
    )
    m = model(fit.x)
    obs = normalise(m)
    r = obs - m
    return FitResult(dict(zip(names, map(float, fit.x), strict=True)), wavelength_nm, obs, m, r,
                     float(np.sqrt(np.mean(r[use] ** 2))), {"nfev": int(fit.nfev), "n_used": int(use.sum())})


def line_offsets_km_s(
    wavelength_nm: NDArray[np.float64],
    observed: NDArray[np.float64],
    model: NDArray[np.float64],
    *,
    candidates: NDArray[np.bool_] | None = None,
    min_depth: float = 0.1,
    max_depth: float = 0.8,
    half_width: int = 3,
    isolation_px: int = 10,
) -> NDArray[np.float64]:
    """Velocity offsets (observed - model, km/s) of isolated model lines.

    A line is a local minimum of ``model`` of depth within [min_depth, max_depth]
    with no other minimum deeper than 5 % within ``isolation_px`` pixels; its centre
    in each spectrum is the vertex of a parabola through the ``2 half_width + 1``
    pixels around the model minimum, in ln(lambda).  ``candidates`` (same shape)
    restricts the lines (e.g. where water dominates the model depth).
    """
    depth = 1.0 - model
    peaks, _props = find_peaks(depth, height=(min_depth, max_depth), prominence=0.05)
    minor, _ = find_peaks(depth, height=0.05)
    x = np.log(wavelength_nm)
    out = []
    for p in peaks:
        if p - half_width - 1 < 0 or p + half_width + 1 >= x.size:
            continue
        if candidates is not None and not candidates[p]:
            continue
        near = minor[(np.abs(minor - p) <= isolation_px) & (minor != p)]
        if near.size:
            continue
        sl = slice(p - half_width, p + half_width + 1)
        xc = x[sl] - x[p]
        centres = []
        for y in (observed[sl], model[sl]):
            c2, c1, _ = np.polyfit(xc, y, 2)
            centres.append(-c1 / (2 * c2) if c2 > 0 else np.nan)
        out.append((centres[0] - centres[1]) * C_KM_S)
    arr = np.asarray(out, dtype=np.float64)
    return arr[np.isfinite(arr)]


DRY = ("ch4", "co2", "n2o", "o2", "o3")


def _water_dominated(
    grid: LogGrid,
    tau: Mapping[str, NDArray[np.float64]],
    wavelength_nm: NDArray[np.float64],
    params: Mapping[str, float],
    fraction: float = 0.95,
) -> NDArray[np.bool_]:
    x = np.log(wavelength_nm)
    xg = grid.ln_wavelength()
    th = np.interp(x, xg, tau["h2o"]) * params.get("water", 1.0)
    td = np.interp(x, xg, sum(tau[s] for s in DRY)) * params.get("dry", 1.0)
    return th > fraction * (th + td)


class TapasFit(TypedDict):
    """:func:`tapas_paranal_1175`: the PWV fit to the TAPAS spectrum and its line offsets."""

    fit: FitResult
    grid: LogGrid
    #: the IPAC header's keywords
    header: dict[str, str]
    pwv_mm: float
    header_pwv_mm: float
    rms: float
    median_offset_km_s: float
    n_lines: int


class TapasKFit(TypedDict):
    """:func:`tapas_paranal_k`: the fits of PWV alone and of PWV with the dry airmass."""

    fit_pwv: FitResult
    fit_pwv_dry: FitResult
    grid: LogGrid
    header: dict[str, str]
    pwv_mm: float
    header_pwv_mm: float
    rms_pwv_only: float
    rms_pwv_dry: float
    dry_airmass: float
    airmass: float
    median_offset_km_s: float
    n_lines: int


class FtsBandFit(TypedDict):
    """One band of :func:`kitt_peak_fts`."""

    fit: FitResult
    grid: LogGrid
    rms: float
    offsets_km_s: NDArray[np.float64]
    median_offset_km_s: float
    n_lines: int
    water_scale: float
    dry_airmass: float


class FtsComparison(TypedDict):
    """:func:`kitt_peak_fts`: per band (``H``, ``K``), and K's offset after H's zero-point."""

    bands: dict[str, FtsBandFit]
    zero_point_km_s: float
    K_offset_after_H_zero_point_km_s: float


def tapas_paranal_1175(
    data: DataDir, path: Path, *,
    line_sources: Mapping[str, tuple[tuple[str, str, float, float, str], ...]] | None = None,
) -> TapasFit:
    """TAPAS Paranal 1175-1202 nm: header P, T, VMRs, airmass; fit only PWV; R = 100k.

    The file is barycentric-corrected (``\\barydone=YES``, ``\\baryvcor``): wavelengths are
    divided by (1 + v/c) to return to the observatory frame.  ``line_sources`` as in
    :func:`engine.atmosphere.synthesis.synthesize` (TAPAS used HITRAN2012-era water).
    """
    from engine.atmosphere.frames import undo_barycentric
    from engine.atmosphere.synthesis import AtmosphereSpec, synthesize

    wl, tr, h, _ = read_ipac(path)
    if h.get("barydone", "NO").upper() == "YES":
        wl = undo_barycentric(wl, float(h["baryvcor"]))
    pwv_ref = 2.0
    spec = AtmosphereSpec(
        "paranal",
        int(h["date-obs"].split("/")[1]),
        pwv_ref_mm=pwv_ref,
        surface_pressure_hpa=float(h["pambient"]),
        surface_temperature_k=float(h["tambient"]),
        surface_vmr={
            "co2": float(h["vmr_CO2"]) * 1e-6,
            "ch4": float(h["vmr_CH4"]) * 1e-9,
            "n2o": float(h["vmr_N2O"]) * 1e-9,
        },
    )
    grid = LogGrid.covering(wl.min() - 1.0, wl.max() + 1.0)
    tau, _meta = synthesize(data, spec, grid, line_sources=line_sources)
    x_air = float(h["airmass"])
    fit = fit_model(
        grid,
        tau,
        wl,
        tr,
        resolving_power=float(h.get("resPower", 1e5)),
        groups={"water": ("h2o",)},
        start={"water": x_air},
        fixed={"dry": (DRY, x_air)},
    )
    off = line_offsets_km_s(wl, fit.observed, fit.model)
    return {
        "fit": fit,
        "grid": grid,
        "header": h,
        "pwv_mm": fit.params["water"] / x_air * pwv_ref,
        "header_pwv_mm": float(h.get("H2Ocv", "nan")),
        "rms": fit.rms,
        "median_offset_km_s": float(np.median(off)),
        "n_lines": int(off.size),
    }


def tapas_paranal_k(
    data: DataDir, path: Path, *, band_nm: tuple[float, float] = (2000.0, 2400.0)
) -> TapasKFit:
    """TAPAS Paranal 2000-2500 nm (air wavelengths, converted): fit PWV, then PWV and the dry airmass."""
    from engine.atmosphere.frames import air_to_vacuum_nm, undo_barycentric
    from engine.atmosphere.synthesis import AtmosphereSpec, synthesize

    wl, tr, h, units = read_ipac(path)
    if any("air" in u for u in units):
        wl = air_to_vacuum_nm(wl)
    if h.get("barydone", "NO").upper() == "YES":
        wl = undo_barycentric(wl, float(h["baryvcor"]))
    m = (wl > band_nm[0]) & (wl < band_nm[1])
    wl, tr = wl[m], tr[m]
    pwv_ref = 2.0
    month = int(h["date-obs"].split("/")[1])
    grid = LogGrid.covering(band_nm[0] - 1.0, band_nm[1] + 1.0)
    tau, _ = synthesize(data, AtmosphereSpec("paranal", month, pwv_ref_mm=pwv_ref), grid)
    x_air = float(h["airmass"])
    r = float(h.get("resPower", 1e5))
    fit1 = fit_model(
        grid,
        tau,
        wl,
        tr,
        resolving_power=r,
        groups={"water": ("h2o",)},
        start={"water": x_air},
        fixed={"dry": (DRY, x_air)},
    )
    fit2 = fit_model(
        grid,
        tau,
        wl,
        tr,
        resolving_power=r,
        groups={"water": ("h2o",), "dry": DRY},
        start={"water": x_air, "dry": x_air},
    )
    cand = _water_dominated(grid, tau, wl, fit2.params)
    off = line_offsets_km_s(wl, fit2.observed, fit2.model, candidates=cand)
    return {
        "fit_pwv": fit1,
        "fit_pwv_dry": fit2,
        "grid": grid,
        "header": h,
        "pwv_mm": fit1.params["water"] / x_air * pwv_ref,
        "header_pwv_mm": float(h.get("H2Ocv", "nan")),
        "rms_pwv_only": fit1.rms,
        "rms_pwv_dry": fit2.rms,
        "dry_airmass": fit2.params["dry"],
        "airmass": x_air,
        "median_offset_km_s": float(np.median(off)),
        "n_lines": int(off.size),
    }


FTS_BANDS: dict[str, tuple[float, float]] = {"H": (1500.0, 1780.0), "K": (2000.0, 2400.0)}


def kitt_peak_fts(
    data: DataDir, path: Path, *, month: int = 1, resolving_power: float = 600_000.0,
    knots_per_nm: float = 0.2,
) -> FtsComparison:
    """Kitt Peak FTS atlas: per band, fit airmass x PWV (water scale), the dry airmass and a continuum.

    Line positions: parabolic centres of isolated, water-dominated lines (>= 95 % of
    the model optical depth from H2O), observed minus model.  The zero-point measured
    in H is then removed from K: what remains tests line positions independently of
    the atlas's wavelength zero-point.
    """
    from engine.atmosphere.synthesis import AtmosphereSpec, synthesize

    wl_all, fl_all = read_fts_csv(path)
    bands: dict[str, FtsBandFit] = {}
    for band, (a, b) in FTS_BANDS.items():
        m = (wl_all > a) & (wl_all < b)
        wl, fl = wl_all[m], fl_all[m]
        grid = LogGrid.covering(a - 1.0, b + 1.0)
        tau, _ = synthesize(data, AtmosphereSpec("kitt_peak", month), grid)
        fit = fit_model(
            grid,
            tau,
            wl,
            fl,
            resolving_power=resolving_power,
            groups={"water": ("h2o",), "dry": DRY},
            start={"water": 1.0, "dry": 1.0},
            continuum_knots=int((b - a) * knots_per_nm),
        )
        cand = _water_dominated(grid, tau, wl, fit.params)
        off = line_offsets_km_s(wl, fit.observed, fit.model, candidates=cand)
        bands[band] = {
            "fit": fit,
            "grid": grid,
            "rms": fit.rms,
            "offsets_km_s": off,
            "median_offset_km_s": float(np.median(off)),
            "n_lines": int(off.size),
            "water_scale": fit.params["water"],
            "dry_airmass": fit.params["dry"],
        }
    zp = bands["H"]["median_offset_km_s"]
    return {"bands": bands, "zero_point_km_s": zp,
            "K_offset_after_H_zero_point_km_s": float(np.median(bands["K"]["offsets_km_s"] - zp))}


MODTRAN_BANDS_NM: tuple[tuple[float, float], ...] = (
    (640.0, 660.0),
    (690.0, 740.0),
    (780.0, 850.0),
    (890.0, 990.0),
    (1100.0, 1170.0),
)


def modtran_equivalent_widths(
    data: DataDir, *, pwv_mm: float = 5.0, bands: tuple[tuple[float, float], ...] = MODTRAN_BANDS_NM
) -> dict[tuple[float, float], tuple[float, float]]:
    """Water band equivalent widths (nm, zenith) vs the pwv_kpno MODTRAN model of Kitt Peak.

    The ``kpno_pwv`` source's ``atm_model.csv`` tabulates the H2O optical depth per mm of
    PWV (300-1200 nm, 0.05 A) from MODTRAN; band-integrated equivalent widths
    ``W = integral (1 - exp(-tau)) dlambda`` are resolution-independent, so they compare
    the line strengths and column without the line shapes.  Returns band ->
    (this engine, MODTRAN).
    """
    from engine.atmosphere.synthesis import AtmosphereSpec, synthesize

    table = np.loadtxt(
        data.raw("kpno_pwv") / "pwv_kpno/site_data/kitt_peak/atm_model.csv", delimiter=",", skiprows=1
    )
    wl_m, k = table[:, 0] / 10.0, table[:, 1]
    out = {}
    for a, b in bands:
        grid = LogGrid.covering(a, b)
        tau, _ = synthesize(data, AtmosphereSpec("kitt_peak", 1, pwv_ref_mm=pwv_mm), grid, species=("h2o",))
        wl = grid.wavelength_nm()
        sel = (wl_m > a) & (wl_m < b)
        out[(a, b)] = (
            float(np.trapezoid(1.0 - np.exp(-tau["h2o"]), wl)),
            float(np.trapezoid(1.0 - np.exp(-pwv_mm * k[sel]), wl_m[sel])),
        )
    return out
