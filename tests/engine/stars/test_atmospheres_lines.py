"""MARCS grid interpolation and linemake parsing on the real pinned sources."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.stars.linemake import read_linemake, species_name
from engine.stars.marcs import MarcsGrid, MarcsGridError, interpolate_model
from engine.stars.products import LINEMAKE_DIR, MARCS_DIR


@pytest.fixture(scope="module")
def marcs(real_data_dir) -> MarcsGrid:  # type: ignore[no-untyped-def]
    from engine.data import SOURCES, ensure_source

    try:
        path = ensure_source(SOURCES["marcs_atmospheres"], real_data_dir)
    except Exception as exc:  # offline without the cache
        pytest.skip(f"MARCS source unavailable: {exc}")
    return MarcsGrid(path / MARCS_DIR)


def test_interpolation_reproduces_grid_points_and_brackets(marcs: MarcsGrid) -> None:
    at = interpolate_model(marcs, 3500.0, 4.5, 0.0)
    (row, w), = marcs.bracket(3500.0, 4.5, 0.0)
    assert w == 1.0
    node = marcs.read(row)
    assert np.allclose(at.temp_k, node.temp_k) and np.allclose(at.pe, node.pe)
    lo = interpolate_model(marcs, 3500.0, 5.0, -0.25)
    hi = interpolate_model(marcs, 3600.0, 5.0, -0.25)
    mid = interpolate_model(marcs, 3550.0, 5.0, -0.25)
    assert np.allclose(mid.temp_k, 0.5 * (lo.temp_k + hi.temp_k))
    assert np.allclose(np.log10(mid.pg), 0.5 * (np.log10(lo.pg) + np.log10(hi.pg)))
    # physical: hotter model is hotter at every depth; T rises inward; pressures positive
    assert np.all(hi.temp_k > lo.temp_k)
    m2 = interpolate_model(marcs, 3563.0, 4.8, -0.38)
    assert np.all(np.diff(m2.temp_k) > 0) and np.all(m2.xne > 0) and np.all(m2.xna > m2.xne)
    assert len(m2.sources) == 8
    # T(tau_R = 1) close to Teff (grey-atmosphere expectation ~ 1.0-1.1 Teff)
    k1 = int(np.argmin(np.abs(m2.lg_tau_ross)))
    assert 0.95 * 3563 < m2.temp_k[k1] < 1.15 * 3563


def test_outside_grid_is_explained(marcs: MarcsGrid) -> None:
    with pytest.raises(MarcsGridError, match="outside the MARCS grid") as info:
        interpolate_model(marcs, 1500.0, 4.5, 0.0)
    assert info.value.teff == 1500.0


def test_species_codes() -> None:
    assert species_name(26.1) == ("Fe 2", 0.0)
    assert species_name(1.0) == (None, 0.0)  # hydrogen dropped
    name, scale = species_name(822.01646)
    assert name == "TiO 1" and scale == pytest.approx(math.log10(0.0825 * 0.99757))
    assert species_name(10108.0) == ("H2O 1", 0.0)
    name, scale = species_name(608.01316)
    assert name == "CO 1" and scale == pytest.approx(math.log10(0.0107 * 0.99757))
    assert species_name(101.0)[0] is None  # H2 dropped


def test_linemake_real_lists(source_data_dir) -> None:  # type: ignore[no-untyped-def]
    data = source_data_dir("linemake_lists")
    folder = data.raw("linemake_lists") / LINEMAKE_DIR
    lines = read_linemake(folder, ("moogatom.gz", "moogco.gz"), min_nm=2290.0, max_nm=2300.0)
    assert len(lines) > 100
    assert np.all(np.diff(lines.wl_vac_nm) >= 0)
    assert np.all((lines.wl_vac_nm >= 2290) & (lines.wl_vac_nm <= 2300))
    assert "CO 1" in set(lines.species.tolist())
    assert not any(s.startswith("H ") for s in lines.species.tolist())
    # the CO 2-0 band head: many strong CO lines just redward of 2293.5 nm (vacuum)
    co = (lines.species == "CO 1") & (lines.loggf > -5)
    assert np.any((lines.wl_vac_nm[co] > 2293.4) & (lines.wl_vac_nm[co] < 2294.5))
    with pytest.raises(ValueError, match="tio_mode"):
        read_linemake(folder, ("moogco.gz",), tio_mode="bogus")
