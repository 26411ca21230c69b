"""Telluric products built on demand: the tiles of one site-month that a simulation reads.

Kitt Peak and Maunakea have whole products (348-2512 nm x 12 months,
:mod:`engine.atmosphere.products`).  Every other site of the table and every custom
site is built when a simulation first needs it, by the same line-by-line code
(:func:`engine.atmosphere.products.build_telluric_state`), in *tiles*: fixed
wavelength intervals ``[k T, (k + 1) T]`` of :data:`TILE_NM` = 100 nm.  A simulation
builds and reads the tiles its orders' inputs overlap (their range plus the velocity
margins), and only those: a K-band budget builds 2000-2400 nm whatever the
configuration's coverage, and every later request over those wavelengths reads the
same tiles.  Reading a range that spans tiles joins them on the shared native grid
(:func:`engine.atmosphere.state.load_telluric_state`), each sample from the first tile
that holds it, so a wavelength's optical depths never depend on the request.

A tile product ``tellurics/<site>/<MM>/<lo>-<hi>nm`` is content-addressed: its
parameters hold the site's whole description (position, profile, PWV source), the
month, the tile, the synthesis version and, on the ``hitran_lbl`` route, the fetched
line files' sha256 (:func:`engine.atmosphere.products.resolve_route`); with the pinned
sources' sha256, :meth:`engine.data.products.Product.key` is its address, known before
it is built.  A simulation's data checksums hold every tile of its coverage
(:func:`engine.sim.inputs.products.on_demand_products`), so its key does not depend on
which of them a request built.  The water is stored at the site's own median PWV of the
month (:func:`engine.atmosphere.climate.load_pwv_climatology`).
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
    "TILE_NM", "WindowProductMeta", "build_window", "ensure_windows", "is_windowed", "tiles",
    "window_product", "window_products",
]

#: the width of a tile; tiles start and end on its multiples (nm)
TILE_NM = 100.0


def is_windowed(site_id: str) -> bool:
    """Whether a site's tellurics are built per window on demand (every site but the two built whole)."""
    return site_id not in TELLURIC_SITES


def tiles(min_nm: float, max_nm: float) -> list[tuple[float, float]]:
    """The tiles ``[k T, (k + 1) T]`` (T = :data:`TILE_NM`) that ``[min_nm, max_nm]`` overlaps.

    A range that ends on a tile edge takes no tile beyond it.

    Raises
    ------
    ValueError
        When ``min_nm > max_nm`` or either is not positive and finite.
    """
    if not (math.isfinite(min_nm) and math.isfinite(max_nm) and 0.0 < min_nm <= max_nm):
        raise ValueError(f"tiles of [{min_nm}, {max_nm}] nm: need 0 < min_nm <= max_nm, both finite")
    first = math.floor(min_nm / TILE_NM)
    last = max(first, math.ceil(max_nm / TILE_NM) - 1)
    return [(k * TILE_NM, (k + 1) * TILE_NM) for k in range(first, last + 1)]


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


def window_product(site_id: str, month: int, lo: float, hi: float) -> Product:
    """The product of one site-month over the tile ``[lo, hi]`` (one of :func:`tiles`; default route).

    Raises
    ------
    ValueError
        When ``[lo, hi]`` is not a tile.
    """
    if tiles(lo, hi) != [(lo, hi)] or hi - lo != TILE_NM:
        raise ValueError(f"[{lo}, {hi}] nm is not a tile: tiles are [k {TILE_NM:g}, (k + 1) {TILE_NM:g}] nm "
                         "(engine.atmosphere.windows.tiles)")
    site = get_site(site_id)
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
        limitations=f"Built on demand, one {TILE_NM:g} nm tile. Profile: {site.profile_source}.",
        resolve=resolve_route,
    )


def window_products(site_id: str, min_nm: float, max_nm: float) -> list[Product]:
    """The tile products of a site's twelve months over a range, month by month."""
    return [window_product(site_id, m, lo, hi) for m in range(1, 13) for lo, hi in tiles(min_nm, max_nm)]


def ensure_windows(data: DataDir, site_id: str, min_nm: float, max_nm: float, *,
                   progress: Progress | None = None, jobs: int = 1) -> list[BuiltProduct]:
    """Build what a windowed site lacks over a range: its GDAS PWV first, then its months' tiles.

    Idempotent (built products are kept; ``build_products``).  ``progress(product_id,
    fraction, message)`` hears every builder.  Returns the products built now.
    """
    site = get_site(site_id)
    built: list[BuiltProduct] = []
    if site.pwv_source == "gdas":
        built += build_products([site_pwv_product(site.id)], data, progress=progress)
    built += build_products(window_products(site_id, min_nm, max_nm), data, jobs=jobs, progress=progress)
    return built
