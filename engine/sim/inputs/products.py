"""Inputs from the data products: the products a configuration needs, their checksums, ``load_inputs``."""

from __future__ import annotations

import os
import threading
import weakref
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from engine.data.layout import DataDir
from engine.data.products import Product
from engine.data.unpacked import small_pages
from engine.grid import LogGrid
from engine.sim.config import SimulationConfig
from engine.sim.inputs.pwv import mismatch_pwv_mode
from engine.sim.inputs.types import (
    FixedInputs,
    InputsSource,
    SimulationInputs,
    SiteTemplates,
    _readonly,
    _with_margin,
    site_position,
)
from engine.stars.uploads import UPLOAD_DIR, get_upload, is_upload, upload_spectrum

__all__ = [
    "ProductInputs", "as_source", "data_checksums", "load_inputs", "on_demand_products", "prepare_inputs",
    "prepare_star", "required_products",
]


def _site_window(config: SimulationConfig) -> tuple[float, float]:
    """The wavelengths a configuration's inputs cover (its range plus the velocity margins): the
    telluric tiles of its data checksums, whichever of them a request builds."""
    return _with_margin(config, config.min_nm, config.max_nm)


def on_demand_products(config: SimulationConfig) -> list[Product]:
    """The products of :func:`required_products` that a simulation's ``prepare`` builds when first
    used: the windows of sites built per window and the GDAS PWV of a site that takes its PWV
    from GDAS (:mod:`engine.atmosphere.windows`).  The others come from ``telluric-rv data build``."""
    from engine.atmosphere.climate_products import site_pwv_product
    from engine.atmosphere.sites import get_site
    from engine.atmosphere.windows import is_windowed, window_products

    out: list[Product] = []
    for site in dict.fromkeys((config.site, config.mismatch_site)):
        if is_windowed(site):
            if get_site(site).pwv_source == "gdas":
                out.append(site_pwv_product(site))
            out.extend(window_products(site, *_site_window(config)))
    return list({p.id: p for p in out}.values())


def required_products(config: SimulationConfig) -> list[Product]:
    """The data products a configuration reads: the true site's PWV record (Kitt Peak's
    SuomiNet product; a GDAS site's ``sites/<site>_pwv``; none for published or custom
    statistics), every telluric product of its true and mismatch sites (their windows for
    the sites built per window), and its star's product for its ``star_source``
    (:func:`engine.sim.inputs.stars.star_product_of`)."""
    from engine.data.products import all_products
    from engine.sim.inputs.stars import star_product_of

    tokens = {config.site, config.mismatch_site, config.star}
    star = None if is_upload(config.star) else star_product_of(config).id  # an upload is no product
    pwv_ids = {f"sites/{config.site}_pwv"}
    if mismatch_pwv_mode(config) == "own":
        pwv_ids.add(f"sites/{config.mismatch_site}_pwv")
    fixed = [p for p in all_products() if p.id == star or p.id in pwv_ids
             or (p.group not in ("stars", "phoenix", "sites") and set(p.id.split("/")) & tokens)]
    return fixed + [p for p in on_demand_products(config) if p.id not in {q.id for q in fixed}]


def data_checksums(config: SimulationConfig, data: DataDir) -> dict[str, str]:
    """sha256 of every built data product a configuration reads (from the sidecars).

    The true site's PWV product and every product whose id names the star or
    one of the two sites are included; missing products are skipped (loading them
    fails later with a message saying how to build them).  Telluric products built
    from fetched HITRAN lines add those files (``hitran_lines/<species>/<range>``), so
    the provenance names the route.  Products built on demand (windows, a GDAS site's PWV)
    enter by their content address ``key:<Product.key()>``, known before they are built,
    so the key of a simulation that builds them is the same before and after.
    """
    from engine.atmosphere.products import route_checksums
    from engine.data.products import product_status, resolve_product

    on_demand = {p.id: p for p in on_demand_products(config)}
    out: dict[str, str] = {}
    if is_upload(config.star):  # content-addressed: the full sha256 of its normalised arrays
        out[f"{UPLOAD_DIR}/{config.star}"] = get_upload(data, config.star).sha256
    if _on_demand(config):  # no product: the star's recipe is its checksum (engine.stars.ondemand)
        from engine.stars.ondemand import recipe_checksum
        from engine.stars.presets import get_star

        out[f"stars/{config.star}"] = recipe_checksum(get_star(config.star))
    for p in required_products(config):
        if p.id in on_demand:
            out[p.id] = "key:" + resolve_product(p, data).key()
            continue
        st = product_status(p, data)
        if st["state"] == "built" and st.get("sha256"):
            out[p.id] = str(st["sha256"])
            out.update(route_checksums(st))
    return out


def _on_demand(config: SimulationConfig) -> bool:
    """Whether the configuration's star is synthesised on first use (no built product)."""
    from engine.stars.ondemand import is_on_demand

    return config.star_source == "synthesis" and is_on_demand(config.star) and not is_upload(config.star)


def prepare_star(config: SimulationConfig, data: DataDir, min_nm: float, max_nm: float, *,
                 progress: Callable[[float, str], None] | None = None, pool: Executor | None = None) -> None:
    """Synthesise the missing segments of an on-demand star that ``load_inputs(config, data,
    min_nm=min_nm, max_nm=max_nm)`` reads, reporting ``star: segment i/n``; else nothing.

    ``pool``: where the segments run (a Dask cluster's executor: one task each,
    :func:`engine.stars.synthesis.isolated_segment`); None, this machine's processes.
    """
    if not _on_demand(config):
        return
    from engine.stars.ondemand import synthesize_segments
    from engine.stars.presets import get_star

    lo, hi = _with_margin(config, min_nm, max_nm)
    synthesize_segments(data, get_star(config.star), lo, hi, progress=progress, pool=pool)


def prepare_inputs(config: SimulationConfig, data: DataDir, *,
                   progress: Callable[[str, float, str], None] | None = None, jobs: int = 1,
                   min_nm: float | None = None, max_nm: float | None = None) -> list[str]:
    """Build the products a configuration's inputs over ``[min_nm, max_nm]`` read that are built on
    demand (the telluric tiles of the sites built in tiles, a GDAS site's PWV), reporting
    ``progress("site-products", fraction, message)``.

    The range is that of the orders to compute (default: the configuration's coverage),
    widened by the inputs' velocity margins as :func:`load_inputs` reads it: only the
    tiles those orders read are built (:mod:`engine.atmosphere.windows`).  Returns the ids
    of the products built now (none when they all exist).
    """
    from engine.atmosphere.windows import ensure_windows, is_windowed

    sites = [s for s in dict.fromkeys((config.site, config.mismatch_site)) if is_windowed(s)]
    read = _with_margin(config, config.min_nm if min_nm is None else min_nm,
                        config.max_nm if max_nm is None else max_nm)
    built: list[str] = []
    for i, site in enumerate(sites):
        def report(pid: str, fraction: float, message: str, i: int = i) -> None:
            if progress is not None:
                progress("site-products", min(1.0, (i + 0.5) / len(sites)), f"{pid}: {message}")
        done = ensure_windows(data, site, *read, progress=report, jobs=jobs)
        built += [b["id"] for b in done]
    if progress is not None and built:
        progress("site-products", 1.0, f"built {len(built)} site products")
    return built


def _site_templates(data: DataDir, site: str, lo: float, hi: float, species: Sequence[str]) -> SiteTemplates:
    """Twelve monthly states of one site, sliced to a common grid, held as float32.

    Months are read in float32 (the products' precision, without a float64 copy on the
    way): 12 months x 6 species over 350-2500 nm are 1.1 GB instead of 2.3 GB.  Each
    order's slice is cast back to float64, and the observation and every template read
    the same values.  Two threads read the months (each its own months, whole: the same
    arrays as one by one): the copies out of the memory-mapped products are page faults
    and memory passes that numpy runs without the GIL, 1.0-1.4 s -> 0.4-0.5 s for both
    sites over 350-2500 nm on two cores (the study's workers wait for them).
    """
    from engine.atmosphere import load_telluric_state

    def month(m: int) -> tuple[LogGrid, float, dict[str, NDArray[np.float32]]]:
        st = load_telluric_state(data, site, m, min_nm=lo, max_nm=hi, dtype=np.float32)
        return st.grid, float(st.pwv_ref_mm), {sp: np.asarray(st.tau[sp], dtype=np.float32)
                                              for sp in species if sp in st.tau}

    with small_pages(), ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1),
                                           thread_name_prefix="site-months") as threads:
        months = list(threads.map(month, range(1, 13)))  # in month order whatever finishes first
    grids = [g for g, _, _ in months]
    refs = [r for _, r, _ in months]
    raw = [t for _, _, t in months]
    del months
    start = max(g.start for g in grids)
    stop = min(g.stop for g in grids)
    grid = LogGrid(start=start, n=stop - start, step=grids[0].step)
    taus: list[dict[str, NDArray[np.float32]]] = []
    for g, month_tau in zip(grids, raw, strict=True):
        sl = g.slice_of(grid)
        out: dict[str, NDArray[np.float32]] = {}
        for sp, arr in month_tau.items():
            v = arr[sl]
            v.setflags(write=False)
            out[sp] = v
        taus.append(out)
    lat, lon, alt = site_position(site)
    return SiteTemplates(site=site, grid=grid, tau=tuple(taus), pwv_ref_mm=tuple(refs),
                         latitude_deg=lat, longitude_deg=lon, altitude_m=alt)


def load_inputs(config: SimulationConfig, data: DataDir, *, min_nm: float | None = None,
                max_nm: float | None = None) -> SimulationInputs:
    """Read the inputs of a configuration from the built data products.

    Reads the star (``engine.stars.load_star``, the product of ``config.star_source``),
    twelve monthly telluric states of both sites (``engine.atmosphere.load_telluric_state``)
    and the PWV climatology of the true site (``engine.atmosphere.load_pwv_climatology``), over the simulated
    range plus the velocity margins of :func:`input_margin_km_s`.

    Raises
    ------
    engine.data.ProductError
        A product is missing or stale (the message names the build command).
    """
    from engine.atmosphere import load_pwv_climatology
    from engine.stars import load_star

    lo, hi = _with_margin(config, config.min_nm if min_nm is None else min_nm,
                          config.max_nm if max_nm is None else max_nm)
    from engine.sim.inputs.stars import star_product_of
    from engine.stars.presets import get_star

    if is_upload(config.star):  # a user's spectrum as given (engine.stars.uploads)
        star = upload_spectrum(data, config.star, lo, hi)
    elif _on_demand(config):  # synthesised over [lo, hi] on first use, cached by segment
        from engine.stars.ondemand import ondemand_star

        star = ondemand_star(data, get_star(config.star), lo, hi)
    else:  # the preset's own product unless another star_source names one (engine.sim.inputs.stars)
        other = {} if config.star_source == "synthesis" else {"product": star_product_of(config)}
        star = load_star(data, get_star(config.star), min_nm=lo, max_nm=hi, **other)
    checksums = data_checksums(config, data)
    true = _shared_site_templates(data, config.site, lo, hi, config.species, checksums)
    mism = _shared_site_templates(data, config.mismatch_site, lo, hi, config.species, checksums)
    clim = load_pwv_climatology(data, config.site)
    pwv = tuple(_readonly(np.asarray(clim.samples(m), dtype=np.float64)) for m in range(1, 13))
    own = None
    if mismatch_pwv_mode(config) == "own":  # the mismatched site draws its own (engine.sim.inputs.pwv)
        mclim = load_pwv_climatology(data, config.mismatch_site)
        own = tuple(_readonly(np.asarray(mclim.samples(m), dtype=np.float64)) for m in range(1, 13))
    return SimulationInputs(
        star_grid=star.grid, star_flux=_readonly(star.flux), true=true, mismatch=mism,
        pwv_samples_mm=pwv, checksums=checksums,
        description=f"data products in {data.root}", mismatch_pwv_samples_mm=own,
    )


#: Site templates in memory, by what they were read from: data directory, site, range,
#: species and the sha256 of the site's telluric products.  Weak: an entry lives as long
#: as some inputs hold it, so the study's second star shares the first star's 1.1 GB
#: of optical depths (read-only arrays) instead of reading them again, and nothing is
#: kept once every simulation that read them is gone.
_SITES: weakref.WeakValueDictionary[tuple[Any, ...], SiteTemplates] = weakref.WeakValueDictionary()


_SITES_LOCK = threading.Lock()  # one read of a site at a time: concurrent loads of one key read it once


def _shared_site_templates(data: DataDir, site: str, lo: float, hi: float, species: Sequence[str],
                           checksums: Mapping[str, str]) -> SiteTemplates:
    """:func:`_site_templates`, shared with every other load of the same products and range."""
    from engine.atmosphere.sites import get_site

    prefix = f"tellurics/{get_site(site).slug}/"
    shas = tuple(sorted((k, v) for k, v in checksums.items() if k.startswith(prefix)))
    key = (str(data.root.resolve()), site, lo, hi, tuple(species), shas)
    with _SITES_LOCK:
        hit = _SITES.get(key)
        if hit is None:
            hit = _site_templates(data, site, lo, hi, species)
            _SITES[key] = hit
        return hit


@dataclass(frozen=True)
class ProductInputs:
    """The built data products of one data directory (:func:`load_inputs`)."""

    data: DataDir

    def checksums(self, config: SimulationConfig) -> Mapping[str, str]:
        return data_checksums(config, self.data)

    def load(self, config: SimulationConfig, *, min_nm: float | None = None,
             max_nm: float | None = None) -> SimulationInputs:
        return load_inputs(config, self.data, min_nm=min_nm, max_nm=max_nm)

    def prepare(self, config: SimulationConfig, min_nm: float, max_nm: float, *,
                progress: Callable[[str, float, str], None] | None = None,
                pool: Executor | None = None) -> list[str]:
        """Build what :meth:`load` of ``[min_nm, max_nm]`` reads that is built on first use.

        A new site's telluric tiles over the range (:func:`prepare_inputs`, stage
        ``site-products``) and an on-demand star's
        segments over the range (:func:`prepare_star`, stage ``star``; on ``pool`` when
        given, e.g. the Dask cluster that runs the orders).  Returns the ids of the site
        products built now.
        """
        built = prepare_inputs(config, self.data, progress=progress, jobs=min(2, os.cpu_count() or 1),
                               min_nm=min_nm, max_nm=max_nm)
        prepare_star(config, self.data, min_nm, max_nm,
                     progress=None if progress is None else (lambda f, m: progress("star", f, m)), pool=pool)
        return built


def as_source(obj: InputsSource | DataDir | SimulationInputs) -> InputsSource:
    """A data directory reads its products, inputs are used as given, a source is itself."""
    if isinstance(obj, DataDir):
        return ProductInputs(obj)
    if isinstance(obj, SimulationInputs):
        return FixedInputs(obj)
    if isinstance(obj, InputsSource):
        return obj
    raise TypeError(f"{type(obj).__name__}: pass a DataDir, SimulationInputs or an InputsSource "
                    "(checksums(config), load(config))")
