"""A real target, the inverse ETC question and ECSV budgets against a real ``telluric-rv serve``.

The server is a subprocess (``--analytic-inputs``: the engine runs for real on analytic
spectra, the sites are the real ones), so the target's geometry is astropy's at Paranal.
"""

from __future__ import annotations

import contextlib
import math
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import astropy.units as u
import httpx
import pytest
from astropy.table import Table

from tests.client.conftest import serve

#: 3 orders over 1000-1060 nm at R = 30000; 40 nights from 1 January at Paranal
SMALL: dict[str, Any] = {
    "star": "M2V",
    "site": "paranal",
    "resolving_power": 30_000,
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"}],
    "methods": ["ccf_no_correction", "ccf_division", "forward_model"],
}
#: RA 16 h, dec -30: near the Sun in early January, observable from mid January on
TARGET = {"ra_deg": 240.0, "dec_deg": -30.0}
#: the issue's must-show request, small: 4 orders at R = 30000 over J, three methods
MUST_SHOW: dict[str, Any] = {
    "star": {"teff_k": 4400, "logg": 4.5, "m_h": 0.0}, "site": "paranal", "mismatch_site": "kitt_peak",
    "resolving_power": 30_000, "coverage": {"min_nm": 1100, "max_nm": 1300, "n_orders": 4},
    "ranges": [{"preset": "J"}], "methods": ["ccf_no_correction", "ccf_division", "forward_model"],
    "nights": {"n_nights": 60, "target": {"ra_deg": 330.84, "dec_deg": -56.79}},
}


@pytest.fixture(scope="module")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("target")


@pytest.fixture(scope="module")
def url(data_root: Path) -> Iterator[str]:
    yield from serve(data_root / "data", data_root / "server.log")


def _n_jobs(data_root: Path) -> int:
    """Rows of the server's job store (read-only): every job ever created."""
    db = data_root / "data" / "cache" / "jobs.sqlite3"
    if not db.exists():
        return 0
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as con:
        return int(con.execute("SELECT count(*) FROM jobs").fetchone()[0])


def _budget(url: str, body: dict[str, Any], **kw: Any) -> httpx.Response:
    """POST the budget, follow its job, POST again (now cached): the 200 answer."""
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0, **kw)
    if r.status_code == 202:
        deadline = time.monotonic() + 300.0
        while True:
            job = httpx.get(f"{url}{r.headers['Location']}", timeout=30.0).json()
            if job["state"] not in ("queued", "running"):
                break
            assert time.monotonic() < deadline, job
            time.sleep(0.2)
        assert job["state"] == "done", job
        r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0, **kw)
    return r


def _fields(r: httpx.Response) -> set[str]:
    return {e["field"] for e in r.json().get("errors") or []}


def test_never_rising_target_is_a_422_naming_nights_target(url: str) -> None:
    body = {**SMALL, "nights": {"n_nights": 40, "target": {"ra_deg": 165.0, "dec_deg": 80.0}}}
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0)
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
    assert _fields(r) == {"nights.target"}
    assert "never rises above airmass 2" in r.text
    # a target with the analytic BC sine at once is ambiguous
    both = {**SMALL, "nights": {"n_nights": 40, "target": TARGET, "bc_amplitude_km_s": 20.0}}
    r = httpx.post(f"{url}/v1/budgets", json=both, timeout=30.0)
    assert r.status_code == 422 and _fields(r) == {"nights.bc_amplitude_km_s"}


def test_target_geometry_and_skipped_nights(url: str) -> None:
    body = {**SMALL, "nights": {"n_nights": 40, "target": TARGET, "start": "2023-01-01"}}
    r = _budget(url, body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["nights_start"] == "2023-01-01"
    skipped = out["nights_skipped"]
    assert 5 <= skipped <= 30  # the first half of January: too close to the Sun
    sid = out["simulation_id"]
    summary = httpx.get(f"{url}/v1/simulations/{sid}", timeout=30.0).json()
    assert summary["nights_skipped"] == skipped
    assert summary["n_nights"] == 40 - skipped
    assert summary["config"]["airmass_model"] == "astropy_night"
    nights = httpx.get(f"{url}/v1/simulations/{sid}/nights", timeout=30.0).json()["nights"]
    assert len(nights) == 40 - skipped
    assert all(1.0 <= n["airmass"] <= 2.0 for n in nights)
    assert all(abs(n["bc_km_s"]) <= 30.5 for n in nights)
    assert max(abs(n["bc_km_s"]) for n in nights) > 20.0  # real BC of an ecliptic-ish target
    assert min(n["day"] for n in nights) == skipped  # skipped nights are the first ones
    # no target: the analytic model, no nights_skipped field
    plain = _budget(url, {**SMALL, "nights": {"n_nights": 20}}).json()
    assert "nights_skipped" not in plain and "nights_start" not in plain


def test_inverse_question_over_http(url: str) -> None:
    exposure = {"magnitude": 5.0, "band": "J", "aperture_m": 4.0, "throughput": 0.1, "exposure_s": 600.0}
    base = {**SMALL, "nights": {"n_nights": 20}, "exposure": exposure}
    plain = _budget(url, base).json()
    row = plain["ranges"][0]
    photon0 = row["photon_limited_m_s"]
    tel = {m: b["rms_m_s"] for m, b in row["methods"].items()}
    assert tel["forward_model"] < tel["ccf_no_correction"] < photon0
    # reachable for the forward model, not without a telluric correction
    target = 0.5 * (tel["forward_model"] + tel["ccf_no_correction"])
    r = _budget(url, {**base, "target_precision_m_s": target})
    assert r.status_code == 200, r.text
    methods = r.json()["ranges"][0]["methods"]
    fm = methods["forward_model"]["for_target"]
    assert fm["reachable"] and fm["telluric_m_s"] == pytest.approx(tel["forward_model"], rel=1e-12)
    assert math.hypot(fm["photon_m_s"], fm["telluric_m_s"]) == pytest.approx(target, rel=1e-12)
    # photon-limited ETC: SNR ~ sqrt(t), so t = t0 (sigma_ph(t0) / sigma_ph)^2
    assert fm["exposure_s"] == pytest.approx(600.0 * (photon0 / fm["photon_m_s"]) ** 2, rel=1e-9)
    nc = methods["ccf_no_correction"]["for_target"]
    assert not nc["reachable"] and nc["exposure_s"] is None and nc["snr"] is None
    assert nc["telluric_floor_m_s"] == pytest.approx(tel["ccf_no_correction"], rel=1e-12)
    assert "floor" in nc["note"]


def test_budget_ecsv_round_trip(url: str) -> None:
    body = {**SMALL, "nights": {"n_nights": 20}, "exposure": {"magnitude": 9.0, "band": "J"},
            "target_precision_m_s": 5.0}
    js = _budget(url, body).json()
    r = _budget(url, body, headers={"Accept": "text/ecsv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/ecsv")
    t = Table.read(r.text, format="ascii.ecsv")
    assert t["rms"].unit == u.m / u.s and t["min_wavelength"].unit == u.nm and t["exposure_time"].unit == u.s
    assert list(t["method"]) == SMALL["methods"]
    for row in t:
        b = js["ranges"][0]["methods"][row["method"]]
        assert row["rms"] == pytest.approx(b["rms_m_s"], rel=1e-12)
        assert bool(row["reachable"]) is b["for_target"]["reachable"]
    nc = js["ranges"][0]["methods"]["ccf_no_correction"]["rms_m_s"]
    assert (t["rms"][0] * t["rms"].unit).to_value(u.cm / u.s) == pytest.approx(100 * nc, rel=1e-12)
    assert t.meta["request"]["target_precision_m_s"] == 5.0 and t.meta["simulation_id"] == js["simulation_id"]
    # the stored simulation's budget at other SNRs and ranges, with the query in its metadata
    sid = js["simulation_id"]
    g = httpx.get(f"{url}/v1/simulations/{sid}/budget.ecsv",
                  params=[("range", "1000-1030"), ("range", "1030-1060"), ("snr_photon", "200")],
                  timeout=30.0)
    assert g.status_code == 200, g.text
    t2 = Table.read(g.text, format="ascii.ecsv")
    assert sorted(set(t2["range"])) == ["1000-1030", "1030-1060"] and len(t2) == 2 * len(SMALL["methods"])
    assert t2["photon_limited"].unit == u.m / u.s
    assert t2.meta["request"]["snr_photon"] == 200.0 and t2.meta["request"]["config"]["site"] == "paranal"
    bad = httpx.get(f"{url}/v1/simulations/{sid}/budget.ecsv", params={"range": "2000-2100"}, timeout=30.0)
    assert bad.status_code == 422 and _fields(bad) == {"range"}


def test_season_default_gives_the_must_show_request_its_budget(url: str, data_root: Path) -> None:
    """No ``nights.start``: the 60 nights are placed in the target's season (July-August)."""
    r = _budget(url, MUST_SHOW)
    assert r.status_code == 200, r.text
    out = r.json()
    start = out["nights_start"]
    assert "2023-07-01" <= start <= "2023-08-31", start
    assert 0 <= out["nights_skipped"] < 60  # observed nights, counted
    sid = out["simulation_id"]
    summary = httpx.get(f"{url}/v1/simulations/{sid}", timeout=30.0).json()
    assert summary["nights_start"] == start and summary["n_nights"] == 60 - out["nights_skipped"] > 0
    nights = httpx.get(f"{url}/v1/simulations/{sid}/nights", timeout=30.0).json()["nights"]
    assert all(1.0 <= n["airmass"] <= 2.0 and abs(n["bc_km_s"]) <= 30.5 for n in nights)
    assert all(n["month"] in (7, 8, 9, 10) for n in nights)
    # the start the response names is the same configuration, given explicitly
    explicit = {**MUST_SHOW, "nights": {**MUST_SHOW["nights"], "start": start}}
    jobs = _n_jobs(data_root)
    again = httpx.post(f"{url}/v1/budgets", json=explicit, timeout=30.0)
    assert again.status_code == 200 and again.json()["simulation_id"] == sid
    assert _n_jobs(data_root) == jobs


def test_off_season_start_is_a_422_naming_nights_start_before_any_job(url: str, data_root: Path) -> None:
    jobs = _n_jobs(data_root)
    # the must-show request from 1 January: RA 22 h is behind the Sun then
    body = {**MUST_SHOW, "nights": {**MUST_SHOW["nights"], "start": "2023-01-01"}}
    t0 = time.monotonic()
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=60.0)
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), r.text
    assert _fields(r) == {"nights.start"}
    detail = r.json()["detail"]
    assert "0 of the 60 nights" in detail and "season" in detail
    season = _budget(url, MUST_SHOW).json()["nights_start"]
    assert season in detail  # the season's best start, to copy into nights.start
    # RA 18 h is beside the Sun in early January: risen, but never in astronomical night
    short = {**SMALL, "nights": {"n_nights": 5, "target": {"ra_deg": 275.0, "dec_deg": -30.0},
                                 "start": "2023-01-01"}}
    r = httpx.post(f"{url}/v1/budgets", json=short, timeout=60.0)
    assert r.status_code == 422 and _fields(r) == {"nights.start"} and "0 of the 5 nights" in r.text
    # the same 5 nights without a start: in the target's season, accepted
    r = httpx.post(f"{url}/v1/budgets", json={**short, "nights": {**short["nights"], "start": None}},
                   timeout=60.0)
    assert r.status_code == 202, r.text
    assert _n_jobs(data_root) == jobs + 1  # only the last one queued a job
    httpx.delete(f"{url}{r.headers['Location']}", timeout=30.0)
    # a sweep is planned point by point: refused whole, at once
    sweep = {"base": body, "axes": {"resolving_power": [30_000, 40_000]}}
    r = httpx.post(f"{url}/v1/sweeps", json=sweep, timeout=60.0)
    assert r.status_code == 422 and _fields(r) == {"base.nights.start"} and "0 of the 60 nights" in r.text
    assert _n_jobs(data_root) == jobs + 1
    assert time.monotonic() - t0 < 60.0


def test_a_cached_target_budget_repeats_in_milliseconds(url: str) -> None:
    """The season and the observability are computed once per (site, target, max_airmass, start, n)."""
    assert _budget(url, MUST_SHOW).status_code == 200
    with httpx.Client(timeout=30.0) as client:
        times = []
        for _ in range(30):
            t0 = time.perf_counter()
            r = client.post(f"{url}/v1/budgets", json=MUST_SHOW)
            times.append(time.perf_counter() - t0)
            assert r.status_code == 200 and r.headers["x-cache"] == "hit"
    assert sorted(times)[len(times) // 2] < 0.02, times  # the median, over loopback HTTP


def test_a_finished_target_jobs_result_is_its_budget(url: str) -> None:
    """``GET /v1/jobs/{id}/result`` of a target's job answers the budget (the stored request,
    every field written out, plans again; ``bc_amplitude_km_s`` at its default is no conflict)."""
    body = {**SMALL, "nights": {"n_nights": 24, "target": {"ra_deg": 250.0, "dec_deg": -35.0}}}
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0)
    assert r.status_code == 202, r.text
    deadline = time.monotonic() + 300.0
    while (job := httpx.get(f"{url}{r.headers['Location']}", timeout=30.0).json())["state"] in ("queued",
                                                                                               "running"):
        assert time.monotonic() < deadline, job
        time.sleep(0.2)
    assert job["state"] == "done", job
    result = httpx.get(f"{url}/v1/jobs/{job['job_id']}/result", timeout=30.0)
    assert result.status_code == 200, result.text
    assert result.json()["simulation_id"] == job["simulation_id"] and "nights_skipped" in result.json()
    explicit = {**body, "nights": {**body["nights"], "bc_amplitude_km_s": 10.0}}
    r = httpx.post(f"{url}/v1/budgets", json=explicit, timeout=30.0)
    assert r.status_code == 422 and _fields(r) == {"nights.bc_amplitude_km_s"}
