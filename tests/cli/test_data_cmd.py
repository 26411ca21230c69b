"""``telluric-rv data status|build`` from the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from engine.data import SOURCES
from engine.data.products import ONLINE_GROUPS


def _cli(*args: str, data: Path) -> subprocess.CompletedProcess[str]:
    env = {"TELLURIC_RV_DATA": str(data), "PATH": "/usr/bin:/bin", "HOME": str(data)}
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, env=env, check=False, cwd=Path(__file__).resolve().parents[2])


def test_status_json_lists_every_source_with_checksum_and_state(tmp_path: Path) -> None:
    out = _cli("data", "status", "--json", data=tmp_path)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["data_dir"] == str(tmp_path)
    by_id = {s["id"]: s for s in doc["sources"]}
    assert set(by_id) == set(SOURCES)
    for sid, s in by_id.items():
        assert s["sha256"] == SOURCES[sid].sha256
        assert s["state"] == "missing"
    for p in doc["products"]:
        # downloaded products (ONLINE_GROUPS: PHOENIX) come from no pinned archive
        assert p["state"] in {"missing", "built", "stale"} and (p["sources"] or p["group"] in ONLINE_GROUPS)
    assert {p["id"] for p in doc["products"] if p["group"] == "phoenix"} == {"phoenix/M2V", "phoenix/G2V"}


def test_status_table_is_readable(tmp_path: Path) -> None:
    out = _cli("data", "status", data=tmp_path)
    assert out.returncode == 0 and "sources:" in out.stdout and "hitran_antaress" in out.stdout


def test_unknown_group_is_a_usage_error(tmp_path: Path) -> None:
    out = _cli("data", "build", "--only", "planets", data=tmp_path)
    assert out.returncode == 2 and "invalid choice" in out.stderr


@pytest.mark.parametrize("args", [("--version",), ("data", "--help")])
def test_help_and_version(tmp_path: Path, args: tuple[str, ...]) -> None:
    assert _cli(*args, data=tmp_path).returncode == 0


def test_progress_is_plain_lines_when_not_a_terminal() -> None:
    import io

    from service.cli.progress import ProgressBars

    out = io.StringIO()
    bars = ProgressBars(stream=out)
    for i in range(101):
        bars("tellurics/kitt_peak/01", i / 100, f"step {i}")
    lines = out.getvalue().splitlines()
    assert len(lines) == 11  # one per tenth, the last at 100 %
    assert lines[0].startswith("tellurics/kitt_peak/01:   0%") and lines[-1].endswith("100% step 100")
    quiet = io.StringIO()
    ProgressBars(stream=quiet, disable=True)("x", 1.0, "done")
    assert quiet.getvalue() == ""
