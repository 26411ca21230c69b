"""Telluric products built on demand: one wavelength window of one site-month.

Kitt Peak and Maunakea have whole products (348-2512 nm x 12 months,
:mod:`engine.atmosphere.products`).  Every other site of the table and every custom
site is built when a simulation first needs it, by the same line-by-line code
(:func:`engine.atmosphere.products.build_telluric_state`), over the window the
simulation needs only: its range plus the inputs' velocity margins, rounded out to
multiples of :data:`WINDOW_STEP_NM` so that nearby requests share a window.

A window product ``tellurics/<site>/<MM>/<lo>-<hi>nm`` is content-addressed: its
parameters hold the site's whole description (position, profile, PWV source), the
month, the window, the synthesis version and, on the ``hitran_lbl`` route, the
fetched line files' sha256 (:func:`engine.atmosphere.products.resolve_route`); with the
pinned sources' sha256, :meth:`engine.data.products.Product.key` is its address, known
before it is built.  The water is stored at the site's own median PWV of the month
(:func:`engine.atmosphere.climate.load_pwv_climatology`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from engine.atmosphere.climate import load_pwv_climatology
from engine.atmosphere.climate_products import site_pwv_product
from engine.atmosphere.products import (
    SYNTHESIS_VERSION,
    TELLURIC_SITES,
    TelluricProductMeta,
    build_telluric_state,
    resolve_route,
)
from engine.atmosphere.sites import get_site
from engine.atmosphere.synthesis import SYNTHESIS_SOURCES
from engine.data.layout import DataDir
from engine.data.products import BuildContext, BuiltProduct, Product, Progress, build_products

__all__ = [
    "WINDOW_STEP_NM", "WindowProductMeta", "build_window", "built_windows", "ensure_windows", "is_windowed",
    "site_window", "window_product", "window_products",
]

#: windows start and end on multiples of this (nm)
WINDOW_STEP_NM = 10.0


def is_windowed(site_id: str) -> bool:
    """Whether a site's tellurics are built per window on demand (every site but the two built whole)."""
    return site_id not in TELLURIC_SITES


def site_window(min_nm: float, max_nm: float) -> tuple[float, float]:
    """The window of a range: ``[min_nm, max_nm]`` rounded out to :data:`WINDOW_STEP_NM`."""
    lo = math.floor(min_nm / WINDOW_STEP_NM) * WINDOW_STEP_NM
    hi = math.ceil(max_nm / WINDOW_STEP_NM) * WINDOW_STEP_NM
    return float(lo), float(max(hi, lo + WINDOW_STEP_NM))


class WindowProductMeta(TelluricProductMeta):
    """The sidecar metadata of a window product: a telluric product's, and where its PWV came from."""

    #: the site's ``pwv_source`` (its monthly median is the reference PWV)
    pwv_ref_source: str


def build_window(ctx: BuildContext) -> WindowProductMeta:
    """Builder: the site's monthly median PWV as reference, then :func:`build_telluric_state`."""
    p = dict(ctx.params)
    clim = load_pwv_climatology(ctx.data, str(p["site"]))
    ref = round(float(np.median(clim.samples(int(p["month"])))), 3)
    inner = dataclasses.replace(ctx, params={**p, "pwv_ref_mm": ref})
    return {**build_telluric_state(inner), "pwv_ref_source": get_site(str(p["site"])).pwv_source}


def window_product(site_id: str, month: int, min_nm: float, max_nm: float) -> Product:
    """The product of one site-month over the window of ``[min_nm, max_nm]`` (default route)."""
    site = get_site(site_id)
    lo, hi = site_window(min_nm, max_nm)
    sources = (*SYNTHESIS_SOURCES, "gdas_profiles") if site.pwv_source == "gdas" else SYNTHESIS_SOURCES
    return Product(
        id=f"tellurics/{site.slug}/{month:02d}/{lo:g}-{hi:g}nm",
        group="tellurics",
        relpath=f"tellurics/{site.slug}/{month:02d}/{lo:g}-{hi:g}nm.npz",
        sources=sources,
        builder=build_window,
        params={
            "site": site.id, "site_description": site.describe(), "month": month,
            "min_nm": lo, "max_nm": hi, "pwv_ref_mm": "site_monthly_median", "n_layers": 30,
            "synthesis_version": SYNTHESIS_VERSION,
        },
        description=f"zenith optical depth per species, {site.name}, month {month:02d}, {lo:g}-{hi:g} nm",
        limitations=f"Built on demand over one window. Profile: {site.profile_source}.",
        resolve=resolve_route,
    )


def window_products(site_id: str, min_nm: float, max_nm: float) -> list[Product]:
    """The twelve monthly window products of a site over a range."""
    return [window_product(site_id, m, min_nm, max_nm) for m in range(1, 13)]


def ensure_windows(data: DataDir, site_id: str, min_nm: float, max_nm: float, *,
                   progress: Progress | None = None, jobs: int = 1) -> list[BuiltProduct]:
    """Build what a windowed site lacks over a range: its GDAS PWV first, then its 12 windows.

    Idempotent (built products are kept; ``build_products``).  ``progress(product_id,
    fraction, message)`` hears every builder.  Returns the products built now.
    """
    site = get_site(site_id)
    built: list[BuiltProduct] = []
    if site.pwv_source == "gdas":
        built += build_products([site_pwv_product(site.id)], data, progress=progress)
    built += build_products(window_products(site_id, min_nm, max_nm), data, jobs=jobs, progress=progress)
    return built


def built_windows(data: DataDir, site_id: str, month: int, min_nm: float | None = None,
                  max_nm: float | None = None) -> list[tuple[float, float]]:
    """The windows of a site-month built in ``data`` that cover ``[min_nm, max_nm]``, narrowest first.

    For readers other than a simulation (figures, ``telluric-rv telluric``), which do not
    know the window the simulation built; a simulation names its own.
    """
    folder = data.products / "tellurics" / get_site(site_id).slug / f"{month:02d}"
    out: list[tuple[float, float]] = []
    for path in folder.glob("*-*nm.npz"):
        try:
            lo, hi = (float(v) for v in path.name[:-len("nm.npz")].split("-"))
        except ValueError:
            continue
        if (min_nm is None or lo <= min_nm) and (max_nm is None or hi >= max_nm):
            out.append((lo, hi))
    return sorted(out, key=lambda w: (w[1] - w[0], w[0]))
