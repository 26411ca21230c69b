"""Data products of the ``tellurics`` group: one zenith optical-depth file per site and month.

``tellurics/<site>/<MM>.npz`` holds, for ``kitt_peak`` and ``maunakea`` and months
1..12 (the climatological state of the month, the studies' "15th"), the zenith
optical depth per species at the reference PWV on the native grid (float32,
compressed), the grid (``grid_start``, ``grid_n``, ``grid_step``), and in its
metadata the atmospheric state (layer P, T, VMRs, columns, PWV_ref, surface state).
Parameters ``min_nm``/``max_nm`` (default 348-2512 nm: 350-2500 nm plus a velocity
margin for shifted and convolved simulation inputs) let tests build slices.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from engine.atmosphere.climate import read_kitt_peak_pwv
from engine.atmosphere.synthesis import SPECIES, SYNTHESIS_SOURCES, AtmosphereSpec, synthesize
from engine.data.products import BuildContext, Product
from engine.data.store import save_arrays
from engine.grid import NATIVE_STEP, LogGrid

__all__ = ["TELLURIC_SITES", "build_telluric_state", "products", "telluric_product", "telluric_relpath"]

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


def build_telluric_state(ctx: BuildContext) -> dict[str, Any]:
    """Builder: synthesize one site-month and store tau per species (float32) + the state."""
    p = dict(ctx.params)
    spec = AtmosphereSpec(
        site=p["site"],
        month=int(p["month"]),
        pwv_ref_mm=_pwv_ref_mm(ctx, p["pwv_ref_mm"], int(p["month"])),
        n_layers=int(p.get("n_layers", 30)),
    )
    grid = LogGrid.covering(float(p["min_nm"]), float(p["max_nm"]), NATIVE_STEP)
    t0 = time.perf_counter()
    tau, meta = synthesize(ctx.data, spec, grid, report=ctx.report)
    meta = {
        **meta,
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
    return {k: v for k, v in meta.items() if k != "layers"} | {"layers_pwv_mm": meta["layers"]["pwv_mm"]}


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
    )


def products() -> list[Product]:
    """The products this group builds: 2 sites x 12 months."""
    return [telluric_product(site, month) for site in TELLURIC_SITES for month in range(1, 13)]
