"""Presets, range resolution, configuration validation and key stability."""

from __future__ import annotations

import dataclasses

import pytest

from engine.sim import BANDS, INSTRUMENTS, METHODS, ConfigError, SimulationConfig, resolve_range


def test_presets_match_method_md() -> None:
    assert set(INSTRUMENTS) == {"EFE_VIS", "EFE_NIR", "ESPRESSO", "EXPRES", "NEID", "CARMENES_VIS",
                                "CARMENES_NIR"}
    assert list(BANDS) == ["B", "V", "R", "I", "Z", "Y", "J", "H", "K"]
    assert (INSTRUMENTS["NEID"].min_nm, INSTRUMENTS["NEID"].max_nm) == (380.0, 930.0)
    assert (BANDS["J"].min_nm, BANDS["J"].max_nm) == (1100.0, 1300.0)
    assert all(r.kind == "instrument" for r in INSTRUMENTS.values())


def test_resolve_range() -> None:
    assert resolve_range("NEID") is INSTRUMENTS["NEID"]
    assert resolve_range("neid") is INSTRUMENTS["NEID"]
    assert resolve_range("J") is BANDS["J"]
    r = resolve_range("1100-1300.5")
    assert (r.min_nm, r.max_nm, r.kind) == (1100.0, 1300.5, "custom")
    assert resolve_range("380-900").kind == "comparison"
    with pytest.raises(ValueError, match="EFE_VIS"):
        resolve_range("XYZ")
    with pytest.raises(ValueError, match="min < max"):
        resolve_range("1300-1100")


def test_key_is_stable_and_ignores_float_noise() -> None:
    a = SimulationConfig()
    assert a.key() == SimulationConfig().key()
    assert a.key() == SimulationConfig(resolving_power=120_000.0 * (1 + 1e-13)).key()
    assert a.key() != SimulationConfig(resolving_power=100_000.0).key()
    assert a.key() != a.key({"stars/M2V": "abc"})
    assert a.key({"x": "1", "y": "2"}) == a.key({"y": "2", "x": "1"})
    assert len(a.key()) == 24 and int(a.key(), 16) >= 0
    assert a.methods == METHODS


@pytest.mark.parametrize(
    ("field", "value"),
    [("resolving_power", 10.0), ("n_nights", 0), ("methods", ("ccf_magic",)), ("min_nm", 3000.0),
     ("sampling_px_per_resel", 0.5), ("microtelluric_depth", 2.0), ("shift_spline_order", 4),
     ("airmass_model", "moon"), ("n_orders", 100000), ("bc_amplitude_km_s", -1.0)],
)
def test_invalid_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError) as info:
        SimulationConfig(**{field: value})
    assert info.value.field == field
    assert field in str(info.value)


def test_config_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        SimulationConfig().n_nights = 3  # type: ignore[misc]
