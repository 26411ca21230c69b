"""Bad input never reaches the engine: every violation is problem+json naming the field; no 500."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.service.conftest import small

PROBLEM = "application/problem+json"


def _problem(r: Any, status: int) -> dict[str, Any]:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert {"type", "title", "status", "detail", "instance"} <= set(body) and body["status"] == status
    return body


def _fields(body: dict[str, Any]) -> set[str]:
    return {e["field"] for e in body.get("errors") or []}


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"star": "K9V"}, "star"),
        ({"star": {"teff_k": 4000.0, "logg": 4.5}}, "star.m_h"),
        ({"star": {"teff_k": 1000.0, "logg": 4.5, "m_h": 0.0}}, "star.teff_k"),
        ({"site": "mars"}, "site"),
        ({"mismatch_site": 3}, "mismatch_site"),
        ({"resolving_power": 10}, "resolving_power"),
        ({"resolving_power": "high"}, "resolving_power"),
        ({"sampling_px_per_resel": 0}, "sampling_px_per_resel"),
        ({"nights": {"n_nights": 0}}, "nights.n_nights"),
        ({"nights": {"n_nights": 2.5}}, "nights.n_nights"),
        ({"nights": {"bc_amplitude_km_s": 99}}, "nights.bc_amplitude_km_s"),
        ({"nights": {"seed": -1}}, "nights.seed"),
        ({"nights": {"n_nights": 20, "cloudy": True}}, "nights.cloudy"),
        ({"coverage": {"min_nm": 100, "max_nm": 1060, "n_orders": 3}}, "coverage.min_nm"),
        ({"coverage": {"min_nm": 1000, "max_nm": 9000, "n_orders": 3}}, "coverage.max_nm"),
        ({"coverage": {"min_nm": 1060, "max_nm": 1000, "n_orders": 3}}, "coverage"),
        ({"coverage": {"min_nm": 1000, "max_nm": 1060, "n_orders": -1}}, "coverage.n_orders"),
        ({"snr_photon": 0}, "snr_photon"),
        ({"snr_weights": "x"}, "snr_weights"),
        ({"methods": []}, "methods"),
        ({"methods": ["telepathy"]}, "methods.0"),
        ({"methods": ["forward_model", "forward_model"]}, "methods"),
        ({"fit_microtellurics": "maybe"}, "fit_microtellurics"),
        ({"microtelluric_depth": 2}, "microtelluric_depth"),
        ({"injected_rv_m_s": 1e12}, "injected_rv_m_s"),
        ({"ranges": []}, "ranges"),
        ({"ranges": [{"preset": "HARPS"}]}, "ranges.0.preset"),
        ({"ranges": [{"min_nm": 1010}]}, "ranges.0"),
        ({"ranges": [{"min_nm": 1050, "max_nm": 1010}]}, "ranges.0"),
        ({"ranges": [{"min_nm": 900, "max_nm": 1010}]}, "ranges"),
        ({"ranges": [{"preset": "NEID"}]}, "ranges.0.preset"),  # outside the 1000-1060 coverage
        ({"ranges": [{"min_nm": 1000, "max_nm": 1000.5}]}, "ranges.0"),  # holds no order centre
        ({"ranges": [{"preset": "J", "name": "a b"}]}, "ranges.0.name"),
        (
            {"coverage": {"min_nm": 1000, "max_nm": 1060, "n_orders": 200}},
            "coverage.n_orders",
        ),  # orders < 50 px
        ({"surprise": 1}, "surprise"),
    ],
)
def test_every_field_violation_is_a_422_naming_the_field(
    api: Any, change: dict[str, Any], field: str
) -> None:
    body = _problem(api.post("/v1/budgets", json={**small(), **change}), 422)
    assert field in _fields(body), body
    assert field in body["detail"]
    assert all(e["message"] for e in body["errors"])


def test_unknown_preset_lists_the_valid_ones(api: Any) -> None:
    body = _problem(api.post("/v1/budgets", json=small(star="Vega")), 422)
    (err,) = body["errors"]
    assert err["field"] == "star"
    assert all(f"'{sid}'" in err["message"] for sid in ("F5V", "G2V", "K5V", "M2V", "M5V"))


def test_malformed_and_non_object_json(api: Any) -> None:
    bad = api.post("/v1/budgets", content=b'{"star": "M2V",', headers={"content-type": "application/json"})
    body = _problem(bad, 422)
    assert _fields(body) == {"body"} and "JSON" in body["errors"][0]["message"]
    _problem(api.post("/v1/budgets", json=[1, 2, 3]), 422)
    _problem(api.post("/v1/budgets", content=b"star=M2V", headers={"content-type": "text/plain"}), 422)
    body = _problem(
        api.post("/v1/budgets", content=b"\xff\xfe{", headers={"content-type": "application/json"}), 422
    )
    assert _fields(body) == {"body"}


def test_oversized_body_is_413_with_the_limit(api: Any) -> None:
    limit = api.app.state.svc.limits.max_body_bytes
    big = json.dumps({**small(), "padding": "x" * (limit + 10)}).encode()
    body = _problem(api.post("/v1/budgets", content=big, headers={"content-type": "application/json"}), 413)
    assert body["limit"]["limit"] == limit and body["limit"]["name"] == "max_body_bytes"

    def chunks() -> Any:  # no Content-Length: the streamed body is counted
        for _ in range(limit // 1000 + 2):
            yield b" " * 1000

    _problem(api.post("/v1/budgets", content=chunks(), headers={"content-type": "application/json"}), 413)


def test_unknown_resources_are_404(api: Any) -> None:
    assert "job" in _problem(api.get("/v1/jobs/0123456789abcdef0123456789abcdef"), 404)["title"].lower()
    _problem(api.delete("/v1/jobs/0123456789abcdef0123456789abcdef"), 404)
    _problem(api.get("/v1/jobs/0123456789abcdef0123456789abcdef/result"), 404)
    for path in (
        "/v1/simulations/0123456789abcdef01234567",
        "/v1/simulations/..%2f..%2fetc",
        "/v1/simulations/0123456789abcdef01234567/orders",
        "/v1/simulations/0123456789abcdef01234567/nights",
        "/v1/nothing-here",
    ):
        _problem(api.get(path), 404)
    _problem(api.put("/v1/budgets", json={}), 405)


def test_malformed_ids_are_422_before_any_lookup(api: Any) -> None:
    huge = "x" * 20_000
    for path, field in (
        ("/v1/jobs/not-a-job", "job_id"),
        (f"/v1/jobs/{huge}", "job_id"),
        ("/v1/jobs/not-a-job/result", "job_id"),
        ("/v1/simulations/nope/orders", "simulation_id"),
        (f"/v1/simulations/{huge}", "simulation_id"),
    ):
        r = api.get(path)
        body = _problem(r, 422)
        assert _fields(body) == {field} and len(r.content) < 2000, path  # the id is not echoed
    body = _problem(api.delete("/v1/jobs/not-a-job"), 422)
    assert _fields(body) == {"job_id"}


def test_query_violations_name_the_parameter(api: Any) -> None:
    sim = "/v1/simulations/0123456789abcdef01234567"
    body = _problem(api.get(f"{sim}/orders", params={"snr": -1}), 422)
    assert _fields(body) == {"snr"}
    body = _problem(api.get(f"{sim}/nights", params={"order": -2}), 422)
    assert _fields(body) == {"order"}
    body = _problem(api.get(f"{sim}/orders", params={"format": "xml"}), 422)
    assert _fields(body) == {"format"}


def test_compute_limits_name_the_limit(service_settings: Any) -> None:
    from service.adapters.analytic import AnalyticInputs
    from service.app import create_app
    from service.config import Limits

    tight = dataclasses.replace(service_settings, limits=Limits(max_nights=50, max_ranges=1, max_orders=3))
    with TestClient(create_app(tight, inputs=AnalyticInputs())) as c:
        body = _problem(c.post("/v1/budgets", json=small(nights={"n_nights": 51})), 422)
        assert _fields(body) == {"nights.n_nights"} and body["limit"] == {
            "name": "max_nights",
            "value": 51,
            "limit": 50,
        }
        body = _problem(c.post("/v1/budgets", json=small()), 422)  # two ranges
        assert _fields(body) == {"ranges"} and body["limit"]["name"] == "max_ranges"
        body = _problem(
            c.post("/v1/budgets", json=small(coverage={"min_nm": 1000, "max_nm": 1060, "n_orders": 4})), 422
        )
        assert _fields(body) == {"coverage.n_orders"} and body["limit"]["name"] == "max_orders"


def test_unexpected_errors_are_a_generic_500_without_internals(
    service_settings: Any, caplog: pytest.LogCaptureFixture
) -> None:
    from service.adapters.analytic import AnalyticInputs
    from service.app import create_app

    app = create_app(service_settings, inputs=AnalyticInputs())

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internal detail /etc/passwd")

    with TestClient(app, raise_server_exceptions=False) as c, caplog.at_level("ERROR"):
        r = c.get("/boom")
    body = _problem(r, 500)
    assert "secret" not in r.text and "Traceback" not in r.text and "RuntimeError" not in r.text
    assert body["incident"] in caplog.text and "secret internal detail" in caplog.text


def test_without_data_products_only_the_budgets_reading_them_are_503(tmp_path: Path) -> None:
    from engine.data import all_products
    from service.app import create_app
    from service.config import ServiceSettings

    if not all_products():
        pytest.skip("no data products registered yet")
    with TestClient(create_app(ServiceSettings(data_root=tmp_path / "empty"))) as c:
        assert c.get("/healthz").status_code == 200
        ready = c.get("/readyz")  # ready for the budgets that read no missing product (per request)
        assert ready.status_code == 200 and ready.json()["products"]["stars/M2V"] == "missing"
        assert ready.json()["default_configuration"]["ready"] is False
        r = c.post("/v1/budgets", json=small())
        body = _problem(r, 503)
        assert int(r.headers["retry-after"]) > 0 and "telluric-rv data build --only stars" in body["detail"]
        assert "stars/M2V (missing)" in body["missing"]


def test_ready_with_supplied_inputs(api: Any) -> None:
    r = api.get("/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready"
    assert api.get("/healthz").json()["status"] == "ok"


def test_jobs_interrupted_by_a_crash_are_reported_failed(tmp_path: Path) -> None:
    from service.adapters.analytic import AnalyticInputs
    from service.app import create_app
    from service.config import ServiceSettings
    from service.jobs import JobStore

    settings = ServiceSettings(data_root=tmp_path / "data")
    store = JobStore(settings.job_db_path)  # a previous process left a running job behind
    job = store.create("00112233445566778899aabb", small())
    store.report(job.sim_key, "orders", 0.3, "1/3 orders")
    with TestClient(create_app(settings, inputs=AnalyticInputs())) as c:
        got = c.get(f"/v1/jobs/{job.job_id}").json()
    assert got["state"] == "failed" and got["progress"] == pytest.approx(0.3)
    assert "POST the budget again" in got["problem"]["detail"]


def test_presets(api: Any) -> None:
    inst = {r["id"]: r for r in api.get("/v1/instruments").json()}
    neid = {k: inst["NEID"][k] for k in ("id", "min_nm", "max_nm", "kind")}  # + R, sampling, site (trade)
    assert neid == {"id": "NEID", "min_nm": 380.0, "max_nm": 930.0, "kind": "instrument"}
    assert len(inst) == 7
    bands = {r["id"]: (r["min_nm"], r["max_nm"]) for r in api.get("/v1/bands").json()}
    assert bands["J"] == (1100.0, 1300.0) and len(bands) == 9
    sites = {s["id"]: s for s in api.get("/v1/sites").json()}
    assert sites["kitt_peak"]["altitude_m"] == 2096.0 and sites["maunakea"]["altitude_m"] == 4205.0
    methods = [m["id"] for m in api.get("/v1/methods").json()]
    assert methods == [
        "ccf_no_correction",
        "ccf_division",
        "ccf_division_mismatch",
        "forward_model",
        "forward_model_mismatch",
    ]
    stars = api.get("/v1/stars")
    if stars.status_code == 200:
        by_id = {s["id"]: s for s in stars.json()}
        assert by_id["M2V"]["teff_k"] == pytest.approx(3563) and by_id["G2V"]["teff_k"] == pytest.approx(5772)
