"""LBLRTM continua: bands where they belong, magnitudes of the right order."""

from __future__ import annotations

import numpy as np

from engine.atmosphere.continua import continuum_optical_depth, load_continua
from engine.atmosphere.synthesis import AtmosphereSpec, site_layers
from engine.data import DataDir


def test_continua_bands(atm_data: DataDir) -> None:
    tables = load_continua(atm_data.raw("lblrtm_continua"))
    layers = site_layers(atm_data, AtmosphereSpec("kitt_peak", 7, pwv_ref_mm=5.0))
    wl = np.array([450.0, 602.0, 762.0, 1000.0, 1268.0, 1550.0, 2150.0])
    tau = continuum_optical_depth(tables, layers, wl)
    o3_du = layers.total_columns()["o3"] / 2.6867e16
    # Chappuis peak cross section ~ 5e-21 cm2 near 600 nm
    assert 0.8 < tau["o3"][1] / (o3_du * 2.6867e16 * 5.0e-21) < 1.2
    assert tau["o3"][5] == 0.0 and tau["o3"][6] == 0.0
    # O2 collision-induced: A band and 1.27 um present, none at 1.55 um
    assert tau["o2"][2] > 1e-3 and tau["o2"][4] > 1e-2 and tau["o2"][5] == 0.0
    # water continuum: stronger in the 2.1 um window than at 1 um, positive everywhere it is defined
    assert tau["h2o"][6] > tau["h2o"][3] > 0.0
    wetter = site_layers(atm_data, AtmosphereSpec("kitt_peak", 7, pwv_ref_mm=10.0))
    tau2 = continuum_optical_depth(tables, wetter, wl)
    # foreign part is linear in water, self part quadratic: ratio between 2 and 4
    assert np.all((tau2["h2o"][3:] / tau["h2o"][3:] > 2.0) & (tau2["h2o"][3:] / tau["h2o"][3:] < 4.0))
