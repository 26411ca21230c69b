"""Readiness per request, against a real ``telluric-rv serve`` on the data products (no analytic inputs).

The data directory holds none of the default configuration's products (the M2V star,
the Kitt Peak and Maunakea tellurics, the Kitt Peak PWV record).  A budget whose
products all exist or are built on demand inside its job (an uploaded star or a star
synthesised on first use, at custom sites whose telluric windows the job builds) is
admitted; one that reads a product only ``telluric-rv data build`` makes is a 503
naming that product and the command.  ``/readyz`` stays 200 (the job store and the
cache answer) and lists every product's state.

The server runs with ``PIP_NO_INDEX=1``: the admitted jobs cannot fetch the pinned
sources their windows are built from, so they fail at once, as a 503 problem naming
the source (never a 500), instead of downloading hundreds of MB.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.client.conftest import serve
from tests.service.test_star_uploads import spectrum

PWV = [1.5, 1.6, 1.8, 2.0, 2.5, 3.0, 4.0, 4.2, 3.5, 2.5, 2.0, 1.7]
#: a site built per window (custom PWV statistics: no GDAS record to build)
CUSTOM = {"latitude_deg": -31.27, "longitude_deg": 149.06, "altitude_m": 1149.0, "pwv_median_mm": PWV,
          "profile": "std"}
BODY: dict[str, Any] = {"nights": {"n_nights": 3, "seed": 5}, "methods": ["ccf_division"],
                        "resolving_power": 50000.0, "site": CUSTOM, "mismatch_site": CUSTOM,
                        "coverage": {"min_nm": 1040.0, "max_nm": 1060.0, "n_orders": 2}}


@pytest.fixture(scope="module")
def url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp: Path = tmp_path_factory.mktemp("readiness")
    # the data products, not analytic inputs; no package index: admitted jobs fail fast, never download
    yield from serve(tmp / "data", tmp / "server.log", {"PIP_NO_INDEX": "1"}, args=("--workers", "1"))


@pytest.fixture(scope="module")
def upload(url: str) -> str:
    wave, flux = spectrum()
    body = {"wavelength": list(map(float, wave)), "flux": list(map(float, flux)), "wavelength_unit": "nm",
            "frame": "vacuum"}
    r = httpx.post(f"{url}/v1/stars", json=body, timeout=60.0)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def _follow(url: str, location: str, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while (job := httpx.get(f"{url}{location}", params={"wait": 5}, timeout=30.0).json())["state"] in (
            "queued", "running"):
        assert time.monotonic() < deadline, job
    return job  # type: ignore[no-any-return]


def _missing(r: httpx.Response) -> list[str]:
    assert r.status_code == 503, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert int(r.headers["retry-after"]) > 0
    body = r.json()
    assert [p["id"] for p in body["products"]] == [m.split(" ")[0] for m in body["missing"]]
    for p in body["products"]:
        assert p["build"] == f"telluric-rv data build --only {p['group']}"
        assert p["build"] in body["detail"]
    return [p["id"] for p in body["products"]]


def test_readyz_is_ready_without_the_default_products_and_lists_them(url: str) -> None:
    r = httpx.get(f"{url}/readyz", timeout=30.0)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "ready" and body["inputs"] == "data products"
    assert body["products"]["stars/M2V"] == "missing"
    assert body["products"]["tellurics/kitt_peak/01"] == "missing"
    default = body["default_configuration"]
    assert default["ready"] is False and "stars/M2V (missing)" in default["missing"]
    assert body["on_demand"]  # what jobs build themselves is said


@pytest.mark.parametrize("star", ["upload", "K5V"])
def test_a_budget_of_buildable_products_is_admitted(url: str, upload: str, star: str) -> None:
    body = {**BODY, "star": {"upload": upload} if star == "upload" else star}
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0)
    assert r.status_code == 202, r.text
    job = _follow(url, r.headers["location"])
    # the job builds the custom site's windows first; their sources cannot be fetched here
    assert job["state"] == "failed", job
    problem = job["problem"]
    assert problem["status"] == 503 and "data-missing" in problem["type"], problem
    assert problem["source"] and "telluric-rv data build" in problem["detail"], problem


def test_a_budget_reading_a_product_no_job_builds_is_a_503_naming_it(url: str, upload: str) -> None:
    # the default star: only its product is missing, the custom sites are built on demand
    assert _missing(httpx.post(f"{url}/v1/budgets", json={**BODY, "star": "M2V"}, timeout=30.0)) == [
        "stars/M2V"]
    # an uploaded star at Kitt Peak: its whole telluric products and PWV record, not the star
    r = httpx.post(f"{url}/v1/budgets", json={**BODY, "star": {"upload": upload}, "site": "kitt_peak"},
                   timeout=30.0)
    missing = _missing(r)
    assert set(missing) == {f"tellurics/kitt_peak/{m:02d}" for m in range(1, 13)} | {"sites/kitt_peak_pwv"}
    assert "telluric-rv data build --only tellurics" in r.json()["detail"]


def test_sweeps_are_admitted_or_refused_by_their_points_products(url: str, upload: str) -> None:
    base = {**BODY, "star": {"upload": upload}}
    ok = httpx.post(f"{url}/v1/sweeps", json={"base": base, "axes": {"resolving_power": [40000.0, 45000.0]}},
                    timeout=30.0)
    assert ok.status_code == 202, ok.text
    r = httpx.post(f"{url}/v1/sweeps", json={"base": base, "axes": {"star": [{"upload": upload}, "M2V"]}},
                   timeout=30.0)
    assert _missing(r) == ["stars/M2V"]
    assert "grid point 1" in r.json()["detail"]
