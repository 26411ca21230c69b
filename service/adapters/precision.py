"""The inverse ETC answer of a budget (``target_precision_m_s``): per range and method, what reaches it.

The engine's :func:`engine.trade.precision.precision_answer` on the budget's own figures: the
method's RMS over the range is the telluric term, the range's orders' photon sigma at SNR 1
the photon term, and the request's ``exposure`` (when given) the ETC whose time is solved
for (docs/trade_studies.md, "The inverse question").
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from api_schemas import PrecisionOut, RangeBudgetOut
from engine.sim import SimulationResult
from engine.sim.budgets import finite_or_none, orders_in_range
from engine.trade.exposure import Exposure, electrons_per_pixel
from engine.trade.precision import PrecisionAnswer, PrecisionError, precision_answer
from service.adapters.plan import BudgetPlan, InvalidRequest

__all__ = ["attach_precision", "exposure_teff_k", "precision_out"]


def exposure_teff_k(plan: BudgetPlan) -> float:
    """The temperature of the blackbody that shapes the star's SED in the exposure's photon counts.

    A preset's or a star by parameters' own Teff; for an uploaded star (continuum-normalised,
    its flux carries no SED) the ``teff_k`` given with it, which
    :func:`service.adapters.budgets.check_upload_star` requires whenever there is an exposure.
    """
    from api_schemas import StarUpload
    from engine.stars.presets import get_star

    star = plan.request.star
    if isinstance(star, StarUpload):
        if star.teff_k is None:
            raise InvalidRequest("star.teff_k", "an exposure needs the uploaded star's Teff: give "
                                 "star.teff_k (K)")
        return float(star.teff_k)
    return float(get_star(plan.config.star).teff_k)


def precision_out(a: PrecisionAnswer, method: str, range_name: str) -> PrecisionOut:
    """The API form of one answer (``null`` where not finite; a note when not reachable)."""
    note = None
    if not a.reachable:
        note = (f"the telluric term of {method} over {range_name} ({a.telluric_m_s:.4g} m/s) is not below "
                f"the target {a.target_m_s:.4g} m/s: no exposure reaches it; its floor is "
                f"{a.telluric_floor_m_s:.4g} m/s")
    return PrecisionOut(
        target_m_s=a.target_m_s, reachable=a.reachable, telluric_m_s=finite_or_none(a.telluric_m_s),
        photon_m_s=finite_or_none(a.photon_m_s), snr=finite_or_none(a.snr),
        exposure_s=None if a.exposure_s is None else finite_or_none(a.exposure_s),
        telluric_floor_m_s=finite_or_none(a.telluric_floor_m_s), note=note,
    )


def attach_precision(result: SimulationResult, plan: BudgetPlan,
                     ranges: Sequence[RangeBudgetOut]) -> list[RangeBudgetOut]:
    """``ranges`` with each method's ``for_target`` filled in (a range without orders is left as is).

    Raises
    ------
    InvalidRequest
        On ``target_precision_m_s`` when the exposure-time solve finds no root.
    """
    target = plan.request.target_precision_m_s
    assert target is not None
    cfg = result.config
    spec = plan.request.exposure
    exposure = None if spec is None else Exposure(**spec.model_dump())
    electrons = None if exposure is None else electrons_per_pixel(
        exposure, result.order_center_nm, cfg.resolving_power, cfg.sampling_px_per_resel,
        exposure_teff_k(plan))
    sigma1 = np.asarray(result.photon_sigma_snr1_m_s, dtype=np.float64)
    out: list[RangeBudgetOut] = []
    for row, wr in zip(ranges, plan.ranges, strict=True):
        idx = orders_in_range(result, wr.min_nm, wr.max_nm)
        if idx.size == 0:
            out.append(row)
            continue
        methods = {}
        for m, mb in row.methods.items():
            tel = math.nan if mb.rms_m_s is None else float(mb.rms_m_s)
            try:
                a = precision_answer(float(target), tel, sigma1[idx], exposure=exposure,
                                     electrons=None if electrons is None else electrons[idx])
            except PrecisionError as exc:
                raise InvalidRequest("target_precision_m_s", f"{m} over {row.name}: {exc}") from exc
            methods[m] = mb.model_copy(update={"for_target": precision_out(a, m, row.name)})
        out.append(row.model_copy(update={"methods": methods}))
    return out
