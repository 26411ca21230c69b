"""``POST /v1/budgets``: 200 from cache, else 202 + Location of a job."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from api_schemas import BudgetRequest, BudgetResponse, JobOut
from service.adapters.budget_table import ECSV_MEDIA_TYPE, budget_ecsv, prefers_ecsv
from service.deps import StateDep
from service.jobs import QueueFull
from service.problems import queue_full_problem
from service.routers._common import problem_responses
from service.routers.jobs import job_out

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["budgets"])


@router.post(
    "/budgets",
    summary="Telluric RV error budget",
    response_model=BudgetResponse,
    responses={
        200: {
            "content": {"application/json": {}, ECSV_MEDIA_TYPE: {"schema": {"type": "string"}}},
            "description": "the budget: JSON (default) or ECSV (Accept: text/ecsv or ?format=ecsv; an "
            "astropy Table with units, the request in its metadata)",
        },
        202: {"model": JobOut, "description": "not cached: a job computes it (Location: /v1/jobs/{id})"},
        **problem_responses(413, 422, 429, 500, 502, 503),
    },
)
async def create_budget(
    body: BudgetRequest,
    request: Request,
    svc: StateDep,
    fmt: Annotated[str | None, Query(alias="format", pattern="^(json|ecsv)$",
                                     description="json or ecsv (overrides Accept)")] = None,
) -> Response:
    """Budget per range and method; 200 when the simulation is cached, else 202 with a job to follow.

    An uncached budget that reads a data product that is not built and that no job builds
    on demand is a 503 naming it (docs/operations.md, "Readiness").
    """
    plan = await svc.plan_async(body)
    key, cached = await svc.lookup(plan)
    if cached is not None:
        if prefers_ecsv(request.headers.get("accept", ""), fmt):
            response = BudgetResponse.model_validate_json(cached)
            text = await run_in_threadpool(budget_ecsv, response, body.model_dump(mode="json"))
            return Response(text, media_type=f"{ECSV_MEDIA_TYPE}; charset=utf-8", headers={"X-Cache": "hit"})
        return Response(cached, media_type="application/json", headers={"X-Cache": "hit"})
    # per request: 503 only for a product this plan reads that no job builds (service.readiness)
    await run_in_threadpool(svc.check_products, plan)
    try:
        record = await run_in_threadpool(svc.submit, key, plan)
    except QueueFull as exc:
        raise queue_full_problem(exc) from exc
    out = job_out(svc, record)
    return JSONResponse(
        out.model_dump(mode="json"),
        status_code=202,
        headers={"Location": f"/v1/jobs/{record.job_id}", "X-Cache": "miss"},
    )
