"""Water band strengths against the Kitt Peak MODTRAN model of the pwv_kpno source."""

from __future__ import annotations

import pytest

from engine.atmosphere.validation import modtran_equivalent_widths
from engine.data import DataDir


@pytest.mark.slow
def test_water_band_strengths_vs_modtran(atm_data: DataDir) -> None:
    """Zenith equivalent widths of five water bands (640-1170 nm) at 5 mm PWV.

    Measured ratios this engine / MODTRAN: 1.025, 0.961, 0.936, 0.913, 0.973
    (HITRAN2020/2016 lines over the Kitt Peak layers vs MODTRAN's line list and model).
    """
    ratios = {band: ours / modtran for band, (ours, modtran) in modtran_equivalent_widths(atm_data).items()}
    for band, r in ratios.items():
        assert r == pytest.approx(1.0, abs=0.15), band
    assert sum(ratios.values()) / len(ratios) == pytest.approx(1.0, abs=0.08)
