"""The Dockerfile, read (no Docker engine here), and its entrypoint command run locally."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.client.conftest import free_port, stop, wait_healthy

REPO = Path(__file__).resolve().parents[2]
DOCKERFILE = REPO / "Dockerfile"


def _instructions() -> list[tuple[str, str]]:
    text = re.sub(r"\\\n\s*", " ", DOCKERFILE.read_text())  # join continuation lines
    out = []
    in_heredoc = None
    for line in text.splitlines():
        if in_heredoc:
            if line.strip() == in_heredoc:
                in_heredoc = None
            continue
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        word, _, rest = line.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        m = re.search(r"<<'?(\w+)'?", rest)
        if m:
            in_heredoc = m.group(1)
    return out


def _exec_form(rest: str) -> list[str]:
    argv = json.loads(rest)
    assert isinstance(argv, list) and all(isinstance(a, str) for a in argv), "exec form expected"
    return argv


def test_dockerfile_is_multistage_slim_non_root_with_volume_and_healthcheck() -> None:
    ins = _instructions()
    froms = [r for w, r in ins if w == "FROM"]
    assert len(froms) >= 2 and all("slim" in f for f in froms)
    assert any(" AS builder" in f for f in froms) and "COPY --from=builder" in DOCKERFILE.read_text()
    users = [r for w, r in ins if w == "USER"]
    assert users and users[-1].split(":")[0] not in ("root", "0")
    env = " ".join(r for w, r in ins if w == "ENV")
    data = re.search(r"TELLURIC_RV_DATA=(\S+)", env)
    assert data, "TELLURIC_RV_DATA must be set"
    volumes = [v for w, r in ins if w == "VOLUME" for v in _exec_form(r)]
    assert data.group(1) in volumes
    # the compiled kernels persist in the data volume (the installed package folder is read-only)
    numba = re.search(r"NUMBA_CACHE_DIR=(\S+)", env)
    assert numba and numba.group(1).startswith(data.group(1).rstrip("/") + "/")
    (health,) = [r for w, r in ins if w == "HEALTHCHECK"]
    assert "/healthz" in health and "CMD [" in health
    (cmd,) = [r for w, r in ins if w == "CMD"]
    argv = _exec_form(cmd)
    # the CLI's serve: connection limits, header timeout (uvicorn alone has neither)
    assert argv[:2] == ["telluric-rv", "serve"] and "--host" in argv
    ignore = (REPO / ".dockerignore").read_text()
    assert ".venv" not in [line.strip("!/ ") for line in ignore.splitlines() if line.startswith("!")]


@pytest.mark.slow
def test_entrypoint_command_serves_and_passes_its_healthcheck(tmp_path: Path) -> None:
    ins = _instructions()
    argv = _exec_form(next(r for w, r in ins if w == "CMD"))
    port = str(free_port())
    argv = [sys.executable, "-m", "service.cli", *argv[1:]]
    argv[argv.index("--port") + 1] = port
    argv[argv.index("--host") + 1] = "127.0.0.1"
    env = {**os.environ, "TELLURIC_RV_DATA": str(tmp_path / "data"), "MPLBACKEND": "Agg"}
    with open(tmp_path / "server.log", "wb") as log:
        proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            url = f"http://127.0.0.1:{port}"
            wait_healthy(url, proc)
            health = next(r for w, r in ins if w == "HEALTHCHECK")
            check = _exec_form(health[health.index("CMD [") + 4 :])
            check = [sys.executable if a == "python" else a.replace(":8000/", f":{port}/") for a in check]
            assert subprocess.run(check, timeout=30).returncode == 0
            ready = httpx.get(f"{url}/readyz")
            assert ready.status_code in (200, 503)
            if ready.status_code == 503:  # empty data volume: not ready, says how to fix it
                assert "telluric-rv data build" in ready.json()["detail"] and ready.headers["retry-after"]
            assert httpx.get(f"{url}/v1/methods").status_code == 200
        finally:
            stop(proc)
    # graceful shutdown on SIGTERM (uvicorn re-raises the signal once the lifespan has closed)
    assert proc.returncode in (0, -15)
    assert "Application shutdown complete" in (tmp_path / "server.log").read_text()
