"""The ``astropy_night`` nights model (a real target at its best dark hour) and the default's bits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.sim import SimulationConfig, analytic_inputs, make_nights
from engine.sim.config import ConfigError
from engine.sim.setup.nights import NIGHT_GRID_H, check_target_rises, month_of_day, transit_airmass
from tests.engine.sim.nights_digest import nights_digest

SMALL = dict(min_nm=1000.0, max_nm=1010.0, n_orders=1)


@pytest.mark.parametrize(("changes", "digest"), [
    ({}, "8b4fb111fb323cfb78da261b5d422c6a234dd67c772745adae297d7f67467c00"),
    ({"site": "paranal", "n_nights": 100, "seed": 7},
     "6ef0460d6ad3d225edd3051975f675c1bf9c1e8f6ce0366b0e31fff3994a1257"),
    ({"pwv_model": "monthly_median", "bc_amplitude_km_s": 30.0},
     "b2bbe26cc49bb5668b1d79e145a545a918baaa99ae84a8b6cbd6f84a122dbf58"),
])
def test_default_nights_are_bit_for_bit_those_of_before(changes: dict, digest: str) -> None:
    # digests of every array of the nights, computed with the nights code before the
    # astropy_night model existed: the analytic model's nights must not move by one bit
    cfg = SimulationConfig(**SMALL, **changes)
    assert cfg.airmass_model == "transit_spread"
    assert nights_digest(make_nights(cfg, analytic_inputs(cfg))) == digest


def test_best_hour_nights_at_paranal() -> None:
    cfg = SimulationConfig(**SMALL, site="paranal", n_nights=365, airmass_model="astropy_night",
                           target_ra_deg=165.0, target_dec_deg=-30.0)
    inputs = analytic_inputs(cfg)
    n = make_nights(cfg, inputs)
    lat = inputs.true.latitude_deg
    x_transit = transit_airmass(lat, cfg.target_dec_deg)
    assert np.all(n.airmass >= x_transit - 1e-6) and np.all(n.airmass >= 1.0)
    assert np.all(n.airmass <= cfg.max_airmass)
    assert np.all(np.abs(n.bc_km_s) <= 30.5)
    assert 0.5 * np.ptp(n.bc_km_s) > 20.0  # the real yearly swing, not the 10.7 km/s sine
    # RA 11 h culminates near local midnight in early March: observed at transit then ...
    march = (n.day >= 59) & (n.day < 75)
    assert march.sum() == 16
    np.testing.assert_allclose(n.airmass[march], x_transit, rtol=1e-3)
    assert np.all(np.abs(n.hour_angle_h[march]) < 0.5)
    # ... and it is in conjunction with the Sun (RA ~ 11 h in mid September): nights skipped
    skipped = np.setdiff1d(np.arange(cfg.n_nights), n.day)
    assert 30 < skipped.size < 150
    assert np.all((skipped > 180) & (skipped < 330))
    assert np.all(np.abs(n.hour_angle_h) <= NIGHT_GRID_H.max() + 0.1)
    np.testing.assert_array_equal(n.month, month_of_day(n.day))
    for m in range(1, 13):
        sel = n.month == m
        assert np.all(np.isin(n.pwv_mm[sel], inputs.pwv_samples_mm[m - 1]))
    # deterministic, and its PWV draws follow the seed
    again = make_nights(cfg, inputs)
    np.testing.assert_array_equal(again.airmass, n.airmass)
    np.testing.assert_array_equal(again.pwv_mm, n.pwv_mm)


def test_never_rising_target_names_the_declination() -> None:
    cfg = SimulationConfig(**SMALL, site="paranal", n_nights=10, airmass_model="astropy_night",
                           target_ra_deg=165.0, target_dec_deg=80.0)
    inputs = analytic_inputs(cfg)
    lat = inputs.true.latitude_deg
    assert transit_airmass(lat, 80.0) == math.inf  # culminates 14.6 deg below the north horizon
    assert transit_airmass(lat, 50.0) == pytest.approx(1.0 / math.cos(math.radians(lat - 50.0)))
    with pytest.raises(ConfigError) as e:
        make_nights(cfg, inputs)
    assert e.value.field == "target_dec_deg" and "never rises above airmass 2" in str(e.value)
    with pytest.raises(ConfigError):
        check_target_rises(cfg, lat)
    check_target_rises(cfg.replace(target_dec_deg=-30.0), lat)  # culminates at airmass 1.004


def test_target_not_up_at_night_in_the_simulated_season() -> None:
    # RA 18 h is near the Sun in January: at dark times it is near the horizon from Paranal
    cfg = SimulationConfig(**SMALL, site="paranal", n_nights=5, airmass_model="astropy_night",
                           target_ra_deg=275.0, target_dec_deg=-30.0)
    with pytest.raises(ConfigError) as e:
        make_nights(cfg, analytic_inputs(cfg))
    # the start is the fault: the message names the season's start to give instead
    assert e.value.field == "first_night_day" and "0 of the 5 nights from 2023-01-01" in str(e.value)
    assert "instead (the target's season: 5 of 5 nights observable)" in str(e.value)


def test_astropy_night_model_gets_its_own_keys() -> None:
    base = SimulationConfig(**SMALL, airmass_model="astropy", target_dec_deg=30.0)
    night = base.replace(airmass_model="astropy_night")
    assert night.key() != base.key() and night.nights_key() != base.nights_key()
    assert SimulationConfig.from_physics(night.physics()) == night
