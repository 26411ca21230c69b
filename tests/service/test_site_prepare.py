"""A job builds what its source makes on first use (``source.prepare``: a site's windows), with progress."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from engine.sim import SimulationConfig
from service.adapters.analytic import AnalyticInputs
from tests.service.conftest import follow, small

PWV = [1.5, 1.6, 1.8, 2.0, 2.5, 3.0, 4.0, 4.2, 3.5, 2.5, 2.0, 1.7]
CUSTOM = {"latitude_deg": -31.27, "longitude_deg": 149.06, "altitude_m": 1149.0, "pwv_median_mm": PWV,
          "profile": "std"}


@dataclasses.dataclass(frozen=True)
class PreparingInputs(AnalyticInputs):
    """Analytic inputs whose ``prepare`` records what the job asked it to build."""

    marker_dir: str = ""

    def prepare(self, config: SimulationConfig, min_nm: float, max_nm: float, *,
                progress: Callable[[str, float, str], None] | None = None, pool: object = None) -> list[str]:
        if progress is not None:
            progress("site-products", 0.5, f"building {config.site}")
        path = Path(self.marker_dir) / f"{len(list(Path(self.marker_dir).iterdir()))}.json"
        path.write_text(json.dumps({"site": config.site, "mismatch_site": config.mismatch_site}))
        return []


@pytest.fixture(scope="module")
def prep_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Path]]:
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import ServiceSettings

    root = tmp_path_factory.mktemp("prep")
    marks = root / "marks"
    marks.mkdir()
    app = create_app(ServiceSettings(data_root=root / "data", workers=1),
                     inputs=PreparingInputs(marker_dir=str(marks)))
    with TestClient(app) as client:
        yield client, marks


def test_the_job_prepares_its_sites_before_simulating(prep_api: tuple[Any, Path]) -> None:
    api, marks = prep_api
    r = api.post("/v1/budgets", json=small(site=CUSTOM))
    assert r.status_code == 202, r.text
    job = follow(api, r.headers["location"])
    assert job["state"] == "done", job
    (mark,) = [json.loads(p.read_text()) for p in marks.iterdir()]
    assert mark["site"].startswith("custom:{") and json.loads(mark["site"][7:])["altitude_m"] == 1149.0
    assert mark["mismatch_site"] == "maunakea"
    again = api.post("/v1/budgets", json=small(site=CUSTOM))
    assert again.status_code == 200 and len(list(marks.iterdir())) == 1  # cached: no job, no build
