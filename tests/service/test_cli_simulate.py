"""``telluric-rv simulate --json`` prints the object POST /v1/budgets answers (shared adapter)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.cli import main
from service.config import ENV_DATA, get_data_dir
from tests.service.conftest import follow

BODY: dict[str, Any] = {
    "resolving_power": 30_000,
    "nights": {"n_nights": 20},
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0}, {"min_nm": 1000.0, "max_nm": 1025.0}],
}
ARGS = [
    "simulate",
    "--star",
    "M2V",
    "--resolving-power",
    "30000",
    "--nights",
    "20",
    "--min-nm",
    "1000",
    "--max-nm",
    "1060",
    "--n-orders",
    "3",
    "--range",
    "1000-1060",
    "--range",
    "1000-1025",
    "--analytic-inputs",
]


@pytest.fixture()
def data_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    root = tmp_path / "data"
    monkeypatch.setenv(ENV_DATA, str(root))
    get_data_dir.cache_clear()
    yield root
    get_data_dir.cache_clear()


@pytest.mark.slow
def test_simulate_json_equals_the_api_budget(data_env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from service.adapters.analytic import AnalyticInputs
    from service.app import create_app
    from service.config import ServiceSettings

    with TestClient(
        create_app(ServiceSettings(data_root=data_env), inputs=AnalyticInputs())
    ) as c:
        r = c.post("/v1/budgets", json=BODY)
        assert r.status_code == 202
        job = follow(c, r.headers["location"])
        api_budget = c.get(job["result_url"]).json()
    assert main([*ARGS, "--json"]) == 0  # reuses the simulation the service cached in the same data dir
    cli_budget = json.loads(capsys.readouterr().out)
    assert cli_budget == api_budget
    assert [r["name"] for r in cli_budget["ranges"]] == ["1000-1060", "1000-1025"]

    assert main(ARGS) == 0
    table = capsys.readouterr().out
    assert api_budget["simulation_id"] in table and "1000-1025" in table and "forward_model" in table


def test_simulate_rejects_bad_arguments_naming_the_field(
    data_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", "--nights", "0", "--json"]) == 2
    assert "nights.n_nights" in capsys.readouterr().err
    assert main(["simulate", "--star", "Vega"]) == 2
    assert "star" in capsys.readouterr().err
    assert main(["simulate", "--range", "nonsense"]) == 2
    assert "unknown range" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_of_one_band_computes_only_that_bands_orders(
    data_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``simulate --range K`` plans like ``POST /v1/budgets``: K's orders only, each one cached."""
    from engine.sim import BANDS, SimulationConfig
    from engine.sim.setup.orders import orders_needed

    args = ["simulate", "--nights", "12", "--min-nm", "1800", "--max-nm", "2500", "--n-orders", "40",
            "--range", "K", "--analytic-inputs", "--json"]
    assert main(args) == 0
    budget = json.loads(capsys.readouterr().out)
    needed = orders_needed(SimulationConfig(min_nm=1800.0, max_nm=2500.0, n_orders=40), [BANDS["K"]])
    assert needed is not None and 0 < len(needed) < 40
    computed = [p for p in (data_env / "cache" / "simulations" / "orders").glob("*.npz")
                if not p.name.startswith("nights-")]
    assert len(computed) == len(needed) == budget["ranges"][0]["n_orders"]


#: the issue's must-show target at Paranal, small: 3 orders at R = 30000
TARGET_ARGS = ["simulate", "--site", "paranal", "--resolving-power", "30000", "--min-nm", "1000",
               "--max-nm", "1060", "--n-orders", "3", "--method", "ccf_division", "--analytic-inputs",
               "--target-ra-deg", "330.84", "--target-dec-deg", "-56.79"]


def test_simulate_target_options_build_the_http_request() -> None:
    from service.cli import build_parser
    from service.cli.simulate_cmd import build_request

    args = build_parser().parse_args([*TARGET_ARGS, "--start", "2023-08-01", "--max-airmass", "1.8"])
    req = build_request(args)
    assert req.nights.target is not None and req.nights.target.ra_deg == 330.84
    assert req.nights.start == "2023-08-01" and req.nights.max_airmass == 1.8
    plain = build_request(build_parser().parse_args(["simulate"]))
    assert plain.nights.target is None and plain.nights.start is None


def test_simulate_off_season_start_is_refused_before_any_computation(
    data_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*TARGET_ARGS, "--nights", "60", "--start", "2023-01-01", "--json"]) == 2
    err = capsys.readouterr().err
    assert "nights.start" in err and "0 of the 60 nights" in err and "season" in err
    assert not (data_env / "cache" / "simulations").exists() or not any(
        (data_env / "cache" / "simulations").rglob("*.npz"))
    assert main([*TARGET_ARGS[:-4], "--target-dec-deg", "-30"]) == 2  # without RA: both or neither
    assert "--target-ra-deg" in capsys.readouterr().err
    assert main([*TARGET_ARGS[:-4], "--target-ra-deg", "10", "--target-dec-deg", "80"]) == 2
    assert "nights.target" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_target_runs_in_its_season(data_env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*TARGET_ARGS, "--nights", "20", "--json"]) == 0
    budget = json.loads(capsys.readouterr().out)
    assert "2023-07-01" <= budget["nights_start"] <= "2023-09-30" and budget["nights_skipped"] < 20
    assert main([*TARGET_ARGS, "--nights", "20"]) == 0
    table = capsys.readouterr().out
    assert f"nights from {budget['nights_start']}" in table and "skipped" in table
