"""The study's ``star_source`` option: the configurations it runs and the products it needs."""

from __future__ import annotations

from pathlib import Path

from engine.data import DataDir
from engine.sim import SimulationConfig
from service.study import MissingDataError, StudyOptions, study_config
from service.study.config import missing_products


def test_default_study_configuration_is_unchanged() -> None:
    for star in ("M2V", "G2V"):
        cfg = study_config(star, StudyOptions())
        assert cfg == SimulationConfig(star=star) and cfg.star_source == "synthesis"
        assert cfg.key() == SimulationConfig(star=star).key()


def test_phoenix_study_runs_phoenix_configurations_and_needs_their_products(tmp_path: Path) -> None:
    options = StudyOptions(star_source="phoenix", n_nights=20, min_nm=1000.0, max_nm=1100.0)
    configs = [study_config(s, options) for s in options.stars]
    assert [c.star_source for c in configs] == ["phoenix", "phoenix"]
    assert configs[0].key() != study_config("M2V", StudyOptions(n_nights=20, min_nm=1000.0,
                                                                max_nm=1100.0)).key()
    missing = {p["id"]: p for p in missing_products(DataDir(tmp_path), configs)}
    assert {"phoenix/M2V", "phoenix/G2V"} <= set(missing)
    assert not any(i.startswith("stars/") for i in missing)  # the synthesised presets are not read
    err = MissingDataError(list(missing.values()))
    assert "--only phoenix" in err.command
    # an explicit override wins over the option (the option only fills the default)
    explicit = StudyOptions(star_source="phoenix", overrides={"star_source": "synthesis"})
    assert study_config("M2V", explicit).star_source == "synthesis"
