"""A never-built site's telluric tiles are built on demand by the same line-by-line code."""

from __future__ import annotations

import numpy as np
import pytest

from engine.atmosphere import load_telluric_state
from engine.atmosphere.pwv_sources import read_kitt_peak_pwv
from engine.atmosphere.sites import SITES, custom_site, get_site
from engine.atmosphere.windows import TILE_NM, is_windowed, tiles, window_product, window_products
from engine.data import DataDir, build_products, product_status
from engine.data.products import ProductError

from .conftest import SLICE_NM


def test_tiles_are_fixed_and_only_new_sites_use_them() -> None:
    assert TILE_NM == 100.0
    assert tiles(1183.0, 1186.0) == [(1100.0, 1200.0)]
    assert tiles(2000.8, 2396.6) == [(2000.0, 2100.0), (2100.0, 2200.0), (2200.0, 2300.0), (2300.0, 2400.0)]
    assert tiles(1100.0, 1200.0) == [(1100.0, 1200.0)]  # a range ending on an edge takes no tile beyond it
    assert tiles(1200.0, 1200.0) == [(1200.0, 1300.0)]
    with pytest.raises(ValueError, match="min_nm <= max_nm"):
        tiles(1300.0, 1200.0)
    with pytest.raises(ValueError, match="not a tile"):
        window_product("la_silla", 7, 1180.0, 1190.0)
    assert len(window_products("la_silla", 1995.2, 2410.7)) == 12 * 6  # 1900-2500 nm, 12 months
    assert not is_windowed("kitt_peak") and not is_windowed("maunakea")
    assert all(is_windowed(s) for s in SITES if s not in ("kitt_peak", "maunakea"))


def test_window_products_are_content_addressed() -> None:
    a = window_product("la_silla", 7, 1100.0, 1200.0)
    assert a.id == "tellurics/la_silla/07/1100-1200nm" and "gdas_profiles" in a.sources
    assert a.key() == window_product("la_silla", 7, 1100.0, 1200.0).key()
    assert a.key() != window_product("la_silla", 8, 1100.0, 1200.0).key()
    assert a.key() != window_product("la_silla", 7, 1200.0, 1300.0).key()
    assert a.key() != window_product("paranal", 7, 1100.0, 1200.0).key()
    c1 = window_product(custom_site(19.82, -155.47, 4205.0, [2.0] * 12, "tro").id, 7, 1100.0, 1200.0)
    c2 = window_product(custom_site(19.82, -155.47, 4205.0, [2.0] * 11 + [2.1], "tro").id, 7, 1100.0, 1200.0)
    assert c1.key() != c2.key() and c1.id.startswith("tellurics/custom-")


def test_a_never_built_site_is_built_on_demand_like_the_built_ones(built_slices: DataDir) -> None:
    """A custom site at Maunakea's position, altitude and profile, with July's reference PWV of
    the Maunakea product, gives Maunakea's July optical depths: the same code, a tile of it."""
    by_month, _ = read_kitt_peak_pwv(built_slices.raw("kpno_pwv"))
    july = round(float(np.median(by_month[7])), 3)  # the Maunakea products' reference PWV
    mk = SITES["maunakea"]
    site = custom_site(mk.latitude_deg, mk.longitude_deg, mk.altitude_m, [july] * 12, mk.profile)
    (tile,) = tiles(*SLICE_NM)
    product = window_product(site.id, 7, *tile)
    with pytest.raises(ProductError, match="built when a simulation first needs it"):
        load_telluric_state(built_slices, site.id, 7, min_nm=SLICE_NM[0], max_nm=SLICE_NM[1])
    with pytest.raises(ValueError, match="give min_nm and max_nm"):
        load_telluric_state(built_slices, site.id, 7)
    seen: list[tuple[str, float]] = []
    build_products([product], built_slices, progress=lambda pid, f, m: seen.append((pid, f)))
    assert product_status(product, built_slices)["state"] == "built"
    assert seen and seen[-1] == (product.id, 1.0)
    new = load_telluric_state(built_slices, site.id, 7, min_nm=SLICE_NM[0], max_nm=SLICE_NM[1])
    ref = load_telluric_state(built_slices, "maunakea", 7, min_nm=SLICE_NM[0], max_nm=SLICE_NM[1])
    assert new.pwv_ref_mm == ref.pwv_ref_mm == july
    assert new.grid == ref.grid
    for sp in ("h2o", "o2", "co2"):
        a, b = np.asarray(new.tau[sp]), np.asarray(ref.tau[sp])
        assert b.max() > 0
        # the tile reaches lines 30 cm-1 beyond 1100-1200 nm, the slice beyond 1180-1186 nm:
        # far wings of lines between the two only (measured: 2e-7 of the peak for H2O, 8e-7 for CO2)
        assert np.max(np.abs(a - b)) <= 5e-6 * b.max(), sp
    # a repeat builds nothing: cached by its content address
    assert build_products([product], built_slices) == []


def test_prepare_builds_only_the_tiles_of_the_orders_asked_for(built_slices: DataDir) -> None:
    from engine.sim import SimulationConfig
    from engine.sim.inputs.products import data_checksums, prepare_inputs

    site = custom_site(-31.27, 149.06, 1149.0, [3.0 + 0.1 * m for m in range(12)], "std").id
    # a coverage over two tiles; the orders asked for lie in the first
    cfg = SimulationConfig(mismatch_site=site, min_nm=1181.0, max_nm=1210.0, n_orders=2)
    slug = get_site(site).slug
    assert {k for k in data_checksums(cfg, built_slices) if k.startswith("tellurics/custom-")} == {
        f"tellurics/{slug}/{m:02d}/{t}" for m in range(1, 13) for t in ("1100-1200nm", "1200-1300nm")}
    before = data_checksums(cfg, built_slices)
    seen: list[tuple[str, float, str]] = []
    built = prepare_inputs(cfg, built_slices, progress=lambda *a: seen.append(a), jobs=1,
                           min_nm=1181.0, max_nm=1185.0)
    assert len(built) == 12 and all(b.endswith("/1100-1200nm") for b in built)
    assert {s for s, _, _ in seen} == {"site-products"} and seen[-1][1] == 1.0
    assert data_checksums(cfg, built_slices) == before  # the key does not move when they are built
    assert prepare_inputs(cfg, built_slices, jobs=1, min_nm=1181.0, max_nm=1185.0) == []  # cached
    with pytest.raises(ProductError, match="1200-1300nm"):  # the second tile: not built, not read so far
        load_telluric_state(built_slices, site, 1, min_nm=1190.0, max_nm=1205.0)
    # a range across the tile edge joins both tiles on the native grid, each sample from the first tile
    build_products([window_product(site, 1, 1200.0, 1300.0)], built_slices)
    joined = load_telluric_state(built_slices, site, 1, min_nm=1190.0, max_nm=1205.0)
    first = load_telluric_state(built_slices, site, 1, min_nm=1190.0, max_nm=1199.9)
    second = load_telluric_state(built_slices, site, 1, min_nm=1200.1, max_nm=1205.0)
    sl1, sl2 = joined.grid.slice_of(first.grid), joined.grid.slice_of(second.grid)
    assert np.array_equal(joined.tau["h2o"][sl1], first.tau["h2o"])
    assert np.array_equal(joined.tau["h2o"][sl2], second.tau["h2o"])
    assert joined.grid.n == first.grid.n + second.grid.n + (sl2.start - sl1.stop)
    for m in (1, 7, 12):
        st = load_telluric_state(built_slices, site, m, min_nm=1181.0, max_nm=1185.0)
        assert st.pwv_ref_mm == pytest.approx(3.0 + 0.1 * (m - 1)) and np.asarray(st.tau["h2o"]).max() > 0


def test_a_simulation_between_two_never_built_sites(built_slices: DataDir,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Both sites built on demand, read through load_inputs, simulated; the star is a stand-in."""
    import engine.stars
    from engine.grid import LogGrid
    from engine.sim import SimulationConfig, load_inputs, run_simulation
    from engine.sim.inputs.analytic import gaussian_line_optical_depth
    from engine.stars.spectrum import StellarSpectrum

    def star(data: DataDir, preset: object, *, min_nm: float, max_nm: float) -> StellarSpectrum:
        g = LogGrid.covering(min_nm, max_nm)
        flux = np.exp(-gaussian_line_optical_depth(g, [1182.0, 1183.5, 1184.2], [0.5, 0.4, 0.6], 4.0))
        return StellarSpectrum(g, flux, preset, {})  # type: ignore[arg-type]

    monkeypatch.setattr(engine.stars, "load_star", star)
    true = custom_site(-31.27, 149.06, 1149.0, [3.0 + 0.1 * m for m in range(12)], "std").id
    mism = custom_site(19.82, -155.47, 4205.0, [1.0 + 0.05 * m for m in range(12)], "tro").id
    from engine.sim.inputs.products import prepare_inputs

    cfg = SimulationConfig(site=true, mismatch_site=mism, min_nm=1181.0, max_nm=1185.0, n_orders=1,
                           n_nights=12, resolving_power=60_000.0)
    prepare_inputs(cfg, built_slices, jobs=1)
    inputs = load_inputs(cfg, built_slices)
    assert inputs.true.site == true and inputs.mismatch.site == mism
    assert inputs.true.pwv_ref_mm == pytest.approx([3.0 + 0.1 * m for m in range(12)])
    assert inputs.mismatch_pwv_samples_mm is not None  # a mismatched site other than Maunakea draws its own
    own = [float(v[0]) for v in inputs.mismatch_pwv_samples_mm]
    assert own == pytest.approx([1.0 + 0.05 * m for m in range(12)])
    res = run_simulation(cfg, inputs)
    assert all(np.isfinite(res.rv_m_s[m]).all() for m in cfg.methods)
    assert np.std(res.rv_m_s["ccf_no_correction"]) > 0


def test_a_sites_months_share_one_psg_calibration(built_slices: DataDir,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import engine.atmosphere.synthesis as syn
    from engine.data.store import read_json

    calls: list[int] = []
    real = syn.psg_calibration

    def counting(*a: object, **k: object) -> dict[str, float]:
        calls.append(1)
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(syn, "psg_calibration", counting)
    monkeypatch.setattr(syn, "_PSG_MEMO", {})
    site = custom_site(-24.0, -70.0, 2600.0, [2.0 + 0.2 * m for m in range(12)], "std").id
    prods = [window_product(site, m, 2000.0, 2100.0) for m in (1, 2)]
    build_products(prods, built_slices)
    assert len(calls) == 1  # the months differ only in water: one calibration
    scales = [read_json(built_slices.product(p.relpath + ".json"))["meta"]["psg_column_scale"] for p in prods]
    assert scales[0] == scales[1] and set(scales[0]) == {"co2", "ch4", "n2o"}


def test_gdas_sites_keep_the_climatologys_surface_state(atm_data: DataDir) -> None:
    """The GDAS surface state is recorded, not applied (docs/atmosphere.md, "Surface state"):
    La Silla's surface is the climatology's at its altitude, the same in January and July."""
    from engine.atmosphere.synthesis import AtmosphereSpec, site_layers

    jan, jul = (site_layers(atm_data, AtmosphereSpec("la_silla", m, pwv_ref_mm=4.0)).edges_hpa[0]
                for m in (1, 7))
    assert jan == jul and 740.0 < jan < 800.0
    # the custom and published sites keep the climatology's surface at their altitude
    mk = site_layers(atm_data, AtmosphereSpec("maunakea", 7, pwv_ref_mm=2.0))
    assert 590.0 < mk.edges_hpa[0] < 630.0
