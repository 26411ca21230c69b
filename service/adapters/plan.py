"""A budget request in engine terms (:class:`BudgetPlan`); the error naming a failing field."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from api_schemas import BudgetRequest
from engine.sim import SimulationConfig
from engine.sim.setup.ranges import WavelengthRange

__all__ = ["BudgetPlan", "InvalidRequest"]


class InvalidRequest(ValueError):
    """A well-formed request the engine or the service limits reject (answered as 422).

    Parameters
    ----------
    field : str
        Dotted path of the failing field (``ranges.2.preset``, ``nights.n_nights``).
    message : str
        What is wrong and how to fix it.
    limit : mapping, optional
        ``{"name", "value", "limit"}`` when a service limit was exceeded.
    """

    def __init__(self, field: str, message: str, *, limit: Mapping[str, Any] | None = None) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message
        self.limit = dict(limit) if limit else None


@dataclass(frozen=True)
class BudgetPlan:
    """A validated request in engine terms."""

    request: BudgetRequest
    config: SimulationConfig
    ranges: tuple[WavelengthRange, ...]  #: labelled with the request's names
    methods: tuple[str, ...]
    #: the orders the ranges hold (computed and cached on their own); None: every order
    orders: tuple[int, ...] | None = None

    @property
    def budget_key(self) -> tuple[Any, ...]:
        """Identity of the reduction (given the simulation): ranges, SNRs, methods, exposure, star Teff."""
        return (
            tuple((r.id, r.min_nm, r.max_nm) for r in self.ranges),
            self.request.snr_photon,
            self.request.snr_weights,
            self.methods,
            None if self.request.uncertainty is None else self.request.uncertainty.model_dump_json(),
            self.request.exposure.model_dump_json() if self.request.exposure is not None else None,
            self.request.target_precision_m_s,
            getattr(self.request.star, "teff_k", None),  # an upload's exposure Teff: not in the sim key
        )
