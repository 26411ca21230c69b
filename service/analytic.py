"""Analytic simulation inputs for the service (demos, benchmarks, tests): no data products.

:class:`AnalyticInputsLoader` is the ``inputs_loader`` of :func:`service.app.create_app`
built on ``engine.sim.analytic_inputs`` (Gaussian-line star and tellurics): a real
engine run on analytic spectra.  It is a frozen dataclass, so it pickles into the
worker processes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["AnalyticInputsLoader"]


@dataclass(frozen=True)
class AnalyticInputsLoader:
    """``loader(config, data) -> SimulationInputs`` from analytic Gaussian-line spectra.

    Parameters
    ----------
    seed : int
        Seed of the line draws and PWV samples (``engine.sim.analytic_inputs``).
    star_lines_per_nm, telluric_lines_per_nm : float
        Line densities at 1 um.
    """

    seed: int = 1
    star_lines_per_nm: float = 1.0
    telluric_lines_per_nm: float = 0.2

    def __call__(self, config: Any, data: Any = None) -> Any:
        from engine.sim import analytic_inputs

        return analytic_inputs(
            config,
            seed=self.seed,
            star_lines_per_nm=self.star_lines_per_nm,
            telluric_lines_per_nm=self.telluric_lines_per_nm,
        )

    def checksums(self, config: Any, data: Any = None) -> Mapping[str, str]:
        """The checksums the inputs carry (they enter the simulation key)."""
        return dict(self(config, data).checksums)
