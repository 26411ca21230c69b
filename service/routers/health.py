"""Liveness and readiness probes."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from engine import __version__
from service.deps import StateDep
from service.problems import ApiProblem
from service.routers._common import problem_responses

__all__ = ["readyz", "router"]

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the process answers")
async def healthz() -> dict[str, str]:
    """Always 200 while the process serves requests."""
    return {"status": "ok", "engine_version": __version__}


@router.get("/readyz", summary="Readiness: the job store answers and the simulation cache is writable",
            responses=problem_responses(503))
def readyz(svc: StateDep) -> dict[str, Any]:
    """200 when the job store answers and the simulation cache can be written, else 503 +
    Retry-After.

    Data products are not required: each budget is admitted or refused by the products its
    own plan reads (docs/operations.md, "Readiness").  The body lists every registered
    product's state (``products``), whether the default configuration's products are built
    (``default_configuration``) and what jobs build on demand (``on_demand``).
    """
    from service.readiness import ON_DEMAND

    retry = svc.settings.ready_retry_after_s
    store_problem = svc.store_problem()
    if store_problem is not None:
        raise ApiProblem(
            503,
            "job-store-unavailable",
            "Job store unavailable",
            f"the job database does not answer ({store_problem}); restart the server: it moves a corrupt "
            "store aside and creates a new one",
            headers={"Retry-After": str(retry)},
            retry_after_s=retry,
        )
    cache_problem = svc.readiness.cache_problem(svc.cache_root)
    if cache_problem is not None:
        raise ApiProblem(
            503,
            "cache-unwritable",
            "Simulation cache not writable",
            f"the simulation cache {cache_problem}; make the data directory's cache/simulations folder "
            "writable by the server's user (not a read-only mount)",
            headers={"Retry-After": str(retry)},
            retry_after_s=retry,
        )
    return {
        "status": "ready",
        "inputs": ("supplied inputs source" if svc.supplied_inputs else "data products"),
        # started and warm (engine imported, kernels loaded): the first job pays no start-up
        "warm": svc.jobs.warm,
        "workers": {"jobs": svc.jobs.workers, "orders_per_job": svc.jobs.order_workers},
        "products": svc.readiness.products(),
        "default_configuration": svc.readiness.default_configuration(),
        "on_demand": list(ON_DEMAND),
    }
