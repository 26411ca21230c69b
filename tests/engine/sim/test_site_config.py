"""Sites in the configuration: the default sites read what they always read; new sites add to the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import engine.sim.config as C
from engine.atmosphere.sites import custom_site
from engine.data import DataDir
from engine.sim import SimulationConfig, analytic_inputs
from engine.sim.config import ConfigError
from engine.sim.inputs.products import data_checksums, required_products

PWV = [1.5, 1.6, 1.8, 2.0, 2.5, 3.0, 4.0, 4.2, 3.5, 2.5, 2.0, 1.7]


def test_default_sites_read_the_products_they_always_read() -> None:
    ids = {p.id for p in required_products(SimulationConfig())}
    expect = {"stars/M2V", "sites/kitt_peak_pwv",
              *(f"tellurics/{s}/{m:02d}" for s in ("kitt_peak", "maunakea") for m in range(1, 13))}
    assert ids == expect  # no GDAS product, no window: the default key's data part is unchanged


def test_default_checksums_hold_no_on_demand_entry(tmp_path: Path) -> None:
    assert data_checksums(SimulationConfig(), DataDir(tmp_path)) == {}  # nothing built, nothing announced


def test_a_new_site_enters_by_the_address_of_its_windows(tmp_path: Path) -> None:
    cfg = SimulationConfig(site="la_silla", min_nm=2000.0, max_nm=2400.0, n_orders=20)
    sums = data_checksums(cfg, DataDir(tmp_path))
    windows = sorted(k for k in sums if k.startswith("tellurics/la_silla/"))  # the coverage's tiles
    tiles = ("1900-2000nm", "2000-2100nm", "2100-2200nm", "2200-2300nm", "2300-2400nm", "2400-2500nm")
    assert windows == sorted(f"tellurics/la_silla/{m:02d}/{t}" for m in range(1, 13) for t in tiles)
    assert sums["sites/la_silla_pwv"].startswith("key:") and all(sums[k].startswith("key:") for k in windows)
    assert "sites/kitt_peak_pwv" not in sums  # the true site's own PWV record only
    # known before anything is built: the same address before and after
    assert data_checksums(cfg, DataDir(tmp_path)) == sums
    assert cfg.key(sums) != cfg.replace(site="kitt_peak").key(sums)


def test_mismatch_site_windows_and_custom_sites(tmp_path: Path) -> None:
    custom = custom_site(28.76, -17.88, 2396.0, PWV).id
    cfg = SimulationConfig(mismatch_site=custom, min_nm=1180.0, max_nm=1190.0, n_orders=1)
    ids = {p.id for p in required_products(cfg)}
    slug = custom_site(28.76, -17.88, 2396.0, PWV).slug
    assert {f"tellurics/{slug}/{m:02d}/1100-1200nm" for m in range(1, 13)} <= ids
    assert "sites/kitt_peak_pwv" in ids  # the true site still draws Kitt Peak's nights
    assert SimulationConfig.from_physics(cfg.physics()) == cfg


@pytest.mark.parametrize("field", ["site", "mismatch_site"])
def test_unknown_sites_are_refused_naming_the_field(field: str) -> None:
    with pytest.raises(ConfigError) as e:
        SimulationConfig(**{field: "mars"})
    assert e.value.field == field and "la_silla" in str(e.value)


def test_default_site_fields_keep_the_old_keys(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(C, "__version__", "0.1.0")
    sums = {"stars/M2V": "abc", "tellurics/kitt_peak/01": "def"}
    d = SimulationConfig(site="kitt_peak", mismatch_site="maunakea")
    assert d.key(sums) == "ace852efa231f8d5edb0203c"  # tests/engine/sim/test_config_keys.py's golden key
    assert SimulationConfig(site="paranal").key(sums) != d.key(sums)


def test_analytic_inputs_of_a_custom_site_use_its_position() -> None:
    site = custom_site(-30.0, -70.0, 2500.0, PWV)
    cfg = SimulationConfig(site=site.id, min_nm=1000.0, max_nm=1010.0, n_orders=1, n_nights=5)
    inputs = analytic_inputs(cfg)
    t = inputs.true
    assert (t.latitude_deg, t.longitude_deg, t.altitude_m) == (-30.0, -70.0, 2500.0)
    assert np.isfinite(inputs.true.pwv_ref_mm).all()
