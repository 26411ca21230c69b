"""The products' K-band N2O (PSG route) against molecfit's N2O transmission (``shared_data``).

Numbers and their reading: docs/validation_tellurics.md, section 7.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from engine.atmosphere.validation_dry import molecfit_n2o, read_molecfit_observation
from engine.data import DataDir

N2O = "tellurics/molecfit_std_N2O_994-2483nm.fits"


@pytest.fixture(scope="module")
def n2o(atm_data: DataDir, shared_data: Callable[[str], Path]) -> dict[str, Any]:
    return molecfit_n2o(atm_data, shared_data(N2O))


@pytest.mark.shared_data
def test_observation_of_the_reference(shared_data: Callable[[str], Path]) -> None:
    obs = read_molecfit_observation(shared_data(N2O))
    assert obs["airmass"] == pytest.approx(1.48, abs=0.01)  # X-shooter at Paranal
    assert obs["pressure_hpa"] == pytest.approx(743.0, abs=1.0)


@pytest.mark.shared_data
def test_n2o_line_positions_and_band_shapes(n2o: dict[str, Any]) -> None:
    for name, b in n2o["bands"].items():
        assert b["correlation"] > 0.9, name
        assert b["n_lines"] >= 15, name
        # positions: PSG's and molecfit's N2O lines agree to a fraction of a km/s
        assert abs(b["offset_km_s"]) < 0.2 and b["offset_sd_km_s"] < 0.3, name
        # shapes: the products' N2O is PSG's, smoothed to R = 100k: its lines are ~1.7x wider
        # than molecfit's (the reference needs no extra instrument profile: R free at the bound)
        assert 0.5 < b["fwhm_ratio"] < 0.7, name
        assert b["resolving_power"] > 500_000, name


@pytest.mark.shared_data
def test_n2o_depths_at_the_reference_airmass(n2o: dict[str, Any]) -> None:
    # N2O is well mixed: X_ref P_ref / P_site scales the product's zenith depth to the reference
    assert n2o["expected_scale"] == pytest.approx(1.48 * 743.05 / n2o["surface_pressure_hpa"], rel=1e-3)
    b211, b226 = n2o["bands"]["N2O 2.11"], n2o["bands"]["N2O 2.26"]
    assert b211["ew_ratio_matched"] == pytest.approx(1.0, abs=0.1)  # 0.95: the column calibration holds
    # the 2.26 um band of PSG is ~30 % stronger relative to 2.11 than molecfit's (documented finding)
    assert 0.6 < b226["ew_ratio_matched"] < 0.85
    for b in (b211, b226):
        assert 0.75 < b["scale_over_expected"] < 1.0
