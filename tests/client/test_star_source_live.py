"""Regression against a real ``telluric-rv serve`` process: ``star_source="phoenix"``.

An unreachable PHOENIX server (``TELLURIC_RV_PHOENIX_URL`` at a closed loopback port, as
offline) is a 503 problem naming ``star_source`` and saying how to fix it, never a 500 or
a hang; pointed at a mirror (a fake grid served from this test process), the same
server fetches the spectra once and computes the budget.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.client.conftest import free_port
from tests.client.conftest import serve as serve_app
from tests.phoenix_grid import serve, write_grid

pytestmark = pytest.mark.slow

BODY = {
    "star": "M2V",
    "star_source": "phoenix",
    "resolving_power": 30_000,
    "nights": {"n_nights": 10},
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"}],
}


def _serve(tmp: Path, phoenix_url: str) -> Iterator[str]:
    yield from serve_app(tmp / "data", tmp / "server.log", {"TELLURIC_RV_PHOENIX_URL": phoenix_url})


@pytest.fixture()
def offline_server(tmp_path: Path) -> Iterator[str]:
    yield from _serve(tmp_path, f"http://127.0.0.1:{free_port()}")  # nothing listens there


@pytest.fixture()
def mirror_server(tmp_path: Path) -> Iterator[tuple[str, list[str]]]:
    root = tmp_path / "mirror"
    write_grid(root, min_nm=985.0, max_nm=1075.0, step_a=0.02)
    with serve(root) as (mirror, requests):
        for url in _serve(tmp_path, mirror):
            yield url, requests


def test_unreachable_phoenix_is_a_503_problem_naming_star_source(offline_server: str) -> None:
    t0 = time.monotonic()
    r = httpx.post(f"{offline_server}/v1/budgets", json=BODY, timeout=60.0)
    assert r.status_code == 503, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert "retry-after" in r.headers
    p = r.json()
    assert p["status"] == 503 and p["errors"][0]["field"] == "star_source"
    assert "TELLURIC_RV_PHOENIX_URL" in p["detail"]
    assert time.monotonic() - t0 < 30.0  # refused at once, not a hang
    # the server is unharmed: the default star source still answers
    assert httpx.get(f"{offline_server}/readyz", timeout=10.0).status_code == 200
    ok = httpx.post(f"{offline_server}/v1/budgets", json={**BODY, "star_source": "synthesis"}, timeout=60.0)
    assert ok.status_code in (200, 202), ok.text


def test_phoenix_mirror_budget_through_a_real_server(mirror_server: tuple[str, list[str]]) -> None:
    url, requests = mirror_server
    r = httpx.post(f"{url}/v1/budgets", json=BODY, timeout=60.0)
    assert r.status_code == 202, r.text
    assert len(requests) == 9  # fetched once, before the job
    deadline = time.monotonic() + 180.0
    job = httpx.get(f"{url}{r.headers['location']}", timeout=10.0).json()
    while job["state"] in ("queued", "running"):
        assert time.monotonic() < deadline, job
        time.sleep(0.1)
        job = httpx.get(f"{url}{r.headers['location']}", timeout=10.0).json()
    assert job["state"] == "done", job
    budget = httpx.get(f"{url}{job['result_url']}", timeout=10.0).json()
    assert "phoenix/M2V" in budget["provenance"]["data"]
    assert budget["ranges"][0]["photon_limited_m_s"] > 0
    again = httpx.post(f"{url}/v1/budgets", json=BODY, timeout=60.0)
    assert again.status_code == 200 and again.headers["x-cache"] == "hit" and len(requests) == 9


def test_sweep_with_an_unreachable_phoenix_names_base_star_source(offline_server: str) -> None:
    """A sweep's grid point that cannot have its PHOENIX star: the problem names the sweep's field."""
    sweep = {"base": BODY, "axes": {"resolving_power": [30_000, 40_000]}}
    r = httpx.post(f"{offline_server}/v1/sweeps", json=sweep, timeout=60.0)
    assert r.status_code == 503, r.text
    assert r.headers["content-type"].startswith("application/problem+json") and "retry-after" in r.headers
    p = r.json()
    assert [e["field"] for e in p["errors"]] == ["base.star_source"]
    assert "invalid field base.star_source (grid point 0" in p["detail"]
    assert "TELLURIC_RV_PHOENIX_URL" in p["detail"]
