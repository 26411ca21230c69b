"""Parameter sweeps as a composition of ordinary budget jobs.

A sweep is a base :class:`~api_schemas.BudgetRequest` and axes; its grid is the Cartesian
product of the axes (:func:`expand`).  Each grid point is an ordinary budget request:
planned with the service's ``plan`` (``service.adapters.budgets.plan_budget``), looked up with
``state.lookup(plan)`` and, when not cached, submitted as an ordinary job
(``state.submit(key, plan)``).  So a sweep reuses every cached simulation and order, shares
computations with identical concurrent budgets (single flight), and obeys the job limits.

A sweep is admitted whole or refused whole: its uncached points are submitted as one
batch (``state.submit_many``), and when the job queue (``max_pending_jobs``) has no room
for all of their computations the sweep is answered 429 with ``Retry-After``, naming how
many points fit now (``points_fit``); no job of it is created and no sweep is stored.

There is no sweep worker: the sweep's state is derived when it is read
(:func:`sweep_status`): a point is done when its budget is cached, else its job record
(``state.store.get``) gives its state and progress.  Progress = points done / total
(running points count by their job's progress); orders done / total likewise weighted by
each point's number of orders.

Sweeps persist as one JSON file each under ``<data_root>/sweeps/`` (id: a content hash of
the canonical sweep request, so posting the same sweep twice answers the same sweep).
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from api_schemas import BudgetRequest, BudgetResponse, SweepOut, SweepPoint, SweepRequest
from engine.data.store import atomic_path
from service.adapters.plan import InvalidRequest
from service.jobs.errors import QueueFull
from service.problems import ApiProblem, queue_full_problem

__all__ = ["MAX_POINTS", "SweepStore", "expand", "start_sweep", "sweep_csv", "sweep_status"]

#: grid points per sweep the service accepts (each is one budget job at most)
MAX_POINTS = 64

_NIGHTS_AXES = ("n_nights", "bc_amplitude_km_s")


def _value_json(v: Any) -> Any:
    return v.model_dump(mode="json") if hasattr(v, "model_dump") else (v.value if hasattr(v, "value") else v)


def expand(request: SweepRequest, max_points: int = MAX_POINTS) -> list[tuple[dict[str, Any], BudgetRequest]]:
    """The grid points: ``(axis values, budget request)`` in row-major order of the axes.

    Raises
    ------
    InvalidRequest
        More than ``max_points`` points (naming the limit), or a point the budget schema
        rejects (naming the axis).
    """
    axes = request.axes.items()
    n = request.axes.n_points
    if n > max_points:
        raise InvalidRequest(
            "axes", f"the grid has {n} points, more than the service limit max_sweep_points = {max_points}; "
            "split the sweep or use fewer values",
            limit={"name": "max_sweep_points", "value": n, "limit": max_points},
        )
    base = request.base.model_dump(mode="json", exclude_unset=True)
    out = []
    for combo in itertools.product(*(values for _, values in axes)):
        body = copy.deepcopy(base)
        values: dict[str, Any] = {}
        for (name, _), v in zip(axes, combo, strict=True):
            jv = _value_json(v)
            values[name] = jv
            if name in _NIGHTS_AXES:
                body.setdefault("nights", {})[name] = jv
            else:
                body[name] = jv
        try:
            out.append((values, BudgetRequest.model_validate(body)))
        except ValidationError as exc:
            first = exc.errors()[0]
            raise InvalidRequest(
                "axes", f"grid point {values}: {'.'.join(map(str, first['loc']))}: {first['msg']}"
            ) from exc
    return out


def sweep_id_of(request: SweepRequest) -> str:
    """Content address of a sweep: sha256 of its canonical JSON (24 hex digits)."""
    blob = request.model_dump_json(exclude_unset=False)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


class SweepStore:
    """One JSON document per sweep in ``<data_root>/sweeps``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root) / "sweeps"

    def path(self, sweep_id: str) -> Path:
        if not (len(sweep_id) == 24 and all(c in "0123456789abcdef" for c in sweep_id)):
            raise KeyError(sweep_id)
        return self.root / f"{sweep_id}.json"

    def get(self, sweep_id: str) -> dict[str, Any] | None:
        try:
            return dict(json.loads(self.path(sweep_id).read_text()))
        except (KeyError, FileNotFoundError):
            return None

    def put(self, doc: dict[str, Any]) -> None:
        with atomic_path(self.path(doc["sweep_id"])) as tmp:
            Path(tmp).write_text(json.dumps(doc))


def _point_problem(exc: ApiProblem, request: SweepRequest, i: int, values: Any) -> ApiProblem:
    """A grid point's problem with its fields named as the sweep request names them.

    A budget's problem names its own fields (``star_source``); in a sweep they are
    ``base.<field>``, or ``axes.<field>`` for a swept one, and the detail says which
    grid point raised it.
    """
    errors = exc.extensions.get("errors")
    if not errors:
        return exc
    swept = {name for name, _ in request.axes.items()}
    renamed, detail = [], exc.detail
    for e in errors:
        field = str(e.get("field", ""))
        where = f"{'axes' if field in swept else 'base'}.{field}"
        renamed.append({**e, "field": where})
        point = f"invalid field {where} (grid point {i} {values}):"
        detail = detail.replace(f"invalid field {field}:", point, 1)
    return ApiProblem(exc.status, exc.kind, exc.title, detail, headers=exc.headers,
                      **{**exc.extensions, "errors": renamed})


async def start_sweep(svc: Any, request: SweepRequest) -> dict[str, Any]:
    """Plan every point, submit the ones not cached; returns the stored sweep document.

    ``svc`` is the :class:`service.state.ServiceState` (``plan_async``, ``lookup``, ``submit``,
    ``check_products``, ``data``).
    """
    points = expand(request)
    swept = {name for name, _ in request.axes.items()}
    plans = []
    for i, (values, req) in enumerate(points):
        try:
            plans.append(await svc.plan_async(req))
        except InvalidRequest as exc:
            # a swept value's fault names the axes; a base field's (nights.start) names it under base.
            axis = exc.field in swept or exc.field.removeprefix("nights.") in swept
            raise InvalidRequest("axes" if axis else f"base.{exc.field}",
                                 f"grid point {i} {values}: {exc.field}: {exc.message}",
                                 limit=exc.limit) from exc
    rows = []
    pending: list[tuple[int, str, Any]] = []
    for i, ((values, req), plan) in enumerate(zip(points, plans, strict=True)):
        try:
            key, body = await svc.lookup(plan)
        except ApiProblem as exc:  # e.g. star_source unavailable: name the sweep's own field
            raise _point_problem(exc, request, i, values) from exc
        rows.append({"index": i, "values": values, "request": req.model_dump(mode="json", exclude_unset=True),
                     "simulation_id": key, "job_id": None, "n_orders": plan.config.n_orders})
        if body is None:
            pending.append((i, key, plan))
    for i, _, plan in pending:  # refused whole when a point reads a product no job builds
        await run_in_threadpool(svc.check_products, plan, f"grid point {i} {points[i][0]}")
    # admitted whole or refused whole: no point of a refused sweep is queued (module notes)
    try:
        records = (await run_in_threadpool(svc.submit_many, [(key, plan) for _, key, plan in pending])
                   if pending else [])
    except QueueFull as exc:
        raise queue_full_problem(exc, points=len(pending)) from exc
    for (i, _, _), record in zip(pending, records, strict=True):
        rows[i]["job_id"] = record.job_id
    doc = {"sweep_id": sweep_id_of(request), "request": request.model_dump(mode="json"),
           "axes": {k: [_value_json(v) for v in vs] for k, vs in request.axes.items()}, "points": rows}
    await run_in_threadpool(SweepStore(svc.data.root).put, doc)
    return doc


async def sweep_status(svc: Any, doc: dict[str, Any], figures: Sequence[str] = ()) -> SweepOut:
    """The sweep's rows and progress, derived from the cache and the job records (module notes)."""
    out: list[SweepPoint] = []
    done = orders_total = 0
    progress = orders_done = 0.0
    failed = False
    for row in doc["points"]:
        plan = await svc.plan_async(BudgetRequest.model_validate(row["request"]))
        key, body = await svc.lookup(plan)
        n_orders = int(row["n_orders"])
        orders_total += n_orders
        point = SweepPoint(index=row["index"], values=row["values"], state="queued", job_id=row["job_id"],
                           simulation_id=key)
        if body is not None:
            point.state, point.progress = "done", 1.0
            point.budget = BudgetResponse.model_validate_json(body)
        else:
            rec = svc.store.get(row["job_id"]) if row["job_id"] else None
            if rec is None:
                point.state = "failed"
                point.problem = {"detail": "the job of this point is gone; POST the sweep again"}
            else:
                point.state = "running" if rec.state == "done" else rec.state  # done: result being stored
                point.progress = float(rec.progress)
                if rec.problem:
                    point.problem = dict(rec.problem)
        failed |= point.state in ("failed", "cancelled")
        done += point.state == "done"
        progress += point.progress
        orders_done += point.progress * n_orders
        out.append(point)
    total = len(out)
    state = "done" if done == total else ("failed" if failed else "running")
    sid = doc["sweep_id"]
    return SweepOut(
        sweep_id=sid, state=state, axes=doc["axes"], points_total=total, points_done=done,
        orders_total=orders_total, orders_done=orders_done, progress=progress / max(total, 1), points=out,
        figures=[f"/v1/sweeps/{sid}/figures/{n}.png" for n in figures],
    )


CSV_HEADER = ("point", "range", "min_nm", "max_nm", "n_orders", "photon_limited_m_s", "method", "rms_m_s",
              "p95_range_m_s", "simulation_id", "state")


def sweep_csv(sweep: SweepOut) -> str:
    """One CSV row per (grid point, range, method); axis values first."""
    axes = list(sweep.axes)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*axes, *CSV_HEADER])
    for p in sweep.points:
        vals = [json.dumps(p.values[a]) if isinstance(p.values[a], dict) else p.values[a] for a in axes]
        if p.budget is None:
            w.writerow([*vals, p.index, "", "", "", "", "", "", "", "", p.simulation_id, p.state])
            continue
        for r in p.budget.ranges:
            for m, mb in r.methods.items():
                w.writerow([*vals, p.index, r.name, r.min_nm, r.max_nm, r.n_orders, r.photon_limited_m_s, m,
                            mb.rms_m_s, mb.p95_range_m_s, p.simulation_id, p.state])
    return buf.getvalue()
