"""Jobs: follow, fetch the result of, and cancel budget computations."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, Path, Query, Response
from fastapi.concurrency import run_in_threadpool

from api_schemas import BudgetRequest, BudgetResponse, JobOut, Problem
from service.adapters.budgets import plan_budget
from service.deps import StateDep
from service.jobs import JOB_ID_PATTERN, JobRecord, simulation_of
from service.problems import ApiProblem, not_found
from service.routers._common import problem_responses
from service.state import ServiceState

__all__ = ["LONG_POLL_STEP_S", "MAX_WAIT_S", "JobId", "Wait", "cancel_job", "job_out", "router"]

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

#: validated before any lookup (a malformed id is a 422 that does not echo it)
JobId = Annotated[str, Path(pattern=JOB_ID_PATTERN, description="job id (32 hex digits)")]
#: longest long poll of ``GET /v1/jobs/{id}?wait=`` (seconds)
MAX_WAIT_S = 10.0
#: how often a long poll re-reads the job row (one indexed SQLite read)
LONG_POLL_STEP_S = 0.02
Wait = Annotated[float, Query(ge=0.0, le=MAX_WAIT_S,
                              description="long poll: answer once the job is finished (done, failed, "
                                          f"cancelled) or after this many seconds (0..{MAX_WAIT_S:g}; "
                                          "default 0: at once)")]


def job_out(svc: ServiceState, record: JobRecord) -> JobOut:
    links = svc.job_links(record)
    problem = Problem.model_validate(record.problem) if record.problem else None
    return JobOut(
        job_id=record.job_id,
        state=record.state,
        progress=record.progress,
        stage=record.stage,
        message=record.message,
        simulation_id=simulation_of(record.sim_key),
        created_at=record.created_at,
        updated_at=record.updated_at,
        problem=problem,
        **links,
    )


def _record(svc: ServiceState, job_id: str) -> JobRecord:
    record = svc.store.get(job_id)
    if record is None:
        raise not_found("job", job_id, "jobs are created by POST /v1/budgets")
    return record


@router.get("/{job_id}", summary="Job state and progress", responses=problem_responses(404, 422, 503))
async def get_job(job_id: JobId, svc: StateDep, wait: Wait = 0.0) -> JobOut:
    """State (queued|running|done|failed|cancelled), progress 0..1 with its stage, links when done.

    With ``?wait=S`` the answer comes as soon as the job finishes, or after ``S``
    seconds with its progress then: a client follows a job with one request per ``S``
    seconds and learns of the end within ~20 ms (no polling interval to tune).
    """
    record = await run_in_threadpool(_record, svc, job_id)
    deadline = time.monotonic() + wait
    while record.live and time.monotonic() < deadline:
        await asyncio.sleep(min(LONG_POLL_STEP_S, max(0.0, deadline - time.monotonic())))
        record = await run_in_threadpool(_record, svc, job_id)
    return job_out(svc, record)


@router.delete("/{job_id}", summary="Cancel a job", responses=problem_responses(404, 409, 422, 503))
def cancel_job(job_id: JobId, svc: StateDep) -> JobOut:
    """Cancel a queued or running job (its computation stops unless another job shares it)."""
    record = _record(svc, job_id)
    if record.state in ("done", "failed"):
        raise ApiProblem(
            409,
            "job-finished",
            "Job already finished",
            f"job {job_id} is {record.state}; nothing to cancel",
            state=record.state,
        )
    cancelled = svc.jobs.cancel(job_id)
    assert cancelled is not None
    return job_out(svc, cancelled)


@router.get(
    "/{job_id}/result",
    summary="The budget a finished job computed",
    response_model=BudgetResponse,
    responses=problem_responses(404, 409, 422, 503),
)
async def job_result(job_id: JobId, svc: StateDep) -> Response:
    """The budget object (as POST /v1/budgets answers) once the job is ``done``; 409 before."""
    record = await run_in_threadpool(_record, svc, job_id)
    if record.state != "done":
        extra = {"job_problem": record.problem} if record.problem else {}
        raise ApiProblem(
            409,
            "job-not-done",
            "Job not done",
            f"job {job_id} is {record.state}; poll /v1/jobs/{job_id} until done",
            state=record.state,
            **extra,
        )
    # off the event loop: a target's season may be computed again (after a restart)
    plan = await run_in_threadpool(plan_budget, BudgetRequest.model_validate(record.request), svc.limits)
    body = await svc.budget(simulation_of(record.sim_key), plan)
    if body is None:
        raise ApiProblem(
            409,
            "result-evicted",
            "Result no longer cached",
            f"the simulation {simulation_of(record.sim_key)} left the cache; POST the budget again",
        )
    return Response(body, media_type="application/json")
