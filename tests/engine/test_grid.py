"""The anchored ln-lambda grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from engine.constants import C_KM_S
from engine.grid import NATIVE_STEP, GridError, LogGrid


def test_velocity_step_is_c_times_step() -> None:
    g = LogGrid.covering(500.0, 501.0)
    assert g.velocity_step_km_s == pytest.approx(C_KM_S * NATIVE_STEP)
    dv = np.diff(g.ln_wavelength()) * C_KM_S
    np.testing.assert_allclose(dv, g.velocity_step_km_s, rtol=1e-6)


@given(st.floats(300.0, 2400.0), st.floats(0.01, 50.0))
def test_covering_contains_the_range(lo: float, width: float) -> None:
    g = LogGrid.covering(lo, lo + width)
    assert g.min_nm <= lo and g.max_nm >= lo + width
    assert g.min_nm > lo * math.exp(-2 * g.step)  # tight: at most one extra sample each side


def test_sub_grids_share_samples_exactly() -> None:
    full = LogGrid.covering(1000.0, 1100.0)
    part = full.sub(1050.0, 1060.0)
    sl = full.slice_of(part)
    np.testing.assert_array_equal(full.wavelength_nm()[sl], part.wavelength_nm())


def test_errors_carry_values() -> None:
    with pytest.raises(GridError) as err:
        LogGrid.covering(600.0, 500.0)
    assert err.value.values == {"min_nm": 600.0, "max_nm": 500.0}
    with pytest.raises(GridError, match="outside"):
        LogGrid.covering(500.0, 501.0).sub(700.0, 701.0)
