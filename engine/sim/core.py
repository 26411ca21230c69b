"""The unit of work: one order x all nights, every method (pure, picklable).

:func:`run_order` takes an :class:`OrderTask` (plain arrays and numbers, no file
handles) and returns an :class:`OrderResult`; :func:`engine.sim.run_simulation`
maps it over orders with a process pool, and a Dask cluster could map the same
function over the same tasks.

Frames.  The detector (pixel grid) is fixed in the observatory frame, where the
telluric templates are at rest.  On night ``n`` the star appears shifted by the
rapidity ``artanh(v_inj/c) + artanh(BC_n/c)`` (relativistic velocity addition); the
barycentric correction subtracts ``artanh(BC_n/c)`` from every measured shift.  The
relative star-telluric shift is ``BC_n`` exactly as in METHOD.md (telluric shifted by
``-BC`` in the star's frame); only the pixel phase differs, which every method here
handles without bias (continuous templates).  See docs/method.md.

Observation.  ``F_n = K [ S(x - delta_n) T_n(x) ]`` with ``T_n = exp(-sum_s a_ns tau_s)``,
``a_ns = X_n`` (dry species) and ``X_n PWV_n / PWV_ref`` (water).

CCF methods.  The (divided) observed order ``o`` is correlated with the shifted
template ``t(delta) = K S(x - delta)`` through the Pearson coefficient

    C(delta) = <o - o_mean, t(delta) - t_mean> / (|o - o_mean| |t(delta) - t_mean|),

a continuous function of ``delta`` (B-spline shift, C^(k-1)).  By Cauchy-Schwarz its
maximum is exactly at the true shift whenever ``o`` is an affine copy of a template,
so the peak finder is unbiased by construction.  ``t`` is linear in the spline
coefficients, so ``t(delta) = sum_m w_m(phi) U_(J+m)`` with ``U_j = K c(x - j)``
precomputed for integer ``j``; the nightly correlations ``P = O U'^T`` and the Gram
matrix ``G = U' U'^T`` make ``C`` and ``dC/ddelta`` cheap.  The peak: the best integer
shift, then bisection of ``dC/ddelta = 0`` on the bracketing two samples to 1e-14
samples.

Forward model.  ``M(delta, alpha) = K [ S(x - delta) exp(-sum_s f_s(alpha_s) a_ns tau_s) ]``
with ``f_s = alpha_s`` for fitted species and 1 for frozen micro-telluric species;
Gauss-Newton with the analytic Jacobian (``dM/ddelta`` from the spline derivative,
``dM/dalpha_s = -K[S T a_s tau_s]``), all nights at once, converged nights dropped.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from engine.constants import C_M_S
from engine.sim.orders import OrderGeometry, lsf_matrix, shift_taps, shift_weights

__all__ = ["N_DEPTH_BINS", "OrderResult", "OrderTask", "ccf_shift", "photon_sigma_snr1", "run_order"]

FloatArray = NDArray[np.float64]

#: Bins of telluric depth for the forward-model residual statistics (figure 8).
N_DEPTH_BINS = 50
_BISECT_ITER = 52
_GN_TOL = 1e-10  # samples and optical-depth scale


@dataclass(frozen=True)
class OrderTask:
    """Everything one order needs, as plain arrays (picklable).

    Attributes
    ----------
    geom : OrderGeometry
    step : float
        Native ln-lambda step h.
    spline_order : int
    truncation_sigma : float
    coef_start : int
        Lattice index of ``coef[0]``.
    coef : ndarray
        B-spline coefficients of the stellar spectrum around the order.
    species : tuple of str
    tau_true, tau_mismatch : ndarray, shape (12, n_species, seg_n)
        Monthly zenith optical depths on the order's native segment.
    scale_true, scale_mismatch : ndarray, shape (n_nights, n_species)
        ``a_ns``: airmass, times PWV / PWV_ref for water.
    month : ndarray of int, shape (n_nights,)
    delta_obs : ndarray, shape (n_nights,)
        True stellar shift of each night, samples.
    delta_bc : ndarray, shape (n_nights,)
        Barycentric shift of each night, samples (subtracted from measurements).
    delta_center : ndarray
        Centre of the search window (BC plus the known systemic velocity).
    rapidity_injected : float
    window_samples : float
    methods : tuple of str
    microtelluric_depth : float
    fit_microtellurics : bool
    fm_max_iter : int
    noise_snr : float
    noise_seed : tuple of int
    """

    geom: OrderGeometry
    step: float
    spline_order: int
    truncation_sigma: float
    coef_start: int
    coef: FloatArray
    species: tuple[str, ...]
    tau_true: FloatArray
    tau_mismatch: FloatArray
    scale_true: FloatArray
    scale_mismatch: FloatArray
    month: NDArray[np.int64]
    delta_obs: FloatArray
    delta_bc: FloatArray
    delta_center: FloatArray
    rapidity_injected: float
    window_samples: float
    methods: tuple[str, ...]
    microtelluric_depth: float = 0.01
    fit_microtellurics: bool = False
    fm_max_iter: int = 8
    noise_snr: float = 0.0
    noise_seed: tuple[int, ...] = (0,)


@dataclass(frozen=True)
class OrderResult:
    """Per-order outputs (all nights)."""

    index: int
    rv_m_s: Mapping[str, FloatArray]
    photon_sigma_snr1_m_s: Mapping[str, float]
    max_depth: float
    species_max_depth: FloatArray
    fitted: Mapping[str, NDArray[np.bool_]]
    resid_sumsq: Mapping[str, FloatArray]
    resid_count: FloatArray
    fm_iterations: Mapping[str, int]
    warnings: tuple[str, ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------- building blocks


def _shift_star(task: OrderTask, delta: FloatArray, derivative: bool = False) -> FloatArray:
    """``S(x_i - delta_n)`` (or its delta-derivative) on the segment, shape (nights, seg_n)."""
    n = task.geom.seg_n
    j = np.floor(delta).astype(np.int64)
    w, dw = shift_weights(delta - j, task.spline_order)
    ww = dw if derivative else w
    view = sliding_window_view(task.coef, n)
    out = np.zeros((delta.size, n))
    for k, m in enumerate(shift_taps(task.spline_order)):
        rows = task.geom.seg_start - j - m - task.coef_start
        if rows.min() < 0 or rows.max() >= view.shape[0]:
            raise ValueError(f"order {task.geom.index}: stellar shift outside the coefficient window")
        out += ww[:, k, None] * view[rows]
    return out


def _optical_depth(tau: FloatArray, scale: FloatArray, month: NDArray[np.int64],
                   weights: FloatArray | None = None) -> FloatArray:
    """``sum_s a_ns w_s tau_(month_n, s)``, shape (nights, seg_n)."""
    a = scale if weights is None else scale * weights
    out = np.empty((scale.shape[0], tau.shape[2]))
    for m in np.unique(month):
        sel = month == m
        out[sel] = a[sel] @ tau[m - 1]
    return out


def _templates(task: OrderTask, kt: object, j_lo: int, j_hi: int) -> FloatArray:
    """``U_j = K c(x - j)`` for integer shifts j_lo..j_hi, shape (n_shift, n_pix)."""
    n = task.geom.seg_n
    view = sliding_window_view(task.coef, n)
    rows = task.geom.seg_start - np.arange(j_lo, j_hi + 1) - task.coef_start
    if rows.min() < 0 or rows.max() >= view.shape[0]:
        raise ValueError(f"order {task.geom.index}: CCF templates outside the coefficient window")
    return np.asarray(np.ascontiguousarray(view[rows]) @ kt)


def ccf_shift(obs: FloatArray, u: FloatArray, j_lo: int, center: FloatArray, window: float,
              order: int) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Peak of the Pearson CCF of each row of ``obs`` with the shifted template.

    Parameters
    ----------
    obs : ndarray, shape (nights, n_pix)
        Observed (or divided) spectra.
    u : ndarray, shape (n_shift, n_pix)
        Templates of integer shifts ``j_lo, j_lo+1, ...`` (spline-coefficient shifts).
    center, window : ndarray, float
        Search window ``center +- window`` (samples) per night.
    order : int
        B-spline order of the shift.

    Returns
    -------
    delta : ndarray
        Shift maximising the CCF (samples), to ~1e-14 samples.
    edge : ndarray of bool
        True where the maximum lies on the window's edge (unreliable).
    """
    up = u - u.mean(axis=1, keepdims=True)
    p = obs @ up.T  # (nights, n_shift)
    g = up @ up.T
    taps = shift_taps(order)
    nn = obs.shape[0]
    rows = np.arange(nn)

    def value_and_slope(delta: FloatArray) -> tuple[FloatArray, FloatArray]:
        j = np.floor(delta).astype(np.int64)
        w, dw = shift_weights(delta - j, order)
        cols = j[:, None] + taps[None, :] - j_lo
        pc = p[rows[:, None], cols]
        gc = g[cols[:, :, None], cols[:, None, :]]
        num = np.einsum("nm,nm->n", w, pc)
        den2 = np.einsum("nm,nmk,nk->n", w, gc, w)
        dnum = np.einsum("nm,nm->n", dw, pc)
        dden2 = 2.0 * np.einsum("nm,nmk,nk->n", dw, gc, w)
        val = num / np.sqrt(den2)
        slope = dnum * den2 - 0.5 * num * dden2  # sign of dC/ddelta
        return val, slope

    k_lo = np.ceil(center - window).astype(np.int64)
    nk = int(np.max(np.floor(center + window).astype(np.int64) - k_lo)) + 1
    grid = k_lo[:, None] + np.arange(nk)[None, :]
    vals = np.empty((nn, nk))
    for i in range(nk):
        vals[:, i], _ = value_and_slope(grid[:, i].astype(np.float64))
    best = np.argmax(vals, axis=1)
    edge = (best == 0) | (best == nk - 1)
    k = grid[rows, best].astype(np.float64)
    a, b = k - 1.0, k + 1.0
    _, sa = value_and_slope(a)
    for _ in range(_BISECT_ITER):
        mid = 0.5 * (a + b)
        _, sm = value_and_slope(mid)
        same = np.sign(sm) == np.sign(sa)
        a = np.where(same, mid, a)
        sa = np.where(same, sm, sa)
        b = np.where(same, b, mid)
    return 0.5 * (a + b), edge


def photon_sigma_snr1(flux: FloatArray, dflux_dx: FloatArray,
                      weight: FloatArray | None = None) -> float:
    """Photon-limited RV sigma at continuum SNR 1 per pixel (m/s).

    ``sigma = c / sqrt(sum_i W_i)``, ``W_i = (dF/dln lambda)_i^2 / F_i`` (Bouchy et al.
    2001, eq. 8; Butler et al. 1996): ``lambda^2 (dF/dlambda)^2 = (dF/dln lambda)^2``.
    At SNR per pixel ``s`` the counts are ``s^2 F`` and ``sigma(s) = sigma(1) / s``.
    ``weight`` multiplies ``W`` (e.g. the telluric transmission).
    """
    wi = dflux_dx * dflux_dx / np.maximum(flux, 1e-12)
    if weight is not None:
        wi = wi * weight
    total = float(np.sum(wi))
    return C_M_S / math.sqrt(total) if total > 0.0 else math.inf


# --------------------------------------------------------------------------- forward model


def _forward_model(task: OrderTask, kt: object, obs: FloatArray, tau: FloatArray, scale: FloatArray,
                   fit: NDArray[np.bool_], delta0: FloatArray) -> tuple[FloatArray, FloatArray, int]:
    """Gauss-Newton fit of (delta, alpha_fit) per night; returns delta, residuals, iterations."""
    nn = obs.shape[0]
    fit_idx = np.flatnonzero(fit)
    frozen = np.where(fit, 0.0, 1.0)
    tau_frozen = _optical_depth(tau, scale, task.month, frozen) if np.any(~fit) else None
    npar = 1 + fit_idx.size
    theta = np.zeros((nn, npar))
    theta[:, 0] = delta0
    theta[:, 1:] = 1.0
    active = np.ones(nn, dtype=bool)
    resid = np.zeros_like(obs)
    iters = 0
    # per-species optical depth of each night (fitted species only), (n_fit, nights, seg)
    tau_fit = np.stack([_optical_depth(tau[:, [s], :], scale[:, [s]], task.month) for s in fit_idx]) \
        if fit_idx.size else np.zeros((0, nn, task.geom.seg_n))
    for it in range(task.fm_max_iter + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        iters = it
        d = theta[idx, 0]
        s = _shift_star(task, d)
        ds = _shift_star(task, d, derivative=True)
        od = np.zeros((idx.size, task.geom.seg_n)) if tau_frozen is None else tau_frozen[idx].copy()
        for q in range(fit_idx.size):
            od += theta[idx, 1 + q, None] * tau_fit[q, idx]
        t = np.exp(-od)
        st = s * t
        blocks = [st, ds * t] + [-st * tau_fit[q, idx] for q in range(fit_idx.size)]
        out = np.asarray(np.concatenate(blocks, axis=0) @ kt).reshape(npar + 1, idx.size, -1)
        r = obs[idx] - out[0]
        resid[idx] = r
        if it == task.fm_max_iter:
            break
        jac = out[1:]
        a = np.einsum("pnj,qnj->npq", jac, jac)
        b = np.einsum("pnj,nj->np", jac, r)
        step = np.linalg.solve(a, b[..., None])[..., 0]
        step[:, 0] = np.clip(step[:, 0], -1.0, 1.0)  # at most one sample per iteration
        theta[idx] += step
        done = np.all(np.abs(step) < _GN_TOL, axis=1)
        active[idx[done]] = False
    return theta[:, 0], resid, iters


def _species_depth(task: OrderTask, kt: object, tau: FloatArray, scale: FloatArray) -> FloatArray:
    """Max over nights of each species' LSF-convolved depth ``1 - K exp(-a_max tau)``."""
    ns = tau.shape[1]
    depth = np.zeros(ns)
    for m in np.unique(task.month):
        amax = scale[task.month == m].max(axis=0)  # (ns,)
        t = np.exp(-amax[:, None] * tau[m - 1])
        conv = np.asarray(t @ kt)
        depth = np.maximum(depth, 1.0 - conv.min(axis=1))
    return depth


# --------------------------------------------------------------------------- the unit of work


def run_order(task: OrderTask) -> OrderResult:
    """All requested methods for one order over all nights (the unit of work)."""
    geom, h = task.geom, task.step
    kt = lsf_matrix(geom, h, task.truncation_sigma)
    warnings: list[str] = []
    nn = task.delta_obs.size
    methods = task.methods

    # observation
    s_obs = _shift_star(task, task.delta_obs)
    t_true = np.exp(-_optical_depth(task.tau_true, task.scale_true, task.month))
    obs = np.asarray((s_obs * t_true) @ kt)
    if task.noise_snr > 0.0:
        rng = np.random.default_rng(np.random.SeedSequence(list(task.noise_seed)))
        obs = obs + rng.standard_normal(obs.shape) * np.sqrt(np.maximum(obs, 0.0)) / task.noise_snr
    tconv_true = np.asarray(t_true @ kt)
    del s_obs

    # photon limit: the star at the injected velocity, no BC
    d0 = np.array([task.rapidity_injected / h])
    f0 = np.asarray(_shift_star(task, d0) @ kt)[0]
    df0 = np.asarray(_shift_star(task, d0, derivative=True) @ kt)[0] / h
    tmean = tconv_true.mean(axis=0)
    photon = {
        "none": photon_sigma_snr1(f0, df0),
        "T": photon_sigma_snr1(f0, df0, tmean),
        "T2": photon_sigma_snr1(f0, df0, tmean * tmean),
    }

    # CCF templates
    taps = shift_taps(task.spline_order)
    j_lo = math.floor(task.delta_center.min() - task.window_samples) + int(taps.min()) - 2
    j_hi = math.floor(task.delta_center.max() + task.window_samples) + int(taps.max()) + 2
    u = _templates(task, kt, j_lo, j_hi)

    def ccf(o: FloatArray, name: str) -> FloatArray:
        d, edge = ccf_shift(o, u, j_lo, task.delta_center, task.window_samples, task.spline_order)
        if np.any(edge):
            warnings.append(f"order {geom.index} {name}: CCF peak at the search-window edge on "
                            f"{int(edge.sum())} nights (error beyond the window; NaN)")
            d = np.where(edge, np.nan, d)
        return d

    need_mism = any(m in methods for m in ("ccf_division_mismatch", "forward_model_mismatch"))
    tconv_mism = None
    if need_mism:
        t_m = np.exp(-_optical_depth(task.tau_mismatch, task.scale_mismatch, task.month))
        tconv_mism = np.asarray(t_m @ kt)
        del t_m

    deltas: dict[str, FloatArray] = {}
    if "ccf_no_correction" in methods:
        deltas["ccf_no_correction"] = ccf(obs, "ccf_no_correction")
    if "ccf_division" in methods or "forward_model" in methods:
        deltas["ccf_division"] = ccf(obs / tconv_true, "ccf_division")
    if need_mism and tconv_mism is not None:
        deltas["ccf_division_mismatch"] = ccf(obs / tconv_mism, "ccf_division_mismatch")

    # forward models
    edges = np.linspace(0.0, 1.0, N_DEPTH_BINS + 1)
    depth_pix = 1.0 - tconv_true
    bins = np.clip(np.digitize(depth_pix, edges) - 1, 0, N_DEPTH_BINS - 1)
    resid_count = np.bincount(bins.ravel(), minlength=N_DEPTH_BINS).astype(np.float64)
    resid_sumsq: dict[str, FloatArray] = {}
    fitted: dict[str, NDArray[np.bool_]] = {}
    iters: dict[str, int] = {}
    depth_true = _species_depth(task, kt, task.tau_true, task.scale_true)
    for name, tau, scale, start in (
        ("forward_model", task.tau_true, task.scale_true, "ccf_division"),
        ("forward_model_mismatch", task.tau_mismatch, task.scale_mismatch, "ccf_division_mismatch"),
    ):
        if name not in methods:
            continue
        depth = depth_true if tau is task.tau_true else _species_depth(task, kt, tau, scale)
        fit = depth > 0.0 if task.fit_microtellurics else depth >= task.microtelluric_depth
        fitted[name] = fit
        d_start = np.where(np.isfinite(deltas[start]), deltas[start], task.delta_center)
        d_fm, resid, n_it = _forward_model(task, kt, obs, tau, scale, fit, d_start)
        iters[name] = n_it
        if n_it >= task.fm_max_iter:
            warnings.append(f"order {geom.index} {name}: Gauss-Newton stopped at "
                            f"fm_max_iter={task.fm_max_iter}")
        deltas[name] = d_fm
        resid_sumsq[name] = np.bincount(bins.ravel(), weights=(resid * resid).ravel(), minlength=N_DEPTH_BINS)

    rv: dict[str, FloatArray] = {}
    for name in methods:
        x = (deltas[name] - task.delta_bc) * h
        rv[name] = _rv_error(x, task.rapidity_injected)
    return OrderResult(
        index=geom.index, rv_m_s=rv, photon_sigma_snr1_m_s=photon,
        max_depth=float(depth_pix.max()) if nn else 0.0, species_max_depth=depth_true,
        fitted=fitted, resid_sumsq=resid_sumsq, resid_count=resid_count, fm_iterations=iters,
        warnings=tuple(warnings),
    )


def _rv_error(x: FloatArray, rapidity_injected: float) -> FloatArray:
    """Measured minus injected velocity (m/s) from star-frame rapidities.

    ``v = c tanh(x)``; the difference is formed as ``c sinh(x - x0) / (cosh x cosh x0)``
    (= c (tanh x - tanh x0)) so tiny errors keep full precision.
    """
    dx = x - rapidity_injected
    return C_M_S * np.sinh(dx) / (np.cosh(x) * math.cosh(rapidity_injected))
