"""Warm order workers (issue 10 latency) against real servers: parallel, identical, killable."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psutil
import pytest

from tests.reliability.conftest import Server, budget, follow, survivors, wait_state

pytestmark = pytest.mark.slow

#: six orders, so that two order workers each get some
BODY: dict[str, Any] = budget(41, n_nights=40, coverage={"min_nm": 1000.0, "max_nm": 1120.0, "n_orders": 6},
                              ranges=[{"min_nm": 1000.0, "max_nm": 1120.0, "name": "all"}])


def _spawned(proc: psutil.Process) -> list[psutil.Process]:
    """The live worker processes a process started (spawn children; not resource trackers)."""
    out = []
    for p in proc.children():
        try:
            if p.status() != psutil.STATUS_ZOMBIE and "spawn_main" in " ".join(p.cmdline()):
                out.append(p)
        except psutil.Error:  # gone meanwhile
            continue
    return out


def _wait_warm(server: Server, timeout_s: float = 90.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    with server.client() as c:
        while True:
            ready = c.get("/readyz").json()
            if ready["warm"]:
                return ready
            assert time.monotonic() < deadline, f"workers never warm: {ready}"
            time.sleep(0.1)


def _budget(server: Server, body: dict[str, Any]) -> dict[str, Any]:
    with server.client() as c:
        r = c.post("/v1/budgets", json=body)
        assert r.status_code == 202, r.text
        job = follow(c, r.json()["job_id"], timeout_s=120)
        assert job["state"] == "done", job
        out = c.get(f"/v1/jobs/{job['job_id']}/result").json()
    return out


def test_a_jobs_orders_run_on_warm_order_workers_bit_identical_to_the_serial_path(
    start_server: Callable[..., Server], tmp_path: Path,
) -> None:
    parallel = start_server("--workers", "1", env={"TELLURIC_RV_ORDER_WORKERS": "2"})
    ready = _wait_warm(parallel)
    assert ready["workers"] == {"jobs": 1, "orders_per_job": 2}
    (job_worker,) = _spawned(psutil.Process(parallel.proc.pid))
    order_workers = _spawned(job_worker)
    assert len(order_workers) == 2  # started and warm before any job
    before = {p.pid: sum(p.cpu_times()[:2]) for p in order_workers}
    got = _budget(parallel, BODY)
    busy = [p for p in order_workers if sum(p.cpu_times()[:2]) - before[p.pid] > 0.05]
    assert len(busy) == 2, "the job's orders did not spread over both order workers"

    serial = start_server("--workers", "1", data=tmp_path / "serial", env={"TELLURIC_RV_ORDER_WORKERS": "0"})
    with serial.client() as c:
        assert c.get("/readyz").json()["workers"] == {"jobs": 1, "orders_per_job": 0}
    assert _spawned(psutil.Process(serial.proc.pid)) == []  # the old path: nothing started ahead
    want = _budget(serial, BODY)
    assert got == want  # every figure of the budget, bit for bit (the JSON floats)


def test_a_killed_order_worker_does_not_fail_the_job_and_kill_9_leaves_no_process(
    start_server: Callable[..., Server],
) -> None:
    server = start_server("--workers", "1", env={"TELLURIC_RV_ORDER_WORKERS": "2"})
    _wait_warm(server)
    (job_worker,) = _spawned(psutil.Process(server.proc.pid))
    heavy = budget(43, n_nights=200, coverage={"min_nm": 1000.0, "max_nm": 1160.0, "n_orders": 8},
                   ranges=[{"min_nm": 1000.0, "max_nm": 1160.0, "name": "all"}])
    with server.client() as c:
        job = c.post("/v1/budgets", json=heavy).json()
        wait_state(c, job["job_id"], "running")
        _spawned(job_worker)[0].kill()  # an order worker dies mid-job
        done = follow(c, job["job_id"], timeout_s=180)
        assert done["state"] == "done", done
        assert c.post("/v1/budgets", json=heavy).headers["x-cache"] == "hit"
    assert "order worker" in server.log()
    # fresh order workers replaced the dead one; a kill -9 of the server ends them all
    assert len(_spawned(job_worker)) == 2
    everything = server.descendants()
    assert len(everything) >= 3
    server.kill9()
    assert survivors(everything) == set(), "job or order workers outlived the killed server"
