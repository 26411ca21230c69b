"""Data products of the ``sites`` group: the measured Kitt Peak PWV climatology and the
GDAS PWV climatologies of the GDAS sites (``sites/<site>_pwv``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypedDict, cast

import numpy as np

from engine.atmosphere.gdas import GdasPwvMeta, read_gdas_pwv
from engine.atmosphere.pwv_sources import PWV_RELPATH, KittPeakPwvMeta, gdas_pwv_relpath, read_kitt_peak_pwv
from engine.atmosphere.sites import SITES, get_site
from engine.data.layout import DataDir
from engine.data.products import BuildContext, Product, require_product
from engine.data.store import load_arrays, save_arrays

__all__ = [
    "GdasClimatologyMeta", "PwvClimatologyMeta", "build_gdas_pwv", "build_pwv_climatology", "gdas_products",
    "gdas_surface_climatology", "products", "site_pwv_product",
]


class PwvClimatologyMeta(KittPeakPwvMeta):
    """Metadata of ``sites/kitt_peak_pwv`` (its sidecar's and the file's)."""

    site: str
    units: str


class GdasClimatologyMeta(GdasPwvMeta):
    """Metadata of ``sites/<site>_pwv`` (its sidecar's and the file's)."""

    site: str
    units: str
    citation: str


class _StoredSurface(TypedDict):
    """The site's surface state in a built ``sites/<site>_pwv``: month -> median (JSON: keys strings)."""

    surface_pressure_hpa: Mapping[str | int, float]
    surface_temperature_k: Mapping[str | int, float]


def build_pwv_climatology(ctx: BuildContext) -> PwvClimatologyMeta:
    """Builder: clean the SuomiNet KITT record and store one array of PWV (mm) per month."""
    ctx.report(0.1, "reading SuomiNet PWV")
    p = dict(ctx.params)
    by_month, meta = read_kitt_peak_pwv(
        ctx.data.raw("kpno_pwv"),
        min_mm=p.get("min_mm", 0.1),
        max_mm=p.get("max_mm", 40.0),
        max_err_mm=p.get("max_err_mm", 3.0),
        night_only=p.get("night_only", True),
    )
    out: PwvClimatologyMeta = {**meta, "site": "kitt_peak", "units": "mm"}
    save_arrays(
        ctx.output, {f"month_{m:02d}": np.asarray(v, dtype=np.float64) for m, v in by_month.items()}, out
    )
    return out


def build_gdas_pwv(ctx: BuildContext) -> GdasClimatologyMeta:
    """Builder: integrate every GDAS profile of a site to PWV above it, one array per month."""
    p = dict(ctx.params)
    site = get_site(str(p["site"]))
    ctx.report(0.05, f"integrating GDAS humidity profiles at {p['point']}")
    by_month, meta = read_gdas_pwv(ctx.data.raw("gdas_profiles"), str(p["point"]), float(p["altitude_m"]),
                                   float(p["longitude_deg"]), night_only=bool(p.get("night_only", True)))
    out: GdasClimatologyMeta = {**meta, "site": site.id, "units": "mm", "citation": site.pwv_citation}
    save_arrays(ctx.output, {f"month_{m:02d}": np.asarray(v, dtype=np.float64) for m, v in by_month.items()},
                out)
    return out


def site_pwv_product(site_id: str) -> Product:
    """The GDAS PWV product of a site whose ``pwv_source`` is ``"gdas"``."""
    s = get_site(site_id)
    if s.pwv_source != "gdas":
        raise ValueError(f"site {site_id!r} takes its PWV from {s.pwv_source!r}, not from GDAS")
    return Product(
        id=f"sites/{s.id}_pwv",
        group="sites",
        relpath=gdas_pwv_relpath(s.id),
        sources=("gdas_profiles",),
        builder=build_gdas_pwv,
        params={"site": s.id, "point": s.gdas_point, "altitude_m": s.altitude_m,
                "longitude_deg": s.longitude_deg, "night_only": True, "surface_state": True},
        description=f"{s.name} PWV from NOAA GDAS profiles ({s.gdas_point}, 3-hourly), per month, night",
        limitations="A 1-degree model grid point: its humidity above the summit is the model's, not a "
                    "measurement (at Paranal the median is 3.3 mm against 2.4 mm measured by radiometer); "
                    "3-hourly samples are correlated in time (drawn as if independent).",
    )


def gdas_surface_climatology(data: DataDir, site_id: str) -> dict[int, tuple[float, float]]:
    """Month -> (pressure hPa, temperature K) at a GDAS site: the medians of its night-time
    GDAS profiles interpolated to the site altitude (from its built ``sites/<site>_pwv``).

    Raises
    ------
    engine.data.ProductError
        When the product is not built.
    """
    _, meta = load_arrays(require_product(site_pwv_product(site_id), data))
    stored = cast(_StoredSurface, meta)
    p, t = stored["surface_pressure_hpa"], stored["surface_temperature_k"]
    return {m: (float(p[str(m)] if str(m) in p else p[m]), float(t[str(m)] if str(m) in t else t[m]))
            for m in range(1, 13)}


def gdas_products() -> list[Product]:
    """The GDAS PWV products of every GDAS site of the table."""
    return [site_pwv_product(s.id) for s in SITES.values() if s.pwv_source == "gdas"]


def products() -> list[Product]:
    """The products this group builds (the Kitt Peak record first)."""
    return [
        Product(
            id="sites/kitt_peak_pwv",
            group="sites",
            relpath=PWV_RELPATH,
            sources=("kpno_pwv",),
            builder=build_pwv_climatology,
            params={"min_mm": 0.1, "max_mm": 40.0, "max_err_mm": 3.0, "night_only": True},
            description="Kitt Peak measured PWV (SuomiNet GPS, KITT receiver, 2010-2019), per month, night",
            limitations="One GPS receiver; 30-min samples are correlated in time (drawn as if independent).",
        ),
        *gdas_products(),
    ]
