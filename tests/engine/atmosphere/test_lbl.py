"""The Fourier line-by-line synthesis against a dense Voigt (wofz) oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import voigt_profile

from engine.atmosphere.hitran import LineList, PartitionFunction
from engine.atmosphere.lbl import LBLOptions, line_optical_depth, lorentz_kernel_ft
from engine.atmosphere.profiles import Layers
from engine.atmosphere.voigt import doppler_sigma_ln, voigt
from engine.grid import LogGrid


def _flat_pf() -> PartitionFunction:
    t = np.array([60.0, 3010.0])
    return PartitionFunction({(1, 1): (t, np.array([100.0, 100.0]))})


def _lines(nu: list[float], sw: float = 1e-21) -> LineList:
    n = len(nu)
    return LineList(
        mol=np.ones(n, dtype=np.int64),
        iso=np.ones(n, dtype=np.int64),
        nu=np.array(nu),
        sw=np.full(n, sw),
        gamma_air=np.linspace(0.03, 0.1, n),
        gamma_self=np.full(n, 0.4),
        elower=np.zeros(n),
        n_air=np.full(n, 0.7),
        delta_air=np.full(n, -0.01),
    )


def _layers() -> Layers:
    p = np.array([0.75, 0.3, 0.02])
    t = np.array([285.0, 240.0, 215.0])
    air = np.array([5e24, 4e24, 1e24])
    cols = {"h2o": np.array([1e22, 1e21, 1e18])}
    return Layers(p, t, air, cols, np.array([780.0, 500.0, 100.0, 1.0]))


def _direct(lines: LineList, layers: Layers, grid: LogGrid, cut: float, pedestal: bool) -> np.ndarray:
    """Dense oracle: sum of Voigt profiles (scipy wofz) in wavenumber, wings cut at ``cut``."""
    nu = 1e7 / grid.wavelength_nm()
    out = np.zeros(grid.n)
    c2 = 1.4387768775039338
    for k in range(layers.n):
        t, p = layers.t_k[k], layers.p_atm[k]
        ps = p * layers.vmr("h2o")[k]
        stim = -np.expm1(-c2 * lines.nu / t) / -np.expm1(-c2 * lines.nu / 296.0)
        s = lines.sw * stim * layers.columns_cm2["h2o"][k]
        g = (296.0 / t) ** lines.n_air * (lines.gamma_air * (p - ps) + lines.gamma_self * ps)
        nuk = lines.nu + lines.delta_air * p
        sig = doppler_sigma_ln(t, 18.010565) * nuk
        for j in range(len(lines)):
            d = nu - nuk[j]
            m = np.abs(d) < cut
            ped = voigt(cut, sig[j], g[j]) if pedestal else 0.0
            out[m] += s[j] * (voigt(d[m], sig[j], g[j]) - ped)
    return out


def test_voigt_matches_scipy_and_limits() -> None:
    x = np.linspace(-5, 5, 101)
    np.testing.assert_allclose(voigt(x, 0.7, 0.3), voigt_profile(x, 0.7, 0.3), rtol=1e-10)
    gauss = np.exp(-0.5 * (x / 0.7) ** 2) / (0.7 * math.sqrt(2 * math.pi))
    np.testing.assert_allclose(voigt(x, 0.7, 1e-9), gauss, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(("cut", "pedestal"), [(3.0, False), (3.0, True), (0.6, False)])
def test_fourier_synthesis_matches_dense_voigt(cut: float, pedestal: bool) -> None:
    grid = LogGrid.covering(1180.0, 1181.5)
    nu_c = 1e7 / 1180.7
    lines = _lines([nu_c - 0.2, nu_c, nu_c + 0.013, nu_c + 0.35])
    layers = _layers()
    opts = LBLOptions(cut_cm=cut, pedestal=pedestal, tau_min=0.0)
    tau = line_optical_depth(lines, layers, "h2o", _flat_pf(), grid, opts)
    ref = _direct(lines, layers, grid, cut, pedestal)
    assert ref.max() > 0.5
    # 3e-3: linear interpolation between ln(gamma) planes (dlog_gamma=0.1) and the cut on the grid
    assert np.max(np.abs(tau - ref)) < 3e-3 * ref.max()
    # the centroid of the strongest feature agrees to well below a sample (0.3 km/s)
    i = int(np.argmax(ref))
    w = slice(i - 5, i + 6)
    x = np.arange(grid.n)[w]
    assert abs((tau[w] * x).sum() / tau[w].sum() - (ref[w] * x).sum() / ref[w].sum()) < 0.01


def test_lorentz_kernel_is_normalised_and_cut() -> None:
    n, gamma, cut = 4096, 3.0, 200.0
    k = np.fft.irfft(lorentz_kernel_ft(gamma, cut, n, pedestal=False), n)
    d = np.minimum(np.arange(n), n - np.arange(n))
    lor = gamma / (np.pi * (d**2 + gamma**2))
    inside = d < cut
    # area of the truncated Lorentzian: (2/pi) atan(cut/gamma), computed discretely
    assert k.sum() == pytest.approx(lor[inside].sum(), rel=1e-3)
    assert np.max(np.abs(k[~inside])) < 1e-6 * lor[0]
    np.testing.assert_allclose(k[inside][d[inside] > 10], lor[inside][d[inside] > 10], rtol=1e-3)


def test_tau_min_drops_only_weak_lines() -> None:
    grid = LogGrid.covering(1180.0, 1181.5)
    nu_c = 1e7 / 1180.7
    strong = _lines([nu_c], sw=1e-21)
    both = LineList.concatenate([strong, _lines([nu_c + 0.3], sw=1e-30)])
    opts = LBLOptions(cut_cm=3.0, tau_min=1e-6)
    a = line_optical_depth(strong, _layers(), "h2o", _flat_pf(), grid, opts)
    b = line_optical_depth(both, _layers(), "h2o", _flat_pf(), grid, opts)
    np.testing.assert_array_equal(a, b)
