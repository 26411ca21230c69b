"""Sweeps and order selection against a real uvicorn process (analytic inputs), through the client."""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
import pytest

from client import AsyncTelluricRVClient, TelluricRVClient

pytestmark = pytest.mark.slow

BASE: dict[str, Any] = {
    "resolving_power": 30_000,
    "nights": {"n_nights": 12, "seed": 9},
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"}],
    "methods": ["ccf_no_correction", "ccf_division"],
}


def test_sweep_over_http_matches_budgets_and_reports_progress(live_server: str) -> None:
    seen: list[float] = []
    with TelluricRVClient(live_server, timeout=10.0) as c:
        sweep = c.sweep(BASE, resolving_power=[25_000, 30_000], snr_photon=[100.0, 400.0],
                        progress=lambda s, f, m: seen.append(f), timeout=300)
        assert sweep.state == "done" and sweep.points_total == 4 and sweep.points_done == 4
        assert seen == sorted(seen) and seen[-1] == 1.0
        for p in sweep.points:
            direct = c.budget({**BASE, **p.values}, timeout=300)
            assert p.budget == direct
        # snr_photon shares the simulation: two distinct simulation ids only
        assert len({p.simulation_id for p in sweep.points}) == 2
        text = c.sweep_csv(sweep.sweep_id)
        assert text.count("\n") == 1 + 4 * 2
        fig = f"/v1/sweeps/{sweep.sweep_id}/figures/rms_vs_resolving_power.png"
        r = httpx.get(live_server + fig, timeout=60)
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        sel = c.order_selection(sweep.points[0].simulation_id or "", "ccf_no_correction", snr=400)
        assert sel.error_chosen_m_s is not None and sel.error_all_m_s is not None
        assert sel.error_chosen_m_s <= sel.error_all_m_s


def test_sweep_errors_are_problems_not_500(live_server: str) -> None:
    axes = {"n_nights": list(range(10, 19)), "resolving_power": [2e4 + i for i in range(8)]}
    too_big = {"base": BASE, "axes": axes}
    r = httpx.post(f"{live_server}/v1/sweeps", json=too_big, timeout=30)
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["limit"] == {"name": "max_sweep_points", "value": 72, "limit": 64}
    r = httpx.post(f"{live_server}/v1/sweeps", json={"base": BASE, "axes": {"star": ["X"]}}, timeout=30)
    assert r.status_code == 422 and "star" in r.text
    r = httpx.get(f"{live_server}/v1/sweeps/{'f' * 24}", timeout=30)
    assert r.status_code == 404


def test_async_client_sweep(live_server: str) -> None:
    async def go() -> Any:
        async with AsyncTelluricRVClient(live_server, timeout=10.0) as c:
            return await c.sweep(BASE, n_nights=[12], timeout=300)

    sweep = asyncio.run(go())
    assert sweep.state == "done" and sweep.points[0].budget is not None


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/v1/budgets", {**BASE, "uncertainty": {"n_resamples": "1000"}}, "uncertainty.n_resamples"),
    ("/v1/budgets", {**BASE, "uncertainty": {"seed": True}}, "uncertainty.seed"),
    ("/v1/budgets", {**BASE, "exposure": {"magnitude": "10"}}, "exposure.magnitude"),
    ("/v1/sweeps", {"base": BASE, "axes": {"resolving_power": ["30000", 40_000]}}, "axes.resolving_power.0"),
    ("/v1/sweeps", {"base": BASE, "axes": {"n_nights": [12, "20"]}}, "axes.n_nights.1"),
])
def test_numbers_given_as_strings_are_422_naming_the_field(live_server: str, path: str, body: dict[str, Any],
                                                           field: str) -> None:
    """A number sent as a JSON string (or a bool for an int) is refused, as in the budget's own fields."""
    r = httpx.post(f"{live_server}{path}", json=body, timeout=30)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert field in [e["field"] for e in r.json()["errors"]], r.json()
