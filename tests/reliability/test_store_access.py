"""A job store that cannot be opened is not corrupt: a clear start-up error, the file kept."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.jobs import JobStore
from tests.client.conftest import REPO, free_port
from tests.reliability.conftest import budget, follow, launch, shutdown

pytestmark = pytest.mark.slow


def _serve(data: Path, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "TELLURIC_RV_DATA": str(data), "MPLBACKEND": "Agg"}
    env.pop("TELLURIC_RV_API_TOKEN", None)
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "serve", "--analytic-inputs", "--host", "127.0.0.1",
         "--port", str(free_port()), "--log-level", "warning"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout_s,
    )


def _asides(db: Path) -> list[Path]:
    return sorted(db.parent.glob(db.name + ".corrupt-*"))


def test_a_store_that_cannot_be_opened_is_a_clear_start_up_error(tmp_path: Path) -> None:
    data = tmp_path / "data"
    db = data / "cache" / "jobs.sqlite3"
    db.mkdir(parents=True)  # a directory where the file should be: "unable to open database file"
    (db / "keep").write_text("operator's file")
    out = _serve(data)
    assert out.returncode != 0, out.stdout + out.stderr
    text = out.stdout + out.stderr
    assert "Traceback" not in text, text
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, text
    assert str(db) in lines[0] and "cannot open the job store" in lines[0], lines[0]
    assert _asides(db) == [] and (db / "keep").read_text() == "operator's file"


@pytest.fixture()
def read_only_mount(tmp_path: Path) -> Iterator[Path]:
    """A tmpfs at ``tmp_path/ro`` (skipped where this process may not mount); remount it with
    ``mount -o remount,ro``."""
    where = tmp_path / "ro"
    where.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "tmpfs", str(where)],
                                           capture_output=True).returncode != 0:
        pytest.skip("needs permission to mount a tmpfs")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def test_a_sound_store_on_a_read_only_file_system_is_kept_and_named(read_only_mount: Path) -> None:
    data = read_only_mount / "data"
    db = data / "cache" / "jobs.sqlite3"
    store = JobStore(db)
    job = store.create("k", {"n": 1})
    store.finish("k", "done")
    del store
    before = db.read_bytes()
    subprocess.run(["mount", "-o", "remount,ro", str(read_only_mount)], check=True)
    out = _serve(data)
    text = out.stdout + out.stderr
    assert out.returncode != 0, text
    assert "Traceback" not in text, text
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and str(db) in lines[0] and "read-only" in lines[0], text
    assert db.read_bytes() == before and _asides(db) == []
    ro = sqlite3.connect(f"file:{db}?immutable=1", uri=True)
    assert ro.execute("SELECT state FROM jobs WHERE job_id = ?", (job.job_id,)).fetchone() == ("done",)
    ro.close()


def test_a_read_only_simulation_cache_fails_the_job_with_a_problem_naming_it(
    read_only_mount: Path, tmp_path: Path
) -> None:
    data = tmp_path / "data"
    cache = data / "cache" / "simulations"
    cache.mkdir(parents=True)
    subprocess.run(["mount", "--bind", str(read_only_mount), str(cache)], check=True)
    try:
        subprocess.run(["mount", "-o", "remount,ro,bind", str(cache)], check=True)
        server = launch(tmp_path, data=data)
        try:
            with server.client() as c:
                job = c.post("/v1/budgets", json=budget(61)).json()
                done = follow(c, job["job_id"])
            assert done["state"] == "failed", done
            problem = done["problem"]
            assert problem["status"] == 503 and problem["type"].endswith("/cache-unwritable"), problem
            assert str(cache) in problem["detail"] and "Read-only file system" in problem["detail"]
            with server.client() as c:  # the probe says so too (without the path)
                ready = c.get("/readyz")
            assert ready.status_code == 503 and ready.json()["type"].endswith("/cache-unwritable"), ready.text
            assert "cache/simulations" in ready.json()["detail"] and str(cache) not in ready.text
        finally:
            shutdown(server)
    finally:
        subprocess.run(["umount", "-l", str(cache)], capture_output=True)
