"""The campaign's start (``first_night_day``) and a target's season (``target_season``).

The golden keys and digests were computed with the code before ``first_night_day``
existed: a configuration that leaves it at 0 (1 January) keeps its keys and its nights
bit for bit, with or without a target.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

import engine.sim.config as C
from engine.atmosphere.sites import get_site
from engine.sim import SimulationConfig, analytic_inputs, make_nights
from engine.sim.config import ConfigError
from engine.sim.setup.nights import (
    NotObservable,
    bc_sine,
    calendar_date,
    check_observable,
    day_of_calendar,
    month_of_day,
    observable_days,
    opposition_day,
    target_season,
)
from tests.engine.sim.nights_digest import nights_digest

SMALL = dict(min_nm=1000.0, max_nm=1010.0, n_orders=1)
CHECKSUMS = {"stars/M2V": "abc", "tellurics/paranal/01": "def"}
PARANAL = get_site("paranal")
POS = (PARANAL.latitude_deg, PARANAL.longitude_deg, PARANAL.altitude_m)
#: RA 22 h 03 m, dec -56.8 (the issue's must-show target): behind the Sun from January to March
RA22 = (330.84, -56.79)


def _night(**kw: object) -> SimulationConfig:
    return SimulationConfig(**SMALL, site="paranal", airmass_model="astropy_night", **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(("changes", "keys"), [
    ({}, ("bd9dfbdae31a7e944219b898", "8763bf832ac875be4dfe7ead", "419425e3a6db54071675514e")),
    (dict(site="paranal", n_nights=60, resolving_power=30000.0, min_nm=1100.0, max_nm=1300.0, n_orders=20),
     ("24e48c9cb4569d0d36918b71", "941f61cb33efdfb405105959", "b468dc1c8c3dd4f6ad1ad388")),
    (dict(SMALL, site="paranal", n_nights=40, airmass_model="astropy_night", target_ra_deg=240.0,
          target_dec_deg=-30.0),
     ("862e1c509205c525ffc9aae7", "2bf9c1d73473ec45cecd20b5", "36b7acc8962e4fd0a09fed03")),
])
def test_keys_at_the_default_start_are_those_of_before(monkeypatch: pytest.MonkeyPatch, changes: dict,
                                                       keys: tuple[str, str, str]) -> None:
    monkeypatch.setattr(C, "__version__", "0.1.0")  # the keys were computed at a pinned version
    cfg = SimulationConfig(**changes)
    assert cfg.first_night_day == 0 and "first_night_day" not in cfg.physics()
    assert (cfg.key(CHECKSUMS), cfg.nights_key(CHECKSUMS), cfg.order_key(1000.0, 1010.0, CHECKSUMS)) == keys
    moved = cfg.replace(first_night_day=200)
    assert moved.physics()["first_night_day"] == 200
    assert moved.key(CHECKSUMS) != keys[0] and moved.nights_key(CHECKSUMS) != keys[1]
    assert SimulationConfig.from_physics(moved.physics()) == moved
    assert SimulationConfig.from_physics(cfg.physics()) == cfg


@pytest.mark.parametrize(("changes", "digest"), [
    (dict(n_nights=40, target_ra_deg=240.0, target_dec_deg=-30.0),
     "d256693d8dd89461ed7658e62b20f0dc3f6a5d5b29a4d54515db97a2998d5879"),
])
def test_target_nights_from_1_january_are_bit_for_bit_those_of_before(changes: dict, digest: str) -> None:
    cfg = _night(**changes)
    assert nights_digest(make_nights(cfg, analytic_inputs(cfg))) == digest


def test_astropy_transit_nights_from_1_january_are_bit_for_bit_those_of_before() -> None:
    cfg = SimulationConfig(**SMALL, airmass_model="astropy", target_dec_deg=30.0, n_nights=20)
    assert nights_digest(make_nights(cfg, analytic_inputs(cfg))) == \
        "f961e88896a89b40bcd9bac75f34040ff9dc78967c3bdfa45d1fa6b715714117"


@pytest.mark.parametrize("bad", [-1, 365, 1000, True, 3.0])
def test_first_night_day_is_a_day_of_the_year(bad: object) -> None:
    with pytest.raises(ConfigError) as e:
        SimulationConfig(first_night_day=bad)  # type: ignore[arg-type]
    assert e.value.field == "first_night_day" and "0" in str(e.value) and "364" in str(e.value)


def test_calendar_days() -> None:
    assert day_of_calendar(1, 1) == 0 and day_of_calendar(12, 31) == 364 and day_of_calendar(3, 1) == 59
    assert calendar_date(0) == "2023-01-01" and calendar_date(208) == "2023-07-28"
    assert calendar_date(365) == "2024-01-01"  # nights beyond the year continue into the next
    with pytest.raises(ValueError, match="29 February"):
        day_of_calendar(2, 29)


def test_the_analytic_model_runs_from_the_shifted_days() -> None:
    base = SimulationConfig(**SMALL, n_nights=60, bc_amplitude_km_s=30.0)
    n0 = make_nights(base, analytic_inputs(base))
    moved = base.replace(first_night_day=340)  # 6 December: the nights run into January and February
    n = make_nights(moved, analytic_inputs(moved))
    np.testing.assert_array_equal(n.day, 340 + np.arange(60))
    np.testing.assert_array_equal(n.month, month_of_day(n.day))
    assert list(np.unique(n.month)) == [1, 2, 12]
    np.testing.assert_array_equal(n.bc_km_s, bc_sine(n.day, 30.0))
    assert not np.array_equal(n.bc_km_s, n0.bc_km_s)
    # the same airmass draws (the seed's stream), at the shifted season's hour-angle drift
    assert n.airmass.shape == n0.airmass.shape and not np.array_equal(n.airmass, n0.airmass)


def test_opposition_day() -> None:
    # the Sun's RA is 12 h at the September equinox (22-23 September: days 264-265) and 18 h at
    # the December solstice (21-22 December: days 354-355)
    assert abs(opposition_day(0.0) - 264.5) <= 1.5
    assert abs(opposition_day(90.0) - 354.5) <= 1.5
    assert abs(opposition_day(270.0) - 171.5) <= 1.5  # June solstice
    assert 220 <= opposition_day(RA22[0]) <= 240  # RA 22 h: mid to late August


def test_season_of_ra_22h_at_paranal_is_july_august() -> None:
    season = target_season(*POS, *RA22, 2.0, 60)
    assert 181 <= season.first_night_day <= 243, season  # the window starts in July or August
    assert season.n_observable == 60 and season.n_nights == 60
    assert season.observable_days_of_year > 200
    # centred nearest the opposition among the windows holding the most observable nights
    centre = season.first_night_day + 29.5
    assert abs(centre - season.opposition_day) <= 0.5
    t0 = time.perf_counter()
    assert target_season(*POS, *RA22, 2.0, 60) is season  # cached
    assert time.perf_counter() - t0 < 1e-3
    # the simulated nights of that window: all observed, at airmass 1-2 and a real BC
    cfg = _night(n_nights=60, target_ra_deg=RA22[0], target_dec_deg=RA22[1],
                 first_night_day=season.first_night_day)
    n = make_nights(cfg, analytic_inputs(cfg))
    np.testing.assert_array_equal(n.day, season.first_night_day + np.arange(60))
    assert np.all(n.airmass >= 1.0) and np.all(n.airmass <= 2.0)
    assert np.all(np.abs(n.bc_km_s) <= 30.5)
    np.testing.assert_array_equal(n.month, month_of_day(n.day))
    assert set(np.unique(n.month)) <= {7, 8, 9, 10}
    np.testing.assert_array_equal(observable_days(cfg, *POS), n.day)
    assert check_observable(cfg, *POS) == 60


def test_off_season_start_is_not_observable_and_says_the_seasons_start() -> None:
    cfg = _night(n_nights=60, target_ra_deg=RA22[0], target_dec_deg=RA22[1])  # from 1 January
    with pytest.raises(NotObservable) as e:
        check_observable(cfg, *POS)
    err = e.value
    assert isinstance(err, ConfigError) and err.field == "first_night_day"
    assert (err.n_observable, err.n_nights, err.first_night_day) == (0, 60, 0)
    assert err.season == target_season(*POS, *RA22, 2.0, 60)
    assert "0 of the 60 nights" in str(err) and calendar_date(err.season.first_night_day) in str(err)
    with pytest.raises(NotObservable):  # the engine's own check at job time is the same
        make_nights(cfg, analytic_inputs(cfg))


def test_a_year_or_more_keeps_1_january() -> None:
    for n in (365, 400):
        assert target_season(*POS, *RA22, 2.0, n).first_night_day == 0


def test_a_target_observable_every_night_is_centred_on_its_opposition() -> None:
    # dec -85 at Paranal: between 19.6 and 29.6 deg of altitude all year, so at most airmass 3
    season = target_season(*POS, 200.0, -85.0, 3.0, 40)
    assert season.observable_days_of_year == 365 and season.n_observable == 40
    assert 95 <= season.opposition_day <= 115  # RA 13 h 20 m: the Sun at RA 1 h 20 m in mid April
    assert abs(season.first_night_day + 19.5 - season.opposition_day) <= 0.5
