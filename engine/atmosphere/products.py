"""Data products of the ``tellurics`` group: one zenith optical-depth file per site and month.

``tellurics/<site>/<MM>.npz`` holds, for ``kitt_peak`` and ``maunakea`` and months
1..12 (the climatological state of the month, the studies' "15th"), the zenith
optical depth per species at the reference PWV on the native grid (float32,
compressed), the grid (``grid_start``, ``grid_n``, ``grid_step``), and in its
metadata the atmospheric state (layer P, T, VMRs, columns, PWV_ref, surface state).
Parameters ``min_nm``/``max_nm`` (default 348-2512 nm: 350-2500 nm plus a velocity
margin for shifted and convolved simulation inputs) let tests build slices.

Route of CH4/CO2/N2O beyond the pinned line lists (:mod:`engine.atmosphere.hitran_online`):
``psg`` (the default, offline: the PSG transmittance scaled per site) or ``hitran_lbl``
(lines fetched by ``telluric-rv data fetch-hitran``, chosen by ``data build
--k-band-lines hitran_lbl``).  The route is the data directory's
(``products/tellurics/k_band_route.json``); :func:`resolve_route` adds the fetched
files' sha256 to the products' parameters, so their staleness keys (and thus their
checksums and every simulation key) change with it.  The PSG products' parameters
are those of before the route existed.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import TypedDict, cast

import numpy as np

from engine.atmosphere.hitran_online import KBandLines, k_band_lines, line_checksum_key, verify_lines
from engine.atmosphere.pwv_sources import read_kitt_peak_pwv
from engine.atmosphere.synthesis import (
    SPECIES,
    SYNTHESIS_SOURCES,
    AtmosphereMeta,
    AtmosphereSpec,
    AtmosphereSummary,
    KBandRoute,
    SpeciesRoute,
    k_band_route_meta,
    synthesize,
)
from engine.data.layout import DataDir
from engine.data.products import BuildContext, Product
from engine.data.store import save_arrays
from engine.grid import NATIVE_STEP, LogGrid

__all__ = [
    "TELLURIC_SITES",
    "TelluricProductMeta",
    "TelluricStateMeta",
    "build_telluric_state",
    "products",
    "resolve_route",
    "route_checksums",
    "route_of",
    "telluric_product",
    "telluric_relpath",
]

TELLURIC_SITES = ("kitt_peak", "maunakea")
#: 350-2500 nm plus about 1500 km/s of margin for the simulation's Doppler shifts and LSF wings
DEFAULT_MIN_NM = 348.0
DEFAULT_MAX_NM = 2512.0
#: reference PWV: the month's median of the measured Kitt Peak record (night-time), for both
#: sites: the simulated nights draw their PWV from that record, so f_h2o = PWV/PWV_ref stays
#: near 1 and the water self-broadening is right for typical nights of the month (with a fixed
#: 5 mm, July's 22 mm nights would have 10 % too narrow self-broadened widths)
DEFAULT_PWV_REF = "kitt_peak_monthly_median"
#: bump when the synthesis physics changes: part of the products' staleness key
SYNTHESIS_VERSION = 2

LIMITATIONS = (
    "CH4, CO2 beyond 1.8 um and N2O (1.4-2.5 um) come from the NASA PSG per-species transmittance "
    "(R=100k), scaled to the site by a fit to the site's own HITRAN CO2/CH4 bands near 1.6 um: "
    "their line shapes there are PSG's (smoothed to R=100k), not the site's. PSG ends at 2500 nm: "
    "CH4/CO2/N2O are zero in the 2500-2512 nm margin. O3 has continua only (Chappuis/Huggins), "
    "no lines. No CO. Site profiles are MIPAS climatologies scaled to the site (Kitt Peak: "
    "measured monthly night-time surface P and T; Maunakea: the tropical climatology, the same "
    "for every month). Line mixing and non-Voigt line shapes are neglected."
)
#: the limitations of products built on the ``hitran_lbl`` route (CH4/CO2/N2O from fetched lines)
LIMITATIONS_HITRAN_LBL = (
    "CH4, CO2 beyond 1.8 um and N2O come from HITRANonline lines fetched by `data fetch-hitran` "
    "(line by line at the site's layers over the fetched range; PSG outside it, isotopologues "
    "without a TIPS table dropped). O3 has continua only (Chappuis/Huggins), no lines. No CO. Site "
    "profiles are MIPAS climatologies scaled to the site (Kitt Peak: measured monthly night-time "
    "surface P and T; Maunakea: the tropical climatology, the same for every month). Line mixing "
    "(strong in the CO2 bands) and non-Voigt line shapes are neglected."
)


class GridMeta(TypedDict):
    """A :class:`~engine.grid.LogGrid` in metadata."""

    start: int
    n: int
    step: float


class _BuildInfo(TypedDict):
    synthesis_seconds: float
    species: list[str]
    grid: GridMeta
    #: ``vacuum``: the grid's wavelengths
    frame: str
    quantity: str


class TelluricStateMeta(AtmosphereMeta, _BuildInfo):
    """The metadata stored in a telluric product's file (read back by ``load_telluric_state``)."""


class TelluricProductMeta(AtmosphereSummary, _BuildInfo):
    """The metadata of a telluric product's sidecar: the stored state, its layers reduced to their PWV."""

    layers_pwv_mm: float
    route: KBandRoute


def telluric_relpath(site: str, month: int) -> str:
    """Product path under ``products/``."""
    return f"tellurics/{site}/{month:02d}.npz"


def _pwv_ref_mm(ctx: BuildContext, value: float | str, month: int) -> float:
    """A number (mm), or ``"kitt_peak_monthly_median"``: the median of the cleaned KITT record."""
    if isinstance(value, int | float):
        return float(value)
    if value != DEFAULT_PWV_REF:
        raise ValueError(f"pwv_ref_mm must be a number (mm) or {DEFAULT_PWV_REF!r}, got {value!r}")
    by_month, _ = read_kitt_peak_pwv(ctx.data.raw("kpno_pwv"))
    return round(float(np.median(by_month[month])), 3)


def build_telluric_state(ctx: BuildContext) -> TelluricProductMeta:
    """Builder: synthesize one site-month and store tau per species (float32) + the state."""
    p = dict(ctx.params)
    spec = AtmosphereSpec(
        site=p["site"],
        month=int(p["month"]),
        pwv_ref_mm=_pwv_ref_mm(ctx, p["pwv_ref_mm"], int(p["month"])),
        n_layers=int(p.get("n_layers", 30)),
    )
    grid = LogGrid.covering(float(p["min_nm"]), float(p["max_nm"]), NATIVE_STEP)
    k_band = None
    if "k_band_lines" in p:
        k_band = KBandLines.from_params(p["k_band_lines"])
        # refuse files changed since they were fetched (HitranLinesError says how to fix)
        verify_lines(ctx.data, k_band.ranges_nm, expected=k_band.sha256)
    t0 = time.perf_counter()
    tau, state = synthesize(ctx.data, spec, grid, report=ctx.report, k_band=k_band)
    meta: TelluricStateMeta = {
        **state,
        "synthesis_seconds": round(time.perf_counter() - t0, 2),
        "species": list(SPECIES),
        "grid": {"start": grid.start, "n": grid.n, "step": grid.step},
        "frame": "vacuum",
        "quantity": "zenith optical depth at pwv_ref_mm",
    }
    arrays: dict[str, np.ndarray] = {f"tau_{s}": tau[s].astype(np.float32) for s in SPECIES}
    arrays["grid_start"] = np.array(grid.start, dtype=np.int64)
    arrays["grid_n"] = np.array(grid.n, dtype=np.int64)
    arrays["grid_step"] = np.array(grid.step, dtype=np.float64)
    save_arrays(ctx.output, arrays, meta)
    route = k_band_route_meta(k_band)
    # every entry of the stored metadata but the layers (a TypedDict cannot drop a key)
    return cast(TelluricProductMeta, {k: v for k, v in meta.items() if k != "layers"}
                | {"layers_pwv_mm": meta["layers"]["pwv_mm"], "route": route})


def resolve_route(product: Product, data: DataDir) -> Product:
    """The telluric product as ``data`` builds it: on the PSG route as declared; on the
    ``hitran_lbl`` route with the fetched lines' ranges and sha256 in its parameters."""
    lines = k_band_lines(data)
    if lines is None:
        return product
    return dataclasses.replace(
        product,
        params={**product.params, "k_band_lines": lines.to_params()},
        limitations=LIMITATIONS_HITRAN_LBL,
        resolve=None,
    )


def telluric_product(site: str, month: int) -> Product:
    """The product of one site-month (default parameters)."""
    return Product(
        id=f"tellurics/{site}/{month:02d}",
        group="tellurics",
        relpath=telluric_relpath(site, month),
        sources=SYNTHESIS_SOURCES,
        builder=build_telluric_state,
        params={
            "site": site,
            "month": month,
            "min_nm": DEFAULT_MIN_NM,
            "max_nm": DEFAULT_MAX_NM,
            "pwv_ref_mm": DEFAULT_PWV_REF,
            "n_layers": 30,
            "synthesis_version": SYNTHESIS_VERSION,
        },
        description=f"zenith optical depth per species, {site}, month {month:02d}, 348-2512 nm, native grid",
        limitations=LIMITATIONS,
        resolve=resolve_route,
    )


def products() -> list[Product]:
    """The products this group builds: 2 sites x 12 months."""
    return [telluric_product(site, month) for site in TELLURIC_SITES for month in range(1, 13)]


def route_of(status: Mapping[str, object]) -> KBandRoute:
    """The CH4/CO2/N2O route of a telluric product from its ``product_status``.

    Sidecars written before the route existed carry none: those products are PSG's.
    """
    route = status.get("route")
    if isinstance(route, Mapping) and "route" in route:
        return cast(KBandRoute, dict(route))  # what the builder recorded (its sidecar's)
    return k_band_route_meta(None)


def route_checksums(status: Mapping[str, object]) -> dict[str, str]:
    """``{hitran_lines/<species>/<lo>-<hi>nm: sha256}`` of the line files a product was built from."""
    routed = str(status.get("id", "")).startswith("tellurics/")
    species: dict[str, SpeciesRoute] = route_of(status).get("species", {}) if routed else {}
    return {
        line_checksum_key(s, *v["lbl_nm"]): str(v["sha256"])
        for s, v in species.items()
        if v.get("route") == "hitran_lbl"
    }
