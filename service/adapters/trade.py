"""Adapters of the trade-study engine code to the API models (shared by routes and CLI)."""

from __future__ import annotations

from typing import Any

import numpy as np

from api_schemas import InstrumentOut, OrderSelectionOut, SelectedOrder
from engine.sim import SimulationResult
from engine.sim.budgets import finite_or_none
from engine.sim.setup.instruments import ARMS, InstrumentArm
from engine.trade.selection import OrderSelection
from service.adapters.plan import InvalidRequest

__all__ = ["instrument_out", "list_instruments", "run_selection", "selection_out"]


def instrument_out(arm: InstrumentArm) -> InstrumentOut:
    return InstrumentOut(
        id=arm.id, min_nm=arm.min_nm, max_nm=arm.max_nm, resolving_power=arm.resolving_power,
        sampling_px_per_resel=arm.sampling_px_per_resel, n_orders=arm.n_orders, site=arm.site,
        order_edges_nm=list(arm.order_edges_nm) if arm.order_edges_nm else None,
        source=arm.source, description=arm.description,
    )


def list_instruments() -> list[InstrumentOut]:
    """The built-in table, then the stored user arms."""
    from service.instruments import _active, lookup

    lookup("EFE_VIS")  # opens the default store when none is
    user = _active.all() if _active is not None else []
    return [instrument_out(a) for a in (*ARMS.values(), *user)]


def selection_out(result: SimulationResult, sel: OrderSelection, snr: float | None) -> OrderSelectionOut:
    dropped = set(sel.dropped)
    return OrderSelectionOut(
        simulation_id=str(result.key), method=sel.method, range=sel.range_name, snr=snr, exact=sel.exact,
        chosen=list(sel.chosen), dropped=list(sel.dropped),
        error_all_m_s=finite_or_none(sel.error_all_m_s),
        error_chosen_m_s=finite_or_none(sel.error_chosen_m_s),
        photon_all_m_s=finite_or_none(sel.photon_all_m_s),
        telluric_all_m_s=finite_or_none(sel.telluric_all_m_s),
        photon_chosen_m_s=finite_or_none(sel.photon_chosen_m_s),
        telluric_chosen_m_s=finite_or_none(sel.telluric_chosen_m_s),
        n_nights_used=sel.n_nights_used,
        error_all_holdout_m_s=finite_or_none(sel.error_all_holdout_m_s),
        error_chosen_holdout_m_s=finite_or_none(sel.error_chosen_holdout_m_s),
        orders=[
            SelectedOrder(
                order=i, center_nm=float(result.order_center_nm[i]),
                rms_m_s=finite_or_none(sel.order_rms_m_s[i]),
                photon_m_s=finite_or_none(sel.order_photon_m_s[i]), chosen=i not in dropped,
                drop_cost_m_s=finite_or_none(sel.drop_cost_m_s[i]) if i in dropped else None,
            )
            for i in sel.orders
        ],
    )


def run_selection(result: SimulationResult, method: str, range_spec: str | None, snr: float,
                  exposure: dict[str, Any] | None = None, teff_k: float | None = None) -> OrderSelectionOut:
    """Validate, select (``engine.trade.selection.select_orders``), convert (InvalidRequest names a field).

    With ``exposure``, the photon model's SED is a blackbody of the star's Teff: the
    preset's, or ``teff_k`` for an uploaded star (required there, refused for the others,
    whose Teff is their own).
    """
    from engine.sim.result import BudgetError
    from engine.sim.setup.ranges import WavelengthRange, resolve_range
    from engine.stars.presets import get_star
    from engine.stars.uploads import is_upload
    from engine.trade.exposure import Exposure, ExposureError, snr_per_order
    from engine.trade.selection import select_orders

    cfg = result.config
    if method not in result.rv_m_s:
        raise InvalidRequest("method", f"{method!r} is not in this simulation; "
                             f"choose from {list(result.rv_m_s)}")
    if range_spec is None:
        wr = WavelengthRange("coverage", float(cfg.min_nm), float(cfg.max_nm), "custom")
    else:
        try:
            wr = resolve_range(range_spec)
        except ValueError as exc:
            raise InvalidRequest("range", str(exc)) from exc
    snr_arg: Any = snr
    if teff_k is not None and not is_upload(cfg.star):
        raise InvalidRequest("teff_k", f"{cfg.star} has its own Teff; teff_k is for an uploaded star only")
    if exposure:
        if is_upload(cfg.star) and teff_k is None:
            raise InvalidRequest("teff_k", "an exposure's photon counts carry the magnitude to each order "
                                 "along a blackbody of the star's Teff, and an uploaded spectrum is "
                                 "continuum-normalised: give teff_k (K), or snr instead of magnitude")
        try:
            e = Exposure(**exposure)
        except ExposureError as exc:
            raise InvalidRequest(exc.field, str(exc)) from exc
        except TypeError as exc:
            raise InvalidRequest("exposure", str(exc)) from exc
        snr_arg = snr_per_order(e, result.order_center_nm, cfg.resolving_power, cfg.sampling_px_per_resel,
                                float(teff_k) if teff_k is not None else get_star(cfg.star).teff_k)
    try:
        sel = select_orders(result, method, wr, snr_arg)
    except BudgetError as exc:
        raise InvalidRequest(exc.field, str(exc)) from exc
    return selection_out(result, sel, None if exposure else float(np.asarray(snr)))
