"""Readiness: what a request's plan reads, what of it exists, what its job builds itself.

Two questions, answered separately (docs/operations.md, "Readiness"):

- **Can this budget be computed?**  Asked per request, by ``POST /v1/budgets`` and
  ``POST /v1/sweeps`` for what is not cached.  The plan's configuration names the
  products it reads (:func:`engine.sim.inputs.products.required_products`); each is
  *built*, *built on demand* (a site's telluric tiles and a GDAS site's PWV record,
  which the job's ``prepare`` builds, :func:`engine.sim.inputs.products.on_demand_products`;
  a PHOENIX star, downloaded before the job) or *missing* (only ``telluric-rv data
  build`` makes it).  A star synthesised on first use and an uploaded star are no
  product at all.  Only a missing product that no job builds refuses the request (503
  naming it and the command that builds it); with supplied inputs (``--analytic-inputs``)
  only the star of a non-default ``star_source`` is read from the products.
- **Can this server take work?**  ``GET /readyz``: the job store answers and the
  simulation cache can be written.  Its body lists the state of every registered product
  and whether the default configuration's products are built, for operators; a server
  without them is still ready for the requests that do not read them.

Product states are re-read at most every ``recheck_s`` seconds per product (a sidecar
read each), so a product built while the server runs is seen within that time.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from engine.data import DataDir
from engine.data.products import ONLINE_GROUPS, Product, all_products, product_status
from engine.sim import SimulationConfig
from engine.sim.inputs.products import on_demand_products, required_products
from engine.sim.inputs.stars import DEFAULT_STAR_SOURCE, star_product_of
from engine.stars.uploads import is_upload

__all__ = ["ON_DEMAND", "ProductNeed", "Readiness"]

#: what a job (or the request before it) builds itself, for the ``/readyz`` body
ON_DEMAND = (
    "telluric tiles of every site but Kitt Peak and Maunakea (and of custom sites), built by the job "
    "over the wavelengths its orders read",
    "the PWV record of a site whose PWV comes from GDAS, built by the job",
    "stars other than the built presets M2V and G2V (dwarf-sequence presets, stars by parameters), "
    "synthesised by the job over the wavelengths it reads",
    "PHOENIX-ACES stars (star_source: phoenix), downloaded before the job",
    "uploaded stars (POST /v1/stars): no product",
)


@dataclass(frozen=True)
class ProductNeed:
    """One data product a configuration reads, and whether it is there.

    Attributes
    ----------
    id, group : str
        The product (``tellurics/kitt_peak/03``) and its group (``tellurics``).
    state : str
        ``built``, ``stale`` or ``missing`` (:func:`engine.data.products.product_status`).
    on_demand : bool
        Whether the job (or the request, for a downloaded star) builds it when it is not built.
    """

    id: str
    group: str
    state: str
    on_demand: bool

    @property
    def available(self) -> bool:
        """Built, or built on demand."""
        return self.state == "built" or self.on_demand

    @property
    def build(self) -> str:
        """The command that builds it."""
        return f"telluric-rv data build --only {self.group}"

    @property
    def label(self) -> str:
        """``id (state)``: the ``missing`` entries of a 503 problem."""
        return f"{self.id} ({self.state})"

    def document(self) -> dict[str, str]:
        """The ``products`` entry of a 503 problem."""
        return {"id": self.id, "group": self.group, "state": self.state, "build": self.build}


class Readiness:
    """The data products' states, memoised per product (see the module notes).

    Parameters
    ----------
    data : engine.data.DataDir
        The server's data directory.
    supplied_inputs : bool
        Whether another source than the products gives the tellurics and stars
        (``--analytic-inputs``).
    recheck_s : float
        Longest time a product's state is reused.
    """

    def __init__(self, data: DataDir, *, supplied_inputs: bool, recheck_s: float = 5.0) -> None:
        self._data = data
        self._supplied = supplied_inputs
        self._recheck_s = recheck_s
        self._states: dict[str, tuple[float, str]] = {}
        self._lock = threading.Lock()

    def state(self, product: Product) -> str:
        """``built``, ``stale`` or ``missing``, re-read after ``recheck_s``."""
        now = time.monotonic()
        with self._lock:
            hit = self._states.get(product.id)
        if hit is not None and now - hit[0] <= self._recheck_s:
            return hit[1]
        state = str(product_status(product, self._data)["state"])
        with self._lock:
            self._states[product.id] = (now, state)
        return state

    def _reads(self, config: SimulationConfig) -> list[Product]:
        if not self._supplied:
            return required_products(config)
        # a supplied source gives the tellurics and the star, but a non-default star_source's
        # star comes from the products (engine.sim.inputs.stars.StarFromProducts)
        if is_upload(config.star) or config.star_source == DEFAULT_STAR_SOURCE:
            return []
        return [star_product_of(config)]

    def needs(self, config: SimulationConfig) -> list[ProductNeed]:
        """Every product ``config`` reads, with its state and whether a job builds it."""
        built_by_job = {p.id for p in on_demand_products(config)}
        return [ProductNeed(id=p.id, group=p.group, state=self.state(p),
                            on_demand=p.id in built_by_job or p.group in ONLINE_GROUPS)
                for p in self._reads(config)]

    def missing(self, config: SimulationConfig) -> list[ProductNeed]:
        """The products ``config`` reads that are not built and that no job builds (refusing it)."""
        return [n for n in self.needs(config) if not n.available]

    def products(self) -> dict[str, str]:
        """The state of every registered product (``/readyz``), by id."""
        return {p.id: self.state(p) for p in all_products()}

    def default_configuration(self) -> dict[str, Any]:
        """Whether the products of the default configuration (the M2V star at Kitt Peak) are all built."""
        missing = [n.label for n in self.missing(SimulationConfig())]
        return {"ready": not missing, "missing": missing}

    @staticmethod
    def cache_problem(cache_root: Path) -> str | None:
        """``None`` when the simulation cache can be written (or created), else what is wrong.

        Names the folder relative to the data directory (the probes do not reveal paths).
        """
        folder = Path(cache_root)
        probe = folder
        while not probe.exists() and probe.parent != probe:
            probe = probe.parent
        if not probe.is_dir():
            return f"{folder.parent.name}/{folder.name} is not a folder"
        if not os.access(probe, os.W_OK | os.X_OK):
            return f"{folder.parent.name}/{folder.name} cannot be written by the server's user"
        return None
