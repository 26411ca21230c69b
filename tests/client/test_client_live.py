"""The typed clients against a real uvicorn process: budget() follows the job, then hits the cache."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest
from pydantic import ValidationError

from api_schemas import BudgetResponse, JobOut, JobState
from client import ApiError, AsyncTelluricRVClient, JobFailed, JobTimeout, TelluricRVClient

pytestmark = pytest.mark.slow

BODY: dict[str, Any] = {
    "resolving_power": 30_000,
    "nights": {"n_nights": 20, "seed": 5},
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [
        {"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"},
        {"min_nm": 1030.0, "max_nm": 1060.0, "name": "red"},
    ],
}


def test_sync_budget_follows_the_job_then_is_cached(live_server: str) -> None:
    seen: list[tuple[str, float, str]] = []
    with TelluricRVClient(live_server, timeout=10.0) as c:
        assert c.ready()
        t0 = time.perf_counter()
        b = c.budget(BODY, progress=lambda s, f, m: seen.append((s, f, m)), timeout=300)
        t_job = time.perf_counter() - t0
        assert isinstance(b, BudgetResponse)
        fractions = [f for _, f, _ in seen]
        assert fractions == sorted(fractions) and fractions[-1] == 1.0 and seen[-1][0] == "done"
        rows = {r.name: r for r in b.ranges}
        assert rows["all"].n_orders == 3 and rows["red"].n_orders == 1
        assert rows["all"].methods["forward_model"].rms_m_s < 1e-3  # the control
        assert rows["all"].photon_limited_m_s < rows["red"].photon_limited_m_s

        t0 = time.perf_counter()
        again = c.submit_budget(BODY)
        t_cached = time.perf_counter() - t0
        assert isinstance(again, BudgetResponse) and again == b
        assert t_cached < t_job / 10

        sim = c.simulation(b.simulation_id)
        assert sim.n_orders == 3 and sim.n_nights == 20
        orders = c.orders(b.simulation_id, snr=200)
        assert [o.photon_limited_m_s for o in orders.orders] == pytest.approx(
            [o.photon_sigma_snr1_m_s / 200 for o in orders.orders]
        )  # type: ignore[operator]
        nights = c.nights(b.simulation_id, range="1030-1060")
        assert nights.selection == "1030-1060" and len(nights.nights) == 20
        assert c.table_csv(b.simulation_id, "orders").startswith("index,min_nm,max_nm,center_nm")


def test_async_client_gets_the_same_budget(live_server: str) -> None:
    async def go() -> tuple[BudgetResponse, list[str]]:
        async with AsyncTelluricRVClient(live_server) as c:
            b = await c.budget(BODY, timeout=300)
            return b, [m.id for m in await c.methods()]

    b, methods = asyncio.run(go())
    with TelluricRVClient(live_server) as c:
        assert c.submit_budget(BODY) == b
        assert [r.id for r in c.instruments()][:2] == ["EFE_VIS", "EFE_NIR"]
        assert {s.id for s in c.sites()} >= {"kitt_peak", "maunakea"}
    assert methods[0] == "ccf_no_correction" and len(methods) == 5


def test_errors_carry_the_problem(live_server: str) -> None:
    with TelluricRVClient(live_server) as c:
        with pytest.raises(ValidationError):  # validated locally before sending
            c.submit_budget(BODY, star="Vega")
        with pytest.raises(ApiError) as info:  # valid schema, rejected by the engine's presets: 422
            c.submit_budget(BODY, ranges=[{"preset": "NEID"}])
        assert info.value.status == 422 and info.value.problem.errors
        assert info.value.problem.errors[0].field == "ranges.0.preset"
        with pytest.raises(ApiError) as info:
            c.job("0" * 32)
        assert info.value.status == 404


def test_timeout_then_cancel(live_server: str) -> None:
    body = {**BODY, "nights": {"n_nights": 120, "seed": 99}}
    with TelluricRVClient(live_server) as c:
        with pytest.raises(JobTimeout) as info:
            c.budget(body, timeout=0.05)
        job = info.value.job
        assert isinstance(job, JobOut) and job.state in (JobState.queued, JobState.running)
        assert c.cancel(job.job_id).state is JobState.cancelled
        with pytest.raises(JobFailed) as failed:
            c.wait(job.job_id, timeout=10)
        assert failed.value.job.problem is not None and failed.value.job.problem.title == "Job cancelled"
