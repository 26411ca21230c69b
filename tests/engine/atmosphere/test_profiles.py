"""Layered site atmospheres: hydrostatics, PWV scaling, site differences."""

from __future__ import annotations

import numpy as np
import pytest

from engine.atmosphere.profiles import (
    AMU_KG,
    G0,
    M_AIR_AMU,
    kitt_peak_surface_climatology,
    layer_atmosphere,
    mipas_profile,
    site_profile,
)
from engine.atmosphere.sites import SITES
from engine.atmosphere.synthesis import AtmosphereSpec, site_layers
from engine.data import DataDir


def test_hydrostatic_air_column(atm_data: DataDir) -> None:
    base = mipas_profile(atm_data.raw("lblrtm_continua"), "std")
    prof = site_profile(base, SITES["kitt_peak"], surface_pressure_hpa=795.0)
    layers = layer_atmosphere(prof, pwv_mm=4.0)
    expected = 795.0e2 / (M_AIR_AMU * AMU_KG * G0) * 1e-4  # molecules cm-2, surface g
    # above the site g is smaller by < 1 % (mean mass height ~ 6 km): column slightly larger
    assert layers.air_column_cm2.sum() == pytest.approx(expected * 1.002, rel=3e-3)
    assert np.all(np.diff(layers.p_atm) < 0)
    assert layers.pwv_mm() == pytest.approx(4.0, rel=1e-12)
    # O2 is well mixed at 20.9 %
    assert layers.total_columns()["o2"] / layers.air_column_cm2.sum() == pytest.approx(0.209, rel=1e-3)


def test_maunakea_is_higher_and_drier(atm_data: DataDir) -> None:
    kp = site_layers(atm_data, AtmosphereSpec("kitt_peak", 7))
    mk = site_layers(atm_data, AtmosphereSpec("maunakea", 7))
    ratio = mk.air_column_cm2.sum() / kp.air_column_cm2.sum()
    # surface pressures ~ 615 vs ~ 795 hPa
    assert 0.70 < ratio < 0.84
    assert mk.p_atm[0] < kp.p_atm[0]
    # dry columns scale with the air column; line widths (pressure) are narrower
    assert mk.total_columns()["co2"] / kp.total_columns()["co2"] == pytest.approx(ratio, rel=0.02)


def test_kitt_peak_monthly_surface_state(atm_data: DataDir) -> None:
    clim = kitt_peak_surface_climatology(atm_data.raw("kpno_pwv"))
    assert set(clim) == set(range(1, 13))
    p = np.array([clim[m][0] for m in range(1, 13)])
    t = np.array([clim[m][1] for m in range(1, 13)])
    assert np.all((p > 780) & (p < 805))  # 2096 m
    assert t[6] - t[0] > 8.0  # July warmer than January by > 8 K
    jan = site_layers(atm_data, AtmosphereSpec("kitt_peak", 1))
    jul = site_layers(atm_data, AtmosphereSpec("kitt_peak", 7))
    assert jul.t_k[0] > jan.t_k[0] + 5.0
