"""Controls: without tellurics every method returns the injected shift; the perfect
forward model returns it with tellurics too; execution knobs never change results."""

from __future__ import annotations

import numpy as np
import pytest

from engine.sim import METHODS, SimulationConfig, analytic_inputs, run_simulation

MM_S = 1e-3  # m/s

BASE = dict(min_nm=1000.0, max_nm=1016.0, n_orders=2, n_nights=40)


@pytest.mark.parametrize("v_inj", [-10.0, -3.7, 0.0, 0.42, 10.0])
def test_no_tellurics_every_method_returns_injected(v_inj: float) -> None:
    cfg = SimulationConfig(**BASE, include_tellurics=False, injected_rv_m_s=v_inj)
    res = run_simulation(cfg, analytic_inputs(cfg, star_lines_per_nm=3.0))
    assert res.methods == METHODS
    for m in METHODS:
        err = res.rv_m_s[m]
        assert err.shape == (40, 2)
        assert np.all(np.isfinite(err)), m
        assert np.max(np.abs(err)) < MM_S, (m, np.max(np.abs(err)))


def test_perfect_forward_model_with_tellurics_and_30_km_s_bc() -> None:
    cfg = SimulationConfig(**BASE, bc_amplitude_km_s=30.0, injected_rv_m_s=3.0,
                           methods=("ccf_no_correction", "ccf_division", "forward_model"))
    res = run_simulation(cfg, analytic_inputs(cfg, star_lines_per_nm=3.0, telluric_lines_per_nm=1.0))
    fm = res.rv_m_s["forward_model"]
    assert np.sqrt(np.mean(fm**2)) < MM_S
    assert np.max(np.abs(fm)) < MM_S
    # the tellurics are real: uncorrected CCF errors are far above the control
    assert np.nanmax(res.rms_m_s("ccf_no_correction")) > 1000 * np.max(np.abs(fm))
    assert res.extras["max_telluric_depth"].max() > 0.3


def test_microtelluric_freezing_and_fit_option() -> None:
    lines = {"h2o": ([1005.0, 1009.0], [0.5, 0.3]), "o2": ([1003.0], [0.002])}  # o2 is micro-telluric
    kw = dict(**BASE, methods=("forward_model", "forward_model_mismatch"))
    cfg = SimulationConfig(**kw)
    res = run_simulation(cfg, analytic_inputs(cfg, star_lines_per_nm=3.0, telluric_lines=lines))
    species = list(cfg.species)
    fitted = res.extras["fitted__forward_model"]
    assert fitted[0, species.index("h2o")] and not fitted[0, species.index("o2")]
    assert res.extras["species_max_depth"][0, species.index("o2")] < cfg.microtelluric_depth
    assert np.max(np.abs(res.rv_m_s["forward_model"])) < MM_S
    cfg2 = cfg.replace(fit_microtellurics=True)
    res2 = run_simulation(cfg2, analytic_inputs(cfg2, star_lines_per_nm=3.0, telluric_lines=lines))
    assert res2.extras["fitted__forward_model"][0, species.index("o2")]
    assert np.max(np.abs(res2.rv_m_s["forward_model"])) < MM_S


def test_workers_and_chunking_do_not_change_results() -> None:
    cfg = SimulationConfig(**BASE)
    inputs = analytic_inputs(cfg, star_lines_per_nm=3.0, telluric_lines_per_nm=0.5)
    a = run_simulation(cfg, inputs, workers=1)
    b = run_simulation(cfg, inputs, workers=2)
    assert a.key == b.key
    for m in METHODS:
        np.testing.assert_array_equal(a.rv_m_s[m], b.rv_m_s[m])


def test_progress_reports_stages() -> None:
    cfg = SimulationConfig(**{**BASE, "n_nights": 5}, methods=("ccf_no_correction",))
    seen: list[tuple[str, float]] = []
    run_simulation(cfg, analytic_inputs(cfg), progress=lambda s, f, m: seen.append((s, f)))
    stages = [s for s, _ in seen]
    assert stages[0] == "nights" and stages[-1] == "assemble"
    fr = [f for s, f in seen if s == "orders"]
    assert fr[0] == 0.0 and fr[-1] == 1.0 and fr == sorted(fr)


def test_photon_noise_scatter_matches_the_photon_limit() -> None:
    """Monte Carlo: with photon noise of continuum SNR 100 per pixel and no tellurics, the
    forward model's nightly scatter is the Butler/Bouchy photon limit (its estimator is
    least squares on sqrt(F)/SNR noise: near-optimal for lines of modest depth)."""
    cfg = SimulationConfig(min_nm=1000.0, max_nm=1008.0, n_orders=1, n_nights=300, include_tellurics=False,
                           photon_noise_snr=100.0, methods=("ccf_no_correction", "forward_model"))
    res = run_simulation(cfg, analytic_inputs(cfg, star_lines_per_nm=4.0, star_depth_max=0.3))
    expected = res.photon_sigma_m_s(100.0)[0]
    scatter = np.std(res.rv_m_s["forward_model"][:, 0])
    assert scatter == pytest.approx(expected, rel=0.15)  # 300 nights: std known to 4%
    assert abs(np.mean(res.rv_m_s["forward_model"])) < 4 * expected / np.sqrt(300)  # unbiased
    assert np.std(res.rv_m_s["ccf_no_correction"][:, 0]) > 0.9 * expected  # no method beats the limit
    again = run_simulation(cfg, analytic_inputs(cfg, star_lines_per_nm=4.0, star_depth_max=0.3))
    np.testing.assert_array_equal(again.rv_m_s["forward_model"], res.rv_m_s["forward_model"])  # seeded


def test_saturated_band_stays_finite() -> None:
    """A black telluric line (tau = 2000: the transmission underflows to 0) breaks nothing."""
    cfg = SimulationConfig(**BASE)
    lines = {"h2o": ([1002.0, 1010.0], [2000.0, 5.0])}
    inputs = analytic_inputs(cfg, star_lines_per_nm=3.0, telluric_lines=lines)
    res = run_simulation(cfg, inputs)
    assert res.extras["max_telluric_depth"][0] > 0.95  # black core, softened by the LSF
    for m in METHODS:
        assert np.all(np.isfinite(res.rv_m_s[m])), m
    assert np.max(np.abs(res.rv_m_s["forward_model"])) < MM_S


def test_fit_problems_are_summarised_as_warnings() -> None:
    cfg = SimulationConfig(**BASE, fm_max_iter=1, methods=("ccf_division_mismatch", "forward_model_mismatch"))
    res = run_simulation(cfg, analytic_inputs(cfg, star_lines_per_nm=3.0, telluric_lines_per_nm=1.0))
    (w,) = res.warnings
    assert w.startswith("forward_model_mismatch: Gauss-Newton not converged after fm_max_iter=1")
    assert "in 2 orders (0, 1)" in w
    assert np.all(np.isfinite(res.rv_m_s["forward_model_mismatch"]))  # last iterate kept


def test_results_are_reproducible_including_provenance() -> None:
    cfg = SimulationConfig(**{**BASE, "n_nights": 6}, methods=("ccf_no_correction",))
    inputs = analytic_inputs(cfg)
    a, b = run_simulation(cfg, inputs), run_simulation(cfg, inputs, workers=2)
    assert a.provenance == b.provenance and a.warnings == b.warnings
    assert a.provenance["engine_version"] and a.provenance["data"] == dict(inputs.checksums)
