"""``--star-source phoenix`` on the command line: simulate, star, reproduce, data build.

A fake PHOENIX grid (tests/phoenix_grid.py) read through ``file://``; offline is a clear
error message and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.cli import main
from service.config import ENV_DATA, ENV_PHOENIX_URL, get_data_dir
from tests.phoenix_grid import write_grid

SIMULATE = ["simulate", "--star", "M2V", "--resolving-power", "30000", "--nights", "10", "--min-nm", "1000",
            "--max-nm", "1060", "--n-orders", "3", "--range", "1000-1060", "--analytic-inputs",
            "--method", "ccf_division", "--json"]


@pytest.fixture()
def data_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    root = tmp_path / "data"
    monkeypatch.setenv(ENV_DATA, str(root))
    monkeypatch.delenv(ENV_PHOENIX_URL, raising=False)
    get_data_dir.cache_clear()
    yield root
    get_data_dir.cache_clear()


@pytest.fixture(scope="module")
def mirror(tmp_path_factory: pytest.TempPathFactory) -> str:
    root = tmp_path_factory.mktemp("mirror")
    write_grid(root, min_nm=985.0, max_nm=1075.0, step_a=0.02, stars=("M2V", "G2V"))
    return root.as_uri()


def _offline() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.slow
def test_simulate_with_phoenix_from_a_file_mirror(data_env: Path, mirror: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*SIMULATE, "--star-source", "phoenix", "--phoenix-url", mirror]) == 0
    budget = json.loads(capsys.readouterr().out)
    assert "phoenix/M2V" in budget["provenance"]["data"]
    assert main(SIMULATE) == 0  # the preset: another simulation
    preset = json.loads(capsys.readouterr().out)
    assert preset["simulation_id"] != budget["simulation_id"]
    # offline now: the product in the data directory is enough (nothing to fetch)
    assert main([*SIMULATE, "--star-source", "phoenix", "--phoenix-url", _offline()]) == 0
    assert json.loads(capsys.readouterr().out)["simulation_id"] == budget["simulation_id"]


def test_simulate_offline_is_a_clear_error(data_env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*SIMULATE, "--star-source", "phoenix", "--phoenix-url", _offline()]) == 3
    err = capsys.readouterr().err
    assert "--star-source phoenix" in err and "could not download" in err
    assert "--phoenix-url" in err and ENV_PHOENIX_URL in err and "Traceback" not in err


def test_reproduce_offline_is_a_clear_error(data_env: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["reproduce", "--out", str(tmp_path / "out"), "--star", "G2V", "--star-source", "phoenix",
                 "--phoenix-url", _offline(), "--quiet"])
    assert code == 3
    assert "PHOENIX spectra of G2V" in capsys.readouterr().err


def test_star_command_writes_the_phoenix_spectrum(data_env: Path, mirror: str, tmp_path: Path) -> None:
    out = tmp_path / "m2v.csv"
    assert main(["star", "--preset", "M2V", "--star-source", "phoenix", "--phoenix-url", mirror,
                 "--min-nm", "1000", "--max-nm", "1002", "-o", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert rows[0] == "wavelength_nm,flux" and len(rows) > 1000
    # explicit parameters interpolate the same downloaded nodes (no preset product)
    js = tmp_path / "t.json"
    assert main(["star", "--teff", "3563", "--logg", "4.8", "--mh", "-0.38", "--star-source", "phoenix",
                 "--phoenix-url", mirror, "--min-nm", "1000", "--max-nm", "1002", "-o", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["meta"]["source"] == "phoenix"
    first = [float(r.split(",")[1]) for r in rows[1:]]
    # same nodes, same code; only the continuum fit saw another range (2 nm, not the product's)
    assert doc["flux"][:100] == pytest.approx(first[:100], abs=1e-3)
    assert min(doc["flux"]) < 0.9


def test_star_command_offline(data_env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["star", "--preset", "G2V", "--star-source", "phoenix", "--phoenix-url", _offline(),
                 "--min-nm", "1000", "--max-nm", "1002"]) == 1
    assert "--phoenix-url" in capsys.readouterr().err


def test_data_build_only_phoenix_from_a_mirror(data_env: Path, mirror: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "build", "--only", "phoenix", "--phoenix-url", mirror]) == 0
    assert "2 product(s) built" in capsys.readouterr().err
    assert main(["data", "status", "--json"]) == 0
    status = {p["id"]: p for p in json.loads(capsys.readouterr().out)["products"]}
    assert status["phoenix/M2V"]["state"] == status["phoenix/G2V"]["state"] == "built"
    assert status["stars/M2V"]["state"] == "missing"  # --only phoenix built nothing else
