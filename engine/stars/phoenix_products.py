"""Data products of the ``phoenix`` group: the presets' spectra from PHOENIX-ACES HiRes.

``products/stars/phoenix/M2V.npz`` and ``.../G2V.npz`` are the PHOENIX-ACES-AGSS-COND-2011
HiRes spectra (Husser et al. 2013, A&A 553, A6) of each preset: the grid nodes that
bracket the preset's (Teff, log g, [M/H]) are downloaded (:class:`~engine.stars.phoenix.PhoenixGrid`:
cached under ``raw/phoenix/`` in the data directory, sha256 recorded at first download
and verified at every use), their fluxes interpolated trilinearly, then normalised,
resampled onto the native grid and rotationally broadened by
:func:`engine.stars.spectrum.finalise` with the continuum parameters of the synthesised
presets (:data:`engine.stars.products.CONTINUUM_PARAMS`): the same rules, another
origin.  The arrays are those of the ``stars`` products (``flux``, ``grid``, ``step``),
so :func:`engine.stars.products.load_star` reads both.

The range is the presets' 348-2510 nm, cut to what the server's wavelength file covers
(all of it on the official server; a mirror may hold a slice).  The download mirror and
its timeout are execution options (``Product.options``), not parameters: a mirror that
serves the same files builds the same product.  The group is in
:data:`engine.data.products.ONLINE_GROUPS`: ``telluric-rv data build`` builds it only with
``--only phoenix``, or a simulation with ``star_source="phoenix"`` builds its star on
first use (:func:`ensure_phoenix_star`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TypedDict, cast

import numpy as np

from engine.data.layout import DataDir
from engine.data.products import BuildContext, Product, build_products, product_status
from engine.data.store import read_json, save_arrays
from engine.stars.phoenix import PHOENIX_URL, PhoenixGrid, phoenix_filename
from engine.stars.presets import BUILT_PRESETS, get_star
from engine.stars.products import CONTINUUM_PARAMS, DEFAULT_MAX_NM, DEFAULT_MIN_NM, continuum_options_of
from engine.stars.sources import PhoenixSource

__all__ = [
    "LIBRARY",
    "PHOENIX_RAW",
    "PhoenixStarMeta",
    "build_phoenix_star",
    "ensure_phoenix_star",
    "phoenix_star_product",
    "products",
]

#: the PHOENIX library the products are made of (a parameter: another library is another product)
LIBRARY = "PHOENIX-ACES-AGSS-COND-2011"
#: folder of the downloaded PHOENIX files in the data directory (``DataDir.raw``)
PHOENIX_RAW = "phoenix"
#: ln(lambda) sampling of the interpolated fluxes before the native grid (R ~ 500,000, as HiRes)
PHOENIX_STEP = 2e-6


class PhoenixStarMeta(TypedDict):
    """The sidecar metadata of a PHOENIX star product: range, mirror, the files' sha256."""

    min_nm: float
    max_nm: float
    n: int
    base_url: str
    #: file name -> sha256 of the wavelength file and of every grid node interpolated
    phoenix_files_sha256: dict[str, str]
    normalisation: object


def build_phoenix_star(ctx: BuildContext) -> PhoenixStarMeta:
    """Builder of one PHOENIX star product (params: star, preset values, range, continuum).

    Raises
    ------
    engine.stars.phoenix.PhoenixError
        A file could not be downloaded or failed its checksum.
    """
    p = ctx.params
    base = get_star(str(p["star"]))
    preset = dataclasses.replace(
        base, teff_k=float(p["teff_k"]), logg=float(p["logg"]), mh=float(p["mh"]),
        vsini_km_s=float(p["vsini_km_s"]), limb_darkening=float(p["limb_darkening"]),
    )
    cache = ctx.data.raw(PHOENIX_RAW)
    base_url = str(p.get("base_url", PHOENIX_URL))
    source = PhoenixSource(cache, base_url, normalisation=str(p["normalisation"]), step=float(p["step"]),
                           continuum_options=continuum_options_of(p),
                           timeout_s=float(p.get("timeout_s", 60.0)))
    ctx.report(0.0, f"PHOENIX {LIBRARY} for {preset.id} from {base_url}")
    spec = source.spectrum(preset, float(p["min_nm"]), float(p["max_nm"]))
    recorded = cast(dict[str, str], read_json(cache / "checksums.json"))  # file name -> sha256
    bracket = PhoenixGrid.bracket(preset.teff_k, preset.logg, preset.mh)
    nodes = [phoenix_filename(*node) for node, _ in bracket]
    files = {f"WAVE_{LIBRARY}.fits": recorded[f"WAVE_{LIBRARY}.fits"], **{n: recorded[n] for n in nodes}}
    meta = {k: v for k, v in spec.meta.items() if k != "base_url"}  # the file: content only
    meta.update(preset=dataclasses.asdict(preset), library=LIBRARY, phoenix_files_sha256=files,
                weights=[[list(node), w] for node, w in bracket])
    grid = np.array([spec.grid.start, spec.grid.n], dtype=np.int64)
    save_arrays(ctx.output, {"flux": spec.flux, "grid": grid, "step": np.array([spec.grid.step])}, meta)
    return {"min_nm": spec.grid.min_nm, "max_nm": spec.grid.max_nm, "n": spec.grid.n, "base_url": base_url,
            "phoenix_files_sha256": files, "normalisation": spec.meta.get("normalisation")}


def phoenix_star_product(star_id: str, *, base_url: str = PHOENIX_URL, timeout_s: float = 60.0,
                         **params: object) -> Product:
    """The PHOENIX product of one preset (parameter overrides as for ``star_product``).

    ``base_url`` (a server root holding ``HiResFITS/``: ``https://``, ``http://`` or
    ``file://``) and ``timeout_s`` (per request) are options: they never change the product.
    """
    preset = get_star(star_id)
    return Product(
        id=f"phoenix/{star_id}", group="phoenix", relpath=f"stars/phoenix/{star_id}.npz", sources=(),
        builder=build_phoenix_star,
        params={"star": star_id, "library": LIBRARY, "teff_k": preset.teff_k, "logg": preset.logg,
                "mh": preset.mh, "vsini_km_s": preset.vsini_km_s, "limb_darkening": preset.limb_darkening,
                "min_nm": DEFAULT_MIN_NM, "max_nm": DEFAULT_MAX_NM, "step": PHOENIX_STEP,
                "normalisation": "blackbody_powerlaw", **CONTINUUM_PARAMS, **params},
        options={"base_url": base_url, "timeout_s": float(timeout_s)},
        description=(f"{preset.description}: PHOENIX-ACES HiRes (Husser et al. 2013) interpolated at "
                     f"Teff {preset.teff_k:g} K, log g {preset.logg:g}, [M/H] {preset.mh:+g}, "
                     f"v sin i {preset.vsini_km_s:g} km/s; downloaded on request"),
        limitations=("Trilinear interpolation of fluxes between PHOENIX grid nodes (100 K, 0.5 dex); "
                     "[alpha/M] = 0; the server publishes no checksums, so each file's sha256 is "
                     "recorded at first download (raw/phoenix/checksums.json)."),
    )


def products() -> list[Product]:
    """The products this group builds (one per preset)."""
    return [phoenix_star_product(s) for s in BUILT_PRESETS]


def ensure_phoenix_star(data: DataDir, star_id: str, *, base_url: str = PHOENIX_URL,
                        timeout_s: float = 60.0,
                        progress: Callable[[str, float, str], None] | None = None) -> Product:
    """The preset's PHOENIX product, built first if missing, stale or corrupt (downloads once).

    Raises
    ------
    engine.stars.phoenix.PhoenixError
        Offline, an unreachable mirror, a file missing there, or a checksum mismatch
        (:class:`~engine.stars.phoenix.PhoenixChecksumError`).
    """
    product = phoenix_star_product(star_id, base_url=base_url, timeout_s=timeout_s)
    if product_status(product, data)["state"] != "built":
        # download (and verify) first: offline fails here, before anything is written
        preset = get_star(star_id)
        grid = PhoenixGrid(data.raw(PHOENIX_RAW), base_url, timeout_s=timeout_s)
        for relpath in (f"WAVE_{LIBRARY}.fits",
                        *(phoenix_filename(*n) for n, _ in PhoenixGrid.bracket(preset.teff_k, preset.logg,
                                                                                preset.mh))):
            grid.fetch(relpath)
    build_products([product], data, progress=progress)
    return product

