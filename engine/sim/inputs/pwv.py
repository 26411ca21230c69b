"""The PWV of the mismatched templates each night.

Today's convention (the studies', ``mismatch_pwv="same_night"``): the mismatched
site's templates are scaled to the true night's PWV (mm), each with its own
reference PWV: :math:`a^{mis}_{n,H_2O} = X_n\\, \\mathrm{PWV}_n / \\mathrm{PWV}^{mis}_{ref}(m_n)`.
With ``"own"`` the mismatched site draws its own: night ``n`` of month ``m`` takes a
draw (with replacement) from the mismatched site's PWV climatology of month ``m``
(its median with ``pwv_model="monthly_median"``), from the seeded stream
:data:`MISMATCH_PWV_STREAM` of the configuration's seed, so the true site's draws
(stream 2) are untouched.  ``"auto"`` is ``same_night`` for Maunakea (the fiducial
study's mismatched site: bit for bit today's templates) and ``own`` for every other
mismatched site.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from engine.sim.config import SimulationConfig
    from engine.sim.inputs.types import SimulationInputs

__all__ = ["MISMATCH_PWV_STREAM", "SAME_NIGHT_SITES", "mismatch_pwv_mm", "mismatch_pwv_mode"]

#: SeedSequence spawn key of the mismatched site's own PWV draws (the nights use 1-3)
MISMATCH_PWV_STREAM = 4
#: mismatched sites that take the true night's PWV under ``mismatch_pwv="auto"``
SAME_NIGHT_SITES: tuple[str, ...] = ("maunakea",)


def mismatch_pwv_mode(config: SimulationConfig) -> str:
    """``"same_night"`` or ``"own"``: what ``config.mismatch_pwv`` means for its mismatch site."""
    if config.mismatch_pwv != "auto":
        return str(config.mismatch_pwv)
    return "same_night" if config.mismatch_site in SAME_NIGHT_SITES else "own"


def mismatch_pwv_mm(config: SimulationConfig, month: NDArray[np.int64], true_pwv_mm: NDArray[np.float64],
                    inputs: SimulationInputs) -> NDArray[np.float64]:
    """PWV (mm) of the mismatched templates per night (module docstring).

    ``inputs.mismatch_pwv_samples_mm`` holds the mismatched site's climatology; inputs
    without one (analytic) draw from the true site's samples, on the mismatch stream.
    """
    if mismatch_pwv_mode(config) == "same_night":
        return true_pwv_mm
    samples = inputs.mismatch_pwv_samples_mm or inputs.pwv_samples_mm
    rng = np.random.default_rng(np.random.SeedSequence([int(config.seed), MISMATCH_PWV_STREAM]))
    out = np.empty(month.size, dtype=np.float64)
    for m in range(1, 13):
        sel = month == m
        if not np.any(sel):
            continue
        s = np.asarray(samples[m - 1], dtype=np.float64)
        if config.pwv_model == "monthly_median":
            out[sel] = np.median(s)
        else:
            out[sel] = rng.choice(s, size=int(sel.sum()), replace=True)
    out.setflags(write=False)
    return out
