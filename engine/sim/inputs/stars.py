"""Which data product holds a configuration's star, and the star of any inputs from it.

``SimulationConfig.star_source`` picks the stellar spectrum: ``"synthesis"`` (the
``stars/<preset>`` products, SME synthesis) or ``"phoenix"`` (the ``phoenix/<preset>``
products, PHOENIX-ACES HiRes; :mod:`engine.stars.phoenix_products`).  The product's
sha256 enters the simulation key through the inputs' checksums, so a PHOENIX run never
reuses a synthesis run's cache; ``star_source`` itself enters the physics only when it is
not the default.

:func:`ensure_star` builds (downloads) a configuration's star product when it is missing;
:class:`StarFromProducts` gives any other inputs source (analytic tellurics, for
instance) the configuration's star from the data products.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from engine.data.layout import DataDir
from engine.stars.uploads import UPLOAD_DIR, get_upload, is_upload, upload_spectrum

if TYPE_CHECKING:
    from engine.data.products import Product
    from engine.sim.config import SimulationConfig
    from engine.sim.inputs.types import InputsSource, SimulationInputs

__all__ = ["DEFAULT_STAR_SOURCE", "StarFromProducts", "check_upload_config", "ensure_star", "star_product_of",
           "star_range_nm"]

DEFAULT_STAR_SOURCE = "synthesis"


def star_product_of(config: SimulationConfig) -> Product:
    """The data product of the configuration's star for its ``star_source``."""
    if config.star_source == "phoenix":
        from engine.stars.phoenix_products import phoenix_star_product

        return phoenix_star_product(config.star)
    from engine.stars.products import star_product

    return star_product(config.star)


def star_range_nm(config: SimulationConfig) -> tuple[float, float]:
    """The wavelengths the inputs of ``config`` read its star over: the coverage widened by
    the velocity margin of :func:`engine.sim.inputs.types.input_margin_km_s` (+ 2 km/s)."""
    from engine.sim.inputs.types import _with_margin

    return _with_margin(config, config.min_nm, config.max_nm)


def check_upload_config(config: SimulationConfig, data: DataDir) -> None:
    """Check that an uploaded star exists in ``data``, covers :func:`star_range_nm` and samples
    ``config.resolving_power`` (:func:`engine.stars.uploads.check_upload_use`); nothing for other stars.

    Raises
    ------
    engine.stars.uploads.UploadUseError
        Unknown id, range not covered, or sampling too coarse (the message says which).
    """
    if not is_upload(config.star):
        return
    from engine.stars.uploads import check_upload_use, split_upload_id

    check_upload_use(get_upload(data, config.star), *star_range_nm(config), config.resolving_power,
                     split_upload_id(config.star)[1])


def ensure_star(config: SimulationConfig, data: DataDir, *, phoenix_url: str | None = None,
                timeout_s: float = 60.0,
                progress: Callable[[str, float, str], None] | None = None) -> Product:
    """The configuration's star product, built first when it is a downloaded one that is missing.

    Synthesis products are left to ``telluric-rv data build`` (their absence is reported
    when the inputs are loaded); PHOENIX products are fetched from ``phoenix_url``
    (default the official server) on first use.

    Raises
    ------
    engine.stars.phoenix.PhoenixError
        The PHOENIX files could not be downloaded or failed their checksums.
    """
    if config.star_source != "phoenix":
        return star_product_of(config)
    from engine.stars.phoenix import PHOENIX_URL
    from engine.stars.phoenix_products import ensure_phoenix_star

    return ensure_phoenix_star(data, config.star, base_url=phoenix_url or PHOENIX_URL, timeout_s=timeout_s,
                               progress=progress)


def _built_sha256(product: Product, data: DataDir) -> str:
    from engine.data.products import ProductError, product_status

    st = product_status(product, data)
    if st["state"] != "built" or not st.get("sha256"):
        raise ProductError(product.id, f"is {st['state']} in {data.root}; run "
                           f"`telluric-rv data build --only {product.group}`")
    return str(st["sha256"])


@dataclass(frozen=True)
class StarFromProducts:
    """Inputs of ``base`` whose star, for a non-default ``star_source``, is read from ``data``.

    With ``star_source="synthesis"`` it is ``base`` itself (same checksums, same key);
    otherwise the star product's sha256 joins ``base``'s checksums and its spectrum
    replaces ``base``'s star over the same wavelengths.  An uploaded star
    (``upload-<sha12>``, :mod:`engine.stars.uploads`) replaces it likewise, its full
    sha256 joining the checksums.  Frozen and picklable.
    """

    base: InputsSource
    data: DataDir

    def checksums(self, config: SimulationConfig) -> Mapping[str, str]:
        sums = dict(self.base.checksums(config))
        if is_upload(config.star):
            sums[f"{UPLOAD_DIR}/{config.star}"] = get_upload(self.data, config.star).sha256
            return sums
        if config.star_source == DEFAULT_STAR_SOURCE:
            return sums
        product = star_product_of(config)
        sums[product.id] = _built_sha256(product, self.data)
        return sums

    def prepare(self, config: SimulationConfig, min_nm: float, max_nm: float, *,
                progress: Callable[[str, float, str], None] | None = None,
                pool: Executor | None = None) -> list[str]:
        """``base.prepare`` where ``base`` builds what it reads on first use (a new site's windows,
        an on-demand star's segments), else nothing."""
        prepare = getattr(self.base, "prepare", None)
        return [] if prepare is None else list(prepare(config, min_nm, max_nm, progress=progress, pool=pool))

    def load(self, config: SimulationConfig, *, min_nm: float | None = None,
             max_nm: float | None = None) -> SimulationInputs:
        inputs = self.base.load(config, min_nm=min_nm, max_nm=max_nm)
        g = inputs.star_grid
        if is_upload(config.star):
            up = upload_spectrum(self.data, config.star, g.min_nm, g.max_nm)
            return dataclasses.replace(inputs, star_grid=up.grid, star_flux=up.flux,
                                       checksums=self.checksums(config),
                                       description=f"{inputs.description}; uploaded star {config.star}")
        if config.star_source == DEFAULT_STAR_SOURCE:
            return inputs
        from engine.stars.presets import get_star
        from engine.stars.products import load_star

        product = star_product_of(config)
        star = load_star(self.data, get_star(config.star), min_nm=g.min_nm, max_nm=g.max_nm, product=product)
        flux = np.array(star.flux, dtype=np.float64)
        flux.setflags(write=False)
        return dataclasses.replace(
            inputs, star_grid=star.grid, star_flux=flux, checksums=self.checksums(config),
            description=f"{inputs.description}; star {product.id} from {self.data.root}",
        )
