"""Following a job by long poll (``GET /v1/jobs/{id}?wait=``) against a real uvicorn process."""

from __future__ import annotations

import math
import time
from typing import Any

import httpx
import pytest

from client import TelluricRVClient

pytestmark = pytest.mark.slow

BODY: dict[str, Any] = {
    "resolving_power": 30_000,
    "nights": {"n_nights": 60, "seed": 77},
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"}],
}


def test_client_follows_a_job_with_few_long_polls(live_server: str) -> None:
    gets: list[str] = []

    def count(request: httpx.Request) -> None:
        if request.method == "GET" and request.url.path.startswith("/v1/jobs/"):
            gets.append(str(request.url))

    http = httpx.Client(base_url=live_server, timeout=30.0, event_hooks={"request": [count]})
    with http, TelluricRVClient(live_server, http=http) as c:
        t0 = time.monotonic()
        budget = c.budget(BODY, timeout=300)
        elapsed = time.monotonic() - t0
    follows = [u for u in gets if not u.split("?")[0].endswith("/result")]
    assert budget.ranges[0].n_orders == 3
    assert all("wait=" in u for u in follows), follows
    # one request per 5 s long poll (plus the one that sees the end): no polling interval
    assert 1 <= len(follows) <= math.ceil(elapsed / 5.0) + 1, (len(follows), elapsed)


def test_long_poll_answers_a_finished_job_at_once_and_validates_wait(live_server: str) -> None:
    with httpx.Client(base_url=live_server, timeout=30.0) as c:
        job = c.post("/v1/budgets", json={**BODY, "nights": {"n_nights": 20, "seed": 78}}).json()
        first = c.get(f"/v1/jobs/{job['job_id']}", params={"wait": 10}).json()
        while first["state"] in ("queued", "running"):  # a slow machine: long-poll again
            first = c.get(f"/v1/jobs/{job['job_id']}", params={"wait": 10}).json()
        assert first["state"] == "done" and first["result_url"]
        again = c.get(f"/v1/jobs/{job['job_id']}", params={"wait": 10})
        assert again.status_code == 200 and again.json()["state"] == "done"
        for bad in ("11", "-1", "soon"):
            r = c.get(f"/v1/jobs/{job['job_id']}", params={"wait": bad})
            assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
            assert r.json()["errors"][0]["field"] == "wait", r.json()
