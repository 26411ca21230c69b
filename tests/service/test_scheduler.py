"""``--scheduler`` (CLI) and ``TELLURIC_RV_SCHEDULER`` (service): per-order tasks on Dask,
bit-identical to the local pool."""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from service.cli import main
from service.config import ENV_DATA, ENV_SCHEDULER, ServiceSettings, get_data_dir
from tests.client.conftest import serve
from tests.service.conftest import follow
from tests.service.test_cli_simulate import ARGS, BODY


def _cli_budget(root: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
                *extra: str) -> dict[str, object]:
    monkeypatch.setenv(ENV_DATA, str(root))
    get_data_dir.cache_clear()
    try:
        assert main([*ARGS, "--json", *extra]) == 0
    finally:
        get_data_dir.cache_clear()
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def test_settings_read_the_scheduler(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_SCHEDULER, raising=False)
    assert ServiceSettings.from_env().scheduler is None
    monkeypatch.setenv(ENV_SCHEDULER, "tcp://10.0.0.5:8786")
    assert ServiceSettings.from_env().scheduler == "tcp://10.0.0.5:8786"
    monkeypatch.setenv(ENV_SCHEDULER, "local")
    assert ServiceSettings.from_env().scheduler == "local"
    monkeypatch.setenv(ENV_SCHEDULER, "somewhere")
    with pytest.raises(ValueError, match=ENV_SCHEDULER):
        ServiceSettings.from_env()


def test_cli_rejects_a_bad_scheduler(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv(ENV_DATA, str(tmp_path))
    get_data_dir.cache_clear()
    assert main([*ARGS, "--scheduler", "nowhere"]) == 2
    assert "--scheduler" in capsys.readouterr().err
    assert main([*ARGS, "--workers", "0"]) == 2
    get_data_dir.cache_clear()


@pytest.mark.slow
def test_cli_local_cluster_equals_the_local_pool(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    local = _cli_budget(tmp_path / "a", monkeypatch, capsys)
    dask = _cli_budget(tmp_path / "b", monkeypatch, capsys, "--scheduler", "local", "--workers", "2")
    assert dask == local  # same simulation id, every number identical


@pytest.mark.slow
def test_service_runs_simulations_on_the_scheduler(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A real ``serve`` process with TELLURIC_RV_SCHEDULER pointing at a running cluster."""
    distributed = pytest.importorskip("distributed")
    expected = _cli_budget(tmp_path / "local", monkeypatch, capsys)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        live = contextmanager(serve)(tmp_path / "served", tmp_path / "server.log",
                                     {ENV_SCHEDULER: cluster.scheduler_address})
        with live as url, httpx.Client(base_url=url, timeout=30.0) as c:
            r = c.post("/v1/budgets", json=BODY)
            assert r.status_code == 202, r.text
            job = follow(c, r.headers["location"])
            assert job["state"] == "done", job
            served = c.get(job["result_url"]).json()
            ran = cluster.scheduler.task_prefixes  # the per-order tasks went through the cluster
            assert "run_split" in ran, sorted(ran)
    assert served == expected
