"""``telluric-rv data fetch-hitran`` and ``data build --k-band-lines`` from the command line."""

from __future__ import annotations

import importlib
import subprocess
import sys
import urllib.error
from pathlib import Path

import pytest

from engine.atmosphere import hitran_online as ho
from engine.data import DataDir
from service.cli import main
from tests.engine.atmosphere.hitran_lines import FakeHitranOnline

pytest.importorskip("hapi")
REPO = Path(__file__).resolve().parents[2]


def _use_data_dir(monkeypatch: pytest.MonkeyPatch, path: Path) -> None:
    """Point the in-process CLI at ``path`` (the module's own name too: another test may have
    imported ``data_cmd`` while ``service.config.get_data_dir`` was patched)."""
    import service.cli.data_cmd as cmd

    monkeypatch.setenv("TELLURIC_RV_DATA", str(path))
    monkeypatch.setattr(cmd, "get_data_dir", lambda: DataDir(path))


def _cli(*args: str, data: Path) -> subprocess.CompletedProcess[str]:
    env = {"TELLURIC_RV_DATA": str(data), "PATH": "/usr/bin:/bin", "HOME": str(data)}
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, env=env, check=False, cwd=REPO)


def test_fetch_hitran_prints_the_checksums_then_build_selects_the_route(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(importlib.import_module("hapi.hapi").urllib2, "urlopen", FakeHitranOnline())
    _use_data_dir(monkeypatch, tmp_path)
    assert main(["data", "fetch-hitran", "--species", "ch4,n2o", "--max-nm", "2500"]) == 0
    out = capsys.readouterr().out
    manifest = ho.read_manifest(DataDir(tmp_path))["species"]
    assert set(manifest) == {"ch4", "n2o"} and manifest["ch4"]["max_nm"] == 2500.0
    assert f"CH4.data sha256:{manifest['ch4']['files']['CH4.data']}" in out
    # fetching does not change the route: `data build --k-band-lines hitran_lbl` chooses it
    assert ho.selected_route(DataDir(tmp_path)) == "psg"
    status = _cli("data", "status", data=tmp_path)
    assert "route (data build --k-band-lines): psg" in status.stdout
    assert "hitran lines ch4   verified" in status.stdout


def test_fetch_hitran_offline_exits_3_with_the_reason(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    def refuse(url: str) -> None:
        raise urllib.error.URLError("Network is unreachable")

    monkeypatch.setattr(importlib.import_module("hapi.hapi").urllib2, "urlopen", refuse)
    _use_data_dir(monkeypatch, tmp_path)
    assert main(["data", "fetch-hitran", "--species", "co2"]) == 3
    err = capsys.readouterr().err
    assert "could not fetch the HITRAN lines of CO2" in err and "PSG route" in err
    assert main(["data", "fetch-hitran", "--species", "h2o"]) == 2
    assert "species must be among ch4, co2, n2o" in capsys.readouterr().err


def test_build_with_hitran_lines_needs_them_fetched(tmp_path: Path) -> None:
    out = _cli("data", "build", "--only", "tellurics", "--k-band-lines", "hitran", data=tmp_path)
    assert out.returncode == 2
    assert "no HITRAN lines fetched" in out.stderr and "telluric-rv data fetch-hitran" in out.stderr
    assert ho.selected_route(DataDir(tmp_path)) == "psg"
