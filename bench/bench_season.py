"""A target's season at plan time: its cost cold and cached, and the cached budget's repeat.

Parts (``--part``, default both):

``plan``
    In this process (astropy imported before the clock starts): ``plan_budget`` of the
    issue's must-show request (RA 22 h at Paranal, 60 nights, no ``nights.start``) cold
    (the year's geometry at the site, the season, the chosen window's observability),
    the same plan again (the season and the observability cached; the service memoises
    the whole plan on top), another target at the site, and an explicit start.
``http``
    A live ``telluric-rv serve --analytic-inputs`` on a scratch data directory (never the
    user's): the must-show request, small (4 orders, R = 30000), posted once (the plan in
    the thread pool), its job followed; then its cached repeat interleaved with the same
    budget without a target (median round trips, loopback HTTP), and the off-season
    start's 422.

Run: ``PYTHONPATH=$PWD python bench/bench_season.py [--part plan|http] [--repeats 300]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable
from typing import Any

import httpx

from bench._server import start_server

MUST_SHOW: dict[str, Any] = {
    "star": {"teff_k": 4400, "logg": 4.5, "m_h": 0.0}, "site": "paranal", "mismatch_site": "kitt_peak",
    "coverage": {"min_nm": 1100, "max_nm": 1300, "n_orders": 20}, "ranges": [{"preset": "J"}],
    "nights": {"n_nights": 60, "target": {"ra_deg": 330.84, "dec_deg": -56.79}},
}
SMALL = {**MUST_SHOW, "resolving_power": 30_000, "coverage": {"min_nm": 1100, "max_nm": 1300, "n_orders": 4},
         "methods": ["ccf_no_correction", "ccf_division", "forward_model"]}


def _timed(f: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = f()
    return time.perf_counter() - t0, out


def part_plan() -> None:
    import astropy.coordinates  # the import is not the season's cost
    import astropy.time  # noqa: F401

    from api_schemas import BudgetRequest
    from engine.sim.setup.nights import calendar_date
    from service.adapters.budgets import plan_budget

    req = BudgetRequest.model_validate(MUST_SHOW)
    dt, plan = _timed(lambda: plan_budget(req))
    print(f"plan, cold (the site's year, the season, the window): {dt:.2f} s; "
          f"start {calendar_date(plan.config.first_night_day)}")
    again = [_timed(lambda: plan_budget(req))[0] for _ in range(50)]
    print(f"plan again (season and observability cached): median {1e3 * statistics.median(again):.3f} ms")
    target = {"ra_deg": 100.0, "dec_deg": -40.0}
    other = BudgetRequest.model_validate({**MUST_SHOW, "nights": {"n_nights": 60, "target": target}})
    print(f"plan, another target at the site: {_timed(lambda: plan_budget(other))[0]:.2f} s")
    nights = {**MUST_SHOW["nights"], "start": "2023-08-01"}
    start = BudgetRequest.model_validate({**MUST_SHOW, "nights": nights})
    print(f"plan, an explicit start (its window only): {_timed(lambda: plan_budget(start))[0]:.2f} s")


def part_http(repeats: int) -> None:
    plain = {**SMALL, "nights": {"n_nights": 60}}
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = start_server("--analytic-inputs", env={"TELLURIC_RV_DATA": tmp}, quiet=True)
        try:
            with httpx.Client(timeout=300.0) as c:
                deadline = time.monotonic() + 120.0
                while not c.get(f"{url}/readyz").json().get("warm") and time.monotonic() < deadline:
                    time.sleep(0.5)
                for name, body in (("target", SMALL), ("no target", plain)):
                    dt, r = _timed(lambda body=body: c.post(f"{url}/v1/budgets", json=body))
                    print(f"{name}: first POST {r.status_code} in {dt:.2f} s")
                    if r.status_code == 202:
                        while c.get(f"{url}{r.headers['Location']}").json()["state"] in ("queued", "running"):
                            time.sleep(0.2)
                a: list[float] = []
                b: list[float] = []
                for _ in range(repeats):
                    for body, acc in ((SMALL, a), (plain, b)):
                        dt, r = _timed(lambda body=body: c.post(f"{url}/v1/budgets", json=body))
                        assert r.status_code == 200, r.text
                        acc.append(dt)
                print(f"cached repeat, median of {repeats} interleaved: target "
                      f"{1e3 * statistics.median(a):.2f} ms, no target {1e3 * statistics.median(b):.2f} ms")
                off = {**SMALL, "nights": {**SMALL["nights"], "start": "2023-01-01"}}
                dt, r = _timed(lambda: c.post(f"{url}/v1/budgets", json=off))
                print(f"off-season start: {r.status_code} in {1e3 * dt:.0f} ms (cold window), "
                      f"{r.json()['errors'][0]['field']}")
        finally:
            stop_server(proc)


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=["plan", "http"], default=None)
    ap.add_argument("--repeats", type=int, default=300)
    args = ap.parse_args()
    if args.part in (None, "plan"):
        part_plan()
    if args.part in (None, "http"):
        part_http(args.repeats)


if __name__ == "__main__":
    main()
