"""Budgets as ECSV: an astropy Table with units, the request in its metadata (docs/api.md, "ECSV budgets").

One row per range and method.  Columns: ``range``, ``method``, ``min_wavelength`` and
``max_wavelength`` (nm), ``n_orders``, ``photon_limited``, ``rms``, ``p95_range`` (m/s), and
with ``target_precision_m_s`` also ``target_precision``, ``reachable``, ``telluric``,
``photon_needed`` (m/s), ``snr``, ``exposure_time`` (s) and ``telluric_floor`` (m/s).  A value
that JSON gives as ``null`` is NaN.  ``meta`` holds ``simulation_id``, ``request`` (the JSON
request, or the query of ``GET /v1/simulations/{id}/budget.ecsv``), ``provenance``,
``warnings`` and, with a target, ``nights_skipped`` and ``nights_start``.  Read it back with
``astropy.table.Table.read(text, format="ascii.ecsv")``.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import astropy.units as u
from astropy.table import Table

from api_schemas import BudgetResponse, MethodBudgetOut, RangeBudgetOut
from engine.sim import SimulationResult
from engine.sim.budgets import finite_or_none
from engine.sim.setup.ranges import WavelengthRange
from service.negotiation import preferred_media

__all__ = ["ECSV_MEDIA_TYPE", "budget_ecsv", "budget_table", "prefers_ecsv", "simulation_budget",
           "simulation_ranges"]

#: the media type the routes answer ECSV with (and accept in ``Accept``)
ECSV_MEDIA_TYPE = "text/ecsv"

_BASE = (("min_wavelength", u.nm), ("max_wavelength", u.nm), ("photon_limited", u.m / u.s),
         ("rms", u.m / u.s), ("p95_range", u.m / u.s))
_TARGET = (("target_precision", u.m / u.s), ("telluric", u.m / u.s), ("photon_needed", u.m / u.s),
           ("snr", None), ("exposure_time", u.s), ("telluric_floor", u.m / u.s))


_DESCRIPTIONS = {
    "range": "range name", "method": "RV extraction method", "min_wavelength": "lower edge, vacuum",
    "max_wavelength": "upper edge, vacuum", "n_orders": "orders inside the range",
    "photon_limited": "photon-limited precision (snr_photon or the exposure's per-order SNR)",
    "rms": "RMS over nights of the range's weighted nightly RV", "p95_range": "95th-percentile range",
    "target_precision": "requested RV precision", "reachable": "photon (+) telluric can reach it",
    "telluric": "telluric term (rms)", "photon_needed": "photon term that reaches the target",
    "snr": "SNR per pixel, the same in every order, that reaches the target",
    "exposure_time": "ETC exposure time that reaches the target", "telluric_floor": "best precision "
    "of any exposure when not reachable",
}


def _num(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _row(r: RangeBudgetOut, m: str, mb: MethodBudgetOut) -> dict[str, Any]:
    row: dict[str, Any] = {
        "range": r.name, "method": m, "n_orders": r.n_orders, "min_wavelength": r.min_nm,
        "max_wavelength": r.max_nm, "photon_limited": _num(r.photon_limited_m_s), "rms": _num(mb.rms_m_s),
        "p95_range": _num(mb.p95_range_m_s),
    }
    t = mb.for_target
    if t is not None:
        row.update(target_precision=t.target_m_s, reachable=t.reachable, telluric=_num(t.telluric_m_s),
                   photon_needed=_num(t.photon_m_s), snr=_num(t.snr), exposure_time=_num(t.exposure_s),
                   telluric_floor=_num(t.telluric_floor_m_s))
    return row


def budget_table(response: BudgetResponse, request: Mapping[str, Any]) -> Table:
    """The budget ``response`` as an astropy Table (module notes); ``request`` goes into ``meta``."""
    rows = [_row(r, m, mb) for r in response.ranges for m, mb in r.methods.items()]
    assert rows, "a budget has at least one range and one method"
    with_target = all("target_precision" in row for row in rows)
    names = ["range", "method", "min_wavelength", "max_wavelength", "n_orders", "photon_limited", "rms",
             "p95_range", *(["target_precision", "reachable", "telluric", "photon_needed", "snr",
                             "exposure_time", "telluric_floor"] if with_target else [])]
    table = Table(rows=[[row[n] for n in names] for row in rows], names=names)
    units = dict(_BASE + (_TARGET if with_target else ()))
    for name, unit in units.items():
        if unit is not None:
            table[name].unit = unit
    for name in names:
        table[name].description = _DESCRIPTIONS[name]
    table.meta.update(
        simulation_id=response.simulation_id, request=dict(request),
        provenance=response.provenance.model_dump(mode="json"), warnings=list(response.warnings),
    )
    if response.nights_skipped is not None:
        table.meta["nights_skipped"] = response.nights_skipped
    if response.nights_start is not None:
        table.meta["nights_start"] = response.nights_start
    return table


def budget_ecsv(response: BudgetResponse, request: Mapping[str, Any]) -> str:
    """:func:`budget_table` written as ECSV text."""
    buf = io.StringIO()
    budget_table(response, request).write(buf, format="ascii.ecsv")
    return buf.getvalue()


def simulation_budget(result: SimulationResult, ranges: Sequence[WavelengthRange], *, snr_photon: float,
                      snr_weights: float) -> BudgetResponse:
    """A stored simulation's budget over ``ranges`` (``engine.sim.budget``) as a budget object."""
    from engine.sim import budget
    from service.adapters.budgets import nights_skipped, nights_start, provenance_of

    rows = budget(result, list(ranges), snr_photon=snr_photon, snr_weights=snr_weights)
    out = [
        RangeBudgetOut(
            name=row.name, min_nm=float(row.min_nm), max_nm=float(row.max_nm), n_orders=int(row.n_orders),
            photon_limited_m_s=finite_or_none(row.photon_limited_m_s),
            methods={m: MethodBudgetOut(rms_m_s=finite_or_none(b.rms_m_s),
                                        p95_range_m_s=finite_or_none(b.p95_range_m_s))
                     for m, b in row.methods.items()},
        )
        for row in rows
    ]
    return BudgetResponse(simulation_id=str(result.key), provenance=provenance_of(result), ranges=out,
                          warnings=[str(w) for w in result.warnings], nights_skipped=nights_skipped(result),
                          nights_start=nights_start(result.config))



def simulation_ranges(result: SimulationResult, specs: Sequence[str]) -> tuple[WavelengthRange, ...]:
    """The ``range`` query values (presets or ``min-max``), else every preset inside the coverage.

    Without presets inside it, the whole coverage.  Raises ``InvalidRequest`` on ``range``.
    """
    from engine.sim.setup.ranges import BANDS, INSTRUMENTS
    from service.adapters.budgets import query_range
    from service.adapters.plan import InvalidRequest

    if specs:
        out = tuple(query_range(result, s) for s in specs)
        ids = [r.id for r in out]
        if len(set(ids)) != len(ids):
            raise InvalidRequest("range", f"ranges repeat: {ids}")
        return out
    cfg = result.config
    inside = tuple(r for r in (*INSTRUMENTS.values(), *BANDS.values())
                   if r.min_nm >= cfg.min_nm and r.max_nm <= cfg.max_nm)
    return inside or (query_range(result, None),)


def prefers_ecsv(accept: str, fmt: str | None = None) -> bool:
    """ECSV when ``?format=ecsv``, or when ``Accept`` ranks ``text/ecsv`` above JSON (q-values)."""
    if fmt is not None:
        return fmt == "ecsv"
    return preferred_media(accept, ("application/json", ECSV_MEDIA_TYPE)) == ECSV_MEDIA_TYPE
