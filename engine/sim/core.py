"""The unit of work: one order x all nights, every method (pure, picklable).

:func:`run_order` takes an :class:`OrderTask` (plain arrays and numbers, no file
handles) and returns an :class:`OrderResult`; :func:`engine.sim.run_simulation`
maps it over orders through an executor (:mod:`engine.sim.executors`: a local
process pool or a Dask cluster).  The native-resolution hot loops are compiled
kernels (:mod:`engine.sim._kernels`); ``bench/_reference_core.py`` keeps the plain
numpy version this module must equal (docs/method.md, "Speed work").

Frames.  The detector (pixel grid) is fixed in the observatory frame, where the
telluric templates are at rest.  On night ``n`` the star appears shifted by the
rapidity ``artanh(v_inj/c) + artanh(BC_n/c)`` (relativistic velocity addition); the
barycentric correction subtracts ``artanh(BC_n/c)`` from every measured shift.  The
relative star-telluric shift is ``BC_n`` exactly as in docs/study.md (telluric shifted by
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

import ctypes
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from engine.constants import C_M_S
from engine.sim._kernels import (
    binned_sumsq,
    ccf_peaks,
    depth_bins,
    gauss_newton_pieces,
    optical_depth,
    residuals,
    shift_gradient,
    shifted_blocks,
)
from engine.sim.orders import BandedLSF, OrderGeometry, _weight_polynomials, shift_taps, shift_weights

__all__ = ["N_DEPTH_BINS", "OrderGroup", "OrderResult", "OrderTask", "ccf_shift", "photon_sigma_snr1",
           "run_order", "run_order_group", "shares_atmosphere"]

FloatArray = NDArray[np.float64]
#: optical-depth tables: float64, or float32 from products (cast to float64 in the arithmetic)
TauArray = NDArray[np.floating[Any]]

#: Bins of telluric depth for the forward-model residual statistics (figure 8).
N_DEPTH_BINS = 50
_ROOT_ITER = 60  # Illinois iterations at most (typically ~10 to 1e-13 samples)
_GN_TOL_V_M_S = 1e-6  # a fit ends with a step below 1e-6 m/s (measured within 5e-7 m/s of the optimum),
# an alpha step counted as the shift that changes the model as much
_EXACT_FIT = 1e-24  # |r|^2 below this fraction of |obs|^2: rounding noise, a perfect fit
_CHORD_DELTA = 0.3  # samples: after a full step smaller than this, chord or quasi-Newton steps
_CHORD_RATE = 0.1  # a chord step not 10x shorter than the last: the chord stops, quasi-Newton goes on
_FULL, _CHORD, _QUASI = 0, 1, 2  # forward-model step kinds (see _forward_model)
_MAX_STEP = 2.0  # samples: largest velocity step of one Gauss-Newton iteration (0.6 km/s)
_MODEL_BATCH = 32  # nights per batch of model-only and gradient evaluations (Jacobians: ``batch``)
_MIN_FIT_DEPTH = 1e-6  # with fit_microtellurics: species deeper than this are fitted
#: nights per CCF correlation product: a night reads ~34 shifts, a chunk of 32 nights ~90
_CORR_NIGHTS = 8
_PILOT_MIN_GROUP = 8  # nights: a mismatched fit's state pair with fewer is fitted in one wave
#: The forward model's transmission stops at the smallest normal double, ``exp(-OD_MAX)``
#: = 2.2e-308: deeper samples carry no light against fluxes of 1e-3 to 1 (the fits move
#: by < 1e-10 m/s), and numpy's SIMD ``exp`` takes a ~100x slower path for results below
#: the normal range (up to 3 % of a saturated order's samples).  The observation keeps
#: the exact transmission: its divided spectra feel 1e-300 fluxes at 1e-6 m/s.
OD_MAX = -math.log(np.finfo(np.float64).tiny)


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
    tau_true, tau_mismatch : ndarray, shape (n_states, n_species, seg_n)
        Distinct monthly zenith optical-depth states on the order's native segment
        (float64, or float32 from products; cast to float64 in the arithmetic).
    state_true, state_mismatch : ndarray of int, shape (n_nights,)
        1-based state of each night (``tau[state - 1]``).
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
    tau_true: NDArray[np.floating[Any]]
    tau_mismatch: NDArray[np.floating[Any]]
    state_true: NDArray[np.int64]
    state_mismatch: NDArray[np.int64]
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
    n_pix: int = 0
    #: (method, kind, number of nights): kinds ``ccf_window_edge`` (NaN), ``fm_left_window``
    #: (NaN), ``fm_not_converged`` (kept: stopped at fm_max_iter)
    issues: tuple[tuple[str, str, int], ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------- building blocks


class _Shifter:
    """B-spline Doppler shifts of the stellar spectrum on one order's native segment.

    Row ``q`` of ``V`` holds the coefficients shifted by the integer ``j = j_lo + q``:
    ``V[q, i] = c[seg_start + i - j]``; then ``S(x_i - delta) = sum_m w_m(phi) V[J + m - j_lo, i]``.
    """

    def __init__(self, task: OrderTask, j_lo: int, j_hi: int) -> None:
        n = task.geom.seg_n
        view = sliding_window_view(task.coef, n)
        rows = task.geom.seg_start - np.arange(j_lo, j_hi + 1) - task.coef_start
        if rows.min() < 0 or rows.max() >= view.shape[0]:
            raise ValueError(f"order {task.geom.index}: shifts {j_lo}..{j_hi} exceed the coefficient window")
        self.v = np.ascontiguousarray(view[rows])
        self.j_lo, self.j_hi = j_lo, j_hi
        self.order = task.spline_order
        self.taps = shift_taps(task.spline_order)

    def valid(self, delta: FloatArray) -> NDArray[np.bool_]:
        j = np.floor(delta)
        first, last = int(self.taps[0]), int(self.taps[-1])
        return (j + first >= self.j_lo) & (j + last <= self.j_hi)

    def taps_of(self, delta: FloatArray) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        """First row ``q0`` of ``V`` and the tap weights ``w, dw`` of each night's shift."""
        j = np.floor(delta).astype(np.int64)
        w, dw = shift_weights(delta - j, self.order)
        q0 = j + self.taps[0] - self.j_lo
        if q0.size and (int(q0.min()) < 0 or int(q0.max()) + self.taps.size > self.v.shape[0]):
            raise ValueError("stellar shift outside the precomputed range")
        return q0, w, dw

    def __call__(self, delta: FloatArray, derivative: bool = False) -> tuple[FloatArray, FloatArray | None]:
        """``S(x - delta_n)`` (and its delta-derivative) for each night, shape (n, seg_n).

        When the nights' taps span a few consecutive rows of ``V``, one GEMM of a
        banded weight matrix with that row block does all nights at once; otherwise
        one GEMV per night.
        """
        j = np.floor(delta).astype(np.int64)
        w, dw = shift_weights(delta - j, self.order)
        q0 = j + self.taps[0] - self.j_lo
        nt = self.taps.size
        lo, hi = int(q0.min()), int(q0.max()) + nt
        if lo < 0 or hi > self.v.shape[0]:
            raise ValueError("stellar shift outside the precomputed range")
        n = delta.size
        if hi - lo > 2 * nt:  # nights far apart: one small GEMV per night wastes nothing
            s = np.empty((n, self.v.shape[1]))
            ds = np.empty_like(s) if derivative else None
            for k in range(n):
                blk = self.v[q0[k]: q0[k] + nt]
                np.dot(w[k], blk, out=s[k])
                if ds is not None:
                    np.dot(dw[k], blk, out=ds[k])
            return s, ds
        rows = 2 * n if derivative else n
        wm = np.zeros((rows, hi - lo))
        cols = (q0 - lo)[:, None] + np.arange(nt)[None, :]
        wm[np.arange(n)[:, None], cols] = w
        if derivative:
            wm[n + np.arange(n)[:, None], cols] = dw
        out = wm @ self.v[lo:hi]
        return (out[:n], out[n:]) if derivative else (out, None)


def _transmission(tau: TauArray, coeff: FloatArray, state: NDArray[np.int64],
                  od_max: float = math.inf) -> FloatArray:
    """``T = exp(-min(sum_s coeff_ns tau_(state_n, s), od_max))``, shape (nights, seg_n).

    ``state`` holds 0-based states.  The exponent in one fused pass
    (:func:`engine.sim._kernels.optical_depth` with the coefficients negated), then
    numpy's SIMD ``exp`` in place.
    """
    x = optical_depth(tau, state, np.negative(coeff), lo=-od_max)
    return np.exp(x, out=x)


def ccf_shift(p: FloatArray, g: FloatArray, j_lo: int, center: FloatArray, window: float,
              order: int) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Peak of the Pearson CCF of observed spectra with the continuously shifted template.

    Parameters
    ----------
    p : ndarray, shape (nights, n_shift)
        ``<o_n, U'_j>``: correlations of each (divided) observed order with the
        mean-subtracted templates of integer shifts ``j = j_lo, j_lo+1, ...``.
    g : ndarray, shape (n_shift, n_shift)
        Gram matrix ``<U'_j, U'_k>``.
    center, window : ndarray, float
        Search window ``center +- window`` (samples) per night.
    order : int
        B-spline order of the shift.

    Returns
    -------
    delta : ndarray
        Shift maximising ``C(delta) = sum_m w_m P_(J+m) / sqrt(w^T G w)`` (samples):
        the best of every other integer shift, then the root of ``dC/ddelta`` in the
        4-sample bracket around it by the Illinois method (to ~1e-13 samples).
    edge : ndarray of bool
        True where the maximum lies on the window's edge (unreliable).

    The search runs compiled (:func:`engine.sim._kernels.ccf_peaks`; the plain numpy
    version is ``bench/_reference_core.py``'s, equal to ~1e-13 samples, tested).
    """
    taps = shift_taps(order)
    # coarse search on every other integer shift (the CCF peak is >= 10 samples wide), each
    # night's points clipped to its own window: nights share one point count, and a night
    # whose window holds one integer fewer would otherwise put its last point one sample
    # past the window, and that point's bracket one sample past the precomputed shifts
    k_lo = np.ceil(center - window).astype(np.int64)
    k_hi = np.floor(center + window).astype(np.int64)
    nk = int(np.max(k_hi - k_lo)) // 2 + 1
    grid = np.minimum(k_lo[:, None] + 2 * np.arange(nk)[None, :], k_hi[:, None])
    need_lo = int(grid.min()) - 2 + int(taps[0]) - j_lo
    need_hi = int(grid.max()) + 2 + int(taps[-1]) - j_lo
    if need_lo < 0 or need_hi >= p.shape[1] or g.shape != (p.shape[1], p.shape[1]):
        raise ValueError(f"ccf_shift: the search windows need shifts {need_lo + j_lo}..{need_hi + j_lo}, "
                         f"p and g hold {j_lo}..{j_lo + p.shape[1] - 1}; precompute a wider range")
    coef, dcoef = _weight_polynomials(order)
    return ccf_peaks(p, g, j_lo, grid, coef, dcoef, int(taps[0]), _ROOT_ITER)


def _gram_band(up: FloatArray, n_taps: int) -> FloatArray:
    """The Gram matrix ``<U'_j, U'_k>`` within ``n_taps - 1`` of its diagonal, NaN beyond.

    The CCF reads ``G`` only between the taps of one shift (:func:`ccf_shift`): the band
    costs ``n_taps`` row-wise dot products instead of the whole product ``U' U'^T``.
    """
    n = up.shape[0]
    g = np.full((n, n), np.nan)
    idx = np.arange(n)
    for d in range(min(n_taps, n)):
        v = np.einsum("ij,ij->i", up[: n - d], up[d:])
        g[idx[: n - d], idx[d:]] = v
        g[idx[d:], idx[: n - d]] = v
    return g


def _ccf_groups(center: FloatArray, window: float, chunk: int) -> list[NDArray[np.intp]]:
    """Nights whose chunks share one coarse CCF grid, so one :func:`ccf_shift` call serves them.

    :func:`ccf_shift` sizes its coarse grid by the widest window among the nights it is
    given (``nk`` below, the same expression); calling it on the union of chunks with
    equal ``nk`` gives each night the grid, peak and edge flag that a call on its own
    chunk of ``chunk`` nights gives.
    """
    k_lo = np.ceil(center - window).astype(np.int64)
    span = np.floor(center + window).astype(np.int64) - k_lo
    nights = np.arange(center.size)
    nk = np.array([int(np.max(span[c0: c0 + chunk])) // 2 + 1 for c0 in range(0, center.size, chunk)])
    per_night = np.repeat(nk, chunk)[: center.size]
    return [nights[per_night == v] for v in np.unique(nk)]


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


@dataclass
class _FMStats:
    iterations: int = 0
    unconverged: int = 0
    out_of_window: int = 0


class _Clock:
    """CPU seconds per stage accumulated into ``timings`` (a no-op when it is None).

    ``clock(label)`` ends the running stage and starts ``label`` (None: stop).
    """

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.label: str | None = None
        self.t0 = 0.0

    def __call__(self, label: str | None) -> None:
        if self.timings is None:
            return
        now = time.process_time()
        if self.label is not None:
            self.timings[self.label] = self.timings.get(self.label, 0.0) + now - self.t0
        self.label, self.t0 = label, now


class _Evaluator:
    """Model, residuals and Gauss-Newton pieces of the forward model for chosen nights.

    Holds per night: residuals ``r = obs - M``, costs ``|r|^2``, the Jacobian ``J`` (kept
    for chord steps), ``J J^T`` and ``J r``.  Batches of ``batch`` nights keep the
    native blocks in cache through K (an execution detail: results are per night).
    """

    def __init__(self, lsf: BandedLSF, shifter: _Shifter, obs: FloatArray, tau: TauArray,
                 coeff: FloatArray, state: NDArray[np.int64], fit_idx: NDArray[np.int64],
                 theta: FloatArray, batch: int, clock: _Clock | None = None, stage: str = "fm",
                 keep_jac: bool = True) -> None:
        nn, nf = obs.shape[0], fit_idx.size
        self.clock, self.stage = clock if clock is not None else _Clock(None), stage
        self.lsf, self.shifter, self.obs, self.tau, self.coeff = lsf, shifter, obs, tau, coeff
        self.state, self.fit_idx, self.theta, self.batch = state, fit_idx, theta, batch
        self.cfit = np.ascontiguousarray(coeff[:, fit_idx])
        self.resid = np.zeros_like(obs)
        # keep_jac: every night's J for chord steps (nights x (1 + n_fit) x pixels, up to ~50 MB);
        # else one batch's, in cache, and model-only evaluations compute no J r
        self.keep_jac = keep_jac
        self.jac = np.zeros((nn if keep_jac else min(batch, nn), 1 + nf, lsf.n_pix))
        self._no_jac = np.zeros((1, 0, lsf.n_pix))
        self.normal = np.zeros((nn, 1 + nf, 1 + nf))
        self.cost = np.zeros(nn)
        self.grad = np.zeros((nn, 1 + nf))

    def _batches(self, nights: NDArray[np.int64], size: int, with_jac: bool
                 ) -> Iterator[tuple[NDArray[np.int64], FloatArray, FloatArray,
                                     tuple[NDArray[np.int64], FloatArray, FloatArray]]]:
        """Per batch of ``size`` nights: the nights, ``T``, the shifted blocks and the tap weights.

        ``T = exp(-min(sum_s f_s a_ns tau_s, OD_MAX))`` (fitted species scaled by alpha, frozen ones at 1)
        and ``[S T, S' T, S T a_s tau_s ...]`` (only ``S T`` without ``with_jac``) in one
        fused pass; ``(q0, w, dw)`` of the batch for :func:`shift_gradient`.
        """
        q0_all, w_all, dw_all = self.shifter.taps_of(self.theta[nights, 0])
        strength_all = self.coeff[nights]
        strength_all[:, self.fit_idx] *= self.theta[nights, 1:]
        for b0 in range(0, nights.size, size):
            part = slice(b0, b0 + size)
            sel = nights[part]
            st = self.state[sel]
            self.clock(self.stage + ":native")
            t = _transmission(self.tau, strength_all[part], st, OD_MAX)
            taps = (q0_all[part], w_all[part], dw_all[part])
            blocks = shifted_blocks(self.shifter.v, *taps, t, self.tau, st, self.cfit[sel], self.fit_idx,
                                    with_jac)
            yield sel, t, blocks, taps

    def evaluate(self, nights: NDArray[np.int64], with_jac: bool) -> None:
        """Residuals, costs and ``J r`` of ``nights`` (with_jac: a new ``J`` and ``J J^T``).

        Without ``keep_jac`` a model-only evaluation (``with_jac`` False) leaves ``J r`` as it was.
        """
        if nights.size == 0:
            return
        lsf, n_nat = self.lsf, self.tau.shape[2]
        for sel, _, blocks, _ in self._batches(nights, self.batch if with_jac else _MODEL_BATCH, with_jac):
            self.clock(self.stage + ":K")  # the model and the Jacobian columns through K in one call
            kx = lsf(blocks.reshape(-1, n_nat) if with_jac else blocks[:, 0])
            self.clock(self.stage)
            if self.keep_jac:
                jac, jac_rows = self.jac, sel
            else:  # the batch's own J (with_jac), or none: no J r for a model-only evaluation
                jac = self.jac if with_jac else self._no_jac
                jac_rows = np.arange(sel.size) if with_jac else np.zeros(sel.size, dtype=np.int64)
            gauss_newton_pieces(kx.reshape(sel.size, -1, lsf.n_pix), self.obs, sel, with_jac, jac,
                                self.normal, self.resid, self.cost, self.grad, jac_rows)

    def gradient(self, nights: NDArray[np.int64]) -> None:
        """Residuals, costs and the exact gradient ``J r`` of ``nights`` without ``J``.

        One K (the model) and one K^T (the residual back to native samples) per night,
        then ``J r`` by :func:`engine.sim._kernels.shift_gradient`.
        """
        if nights.size == 0:
            return
        lsf = self.lsf
        for sel, t, blocks, taps in self._batches(nights, _MODEL_BATCH, False):
            self.clock(self.stage + ":K")
            r = residuals(lsf(blocks[:, 0]), self.obs, sel, self.resid, self.cost)
            q = lsf.adjoint(r)
            self.clock(self.stage + ":native")
            self.grad[sel] = shift_gradient(self.shifter.v, *taps, t, self.tau, self.state[sel],
                                            self.cfit[sel], self.fit_idx, q)
            self.clock(self.stage)


def _forward_model(lsf: BandedLSF, shifter: _Shifter, obs: FloatArray, tau: TauArray, coeff: FloatArray,
                   month: NDArray[np.int64], fit: NDArray[np.bool_], delta0: FloatArray, max_iter: int,
                   tol_delta: float, stats: _FMStats, chord_first: bool = False,
                   alpha0: FloatArray | None = None, batch: int = 8,
                   clock: _Clock | None = None, stage: str = "fm",
                   exact_start: bool = False, obs_is_start_model: bool = False,
                   first: NDArray[np.bool_] | None = None,
                   predict: Callable[[FloatArray, NDArray[np.bool_]], FloatArray] | None = None
                   ) -> tuple[FloatArray, FloatArray]:
    """Least-squares fit of (delta, alpha_fit) for every night of an order.

    The result is each night's least-squares optimum, the root of the exact gradient
    ``g = J^T r`` (``r = obs - M``, ``J = dM/dtheta``), to steps below ``tol_delta``
    (1e-6 m/s; an alpha step counts as the shift that changes the model as much): it
    does not depend on the iteration path or the start, which are chosen for speed:

    * full Gauss-Newton steps ``theta += (J^T J)^-1 J^T r`` with a new Jacobian
      (``2 + n_fit`` rows through K) while a step moves some line by more than
      ``_CHORD_DELTA`` samples;
    * then quasi-Newton steps ``theta += B^-1 g`` with the exact gradient from one back
      projection (``g = [<S'T, K^T r>, -<S T a_s tau_s, K^T r>]``: one K and one K^T per
      night, :meth:`BandedLSF.adjoint`, :func:`engine.sim._kernels.shift_gradient`) and
      ``B`` started at ``J^T J`` and updated by BFGS from the gradients' changes
      (Dennis & Schnabel 1983, sec. 9.2), so it tends to the Hessian ``J^T J - sum r
      d2M``: convergence is superlinear where the residual does not vanish (mismatched
      templates), where Gauss-Newton is only linear;
    * ``chord_first`` (the perfect model, whose residual vanishes without noise): first
      chord steps ``theta += (J^T J)^-1 J^T r`` with the Jacobian frozen (one row through
      K); their fixed point ``J_frozen^T r = 0`` is the optimum where ``r = 0``, so a fit
      whose converged residual is rounding noise stops there; any other, or a chord
      whose steps shrink less than 10x per step, goes on with quasi-Newton steps.

    * ``exact_start`` (the perfect model without noise, started at the simulated shift):
      the start may be the optimum itself.  One model evaluation (one row through K)
      comes first, and a night whose residual there is rounding noise
      (``|r|^2 <= 1e-24 |obs|^2``) stops at its start: ``|r|^2 >= 0`` everywhere, so no
      other point fits better.  This certificate replaces the first Jacobian (``2 +
      n_fit`` rows) of every such night.  ``obs_is_start_model`` (the noise-free
      observation, which is the perfect model at the simulated shift: the same expression
      ``K[S(x - delta_obs) exp(-sum_s a_ns tau_s)]``; the forward model's ``OD_MAX`` cap
      changes samples below 2.2e-308, whose squares underflow to 0) makes that evaluation
      unnecessary: the residual is 0 by construction, every night ends at its start,
      without a pass over the spectra.

    A step that raised the residual is halved and re-evaluated with the exact gradient.
    ``alpha0`` (nights x species) starts the fitted strengths (default 1).  All nights
    advance together; the native-resolution work runs in cache-sized batches of
    ``batch`` nights (an execution detail: it changes no iterate).  (Engine 0.1's fits
    took chord steps to the end and stopped at ``J_frozen^T r = 0``: up to ~1 m/s from
    the optimum on nights of saturated orders with mismatched templates, docs/method.md.)

    ``first`` (nights) fits those nights first (a first wave); then ``predict(theta,
    ok)``, given every night's parameters ``theta = (delta, alpha_fit)`` (the first
    wave's fitted, the others' starts) and the nights that have not left the window,
    returns the fitted strengths (nights x n_fit) the other nights start from
    (:func:`_forward_model_in_waves`).

    Returns the fitted shifts (NaN where the fit left the search window) and the flux
    residuals ``obs - model`` at the last evaluation.
    """
    nn = obs.shape[0]
    fit_idx = np.flatnonzero(fit)
    nf = fit_idx.size
    theta = np.zeros((nn, 1 + nf))
    theta[:, 0] = delta0
    theta[:, 1:] = 1.0 if alpha0 is None else alpha0[:, fit_idx]
    if exact_start and obs_is_start_model:  # r = 0 exactly at the start: every night certified
        return np.array(delta0, dtype=np.float64), np.zeros(obs.shape)
    state = np.asarray(month, dtype=np.int64) - 1
    waves = [np.arange(nn)] if first is None else [np.flatnonzero(first), np.flatnonzero(~first)]
    active = np.zeros(nn, dtype=bool)
    active[waves[0]] = True
    bad = np.zeros(nn, dtype=bool)
    prev_cost = np.full(nn, np.inf)
    prev_step = np.zeros((nn, 1 + nf))
    prev_grad = np.zeros((nn, 1 + nf))
    exact_grad = np.zeros(nn, dtype=bool)  # prev_grad is an exact gradient (a secant pair's end)
    mode = np.full(nn, _FULL)
    hess = np.zeros((nn, 1 + nf, 1 + nf))  # the step's matrix: J^T J, frozen or BFGS-updated
    # a perfect fit's residual is rounding noise: the chord's fixed point is then the optimum
    exact_fit = _EXACT_FIT * np.einsum("ij,ij->i", obs, obs)

    # only chord steps reuse a night's Jacobian: without them one batch's is kept
    ev = _Evaluator(lsf, shifter, obs, tau, coeff, state, fit_idx, theta, batch, clock, stage,
                    keep_jac=chord_first)
    normal, cost_all, grad = ev.normal, ev.cost, ev.grad
    if exact_start:  # the start certified as the optimum where its residual is rounding noise
        with np.errstate(over="ignore", invalid="ignore"):
            ev.evaluate(np.arange(nn), False)
        active &= ~(cost_all <= exact_fit)

    for wave, nights in enumerate(waves):
        if wave:  # the next wave starts where the first one's optima predict
            if predict is not None and nights.size:
                theta[nights, 1:] = predict(theta, ~bad)[nights]
            active[nights] = True
        for it in range(max_iter + 1):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            stats.iterations = max(stats.iterations, it)
            if it == max_iter:
                with np.errstate(over="ignore", invalid="ignore"):
                    ev.evaluate(idx, False)
                stats.unconverged += idx.size
                # a last step that overflowed: back to the last accepted point (finite cost)
                lost = idx[~np.isfinite(cost_all[idx])]
                if lost.size:
                    theta[lost] -= prev_step[lost]
                    ev.evaluate(lost, False)
                break
            m = mode[idx]
            # a far step (a negative strength in a saturated band) may overflow exp: its cost is
            # then not finite, and the step is rejected below like any that raised the residual
            with np.errstate(over="ignore", invalid="ignore"):
                ev.evaluate(idx[m == _CHORD], False)
                ev.gradient(idx[m == _QUASI])
                ev.evaluate(idx[m == _FULL], True)
            cost = cost_all[idx]
            # backtracking: a step that raised the residual is halved and re-evaluated with the
            # exact gradient (the matrix and the last accepted gradient stay: the halved step
            # and the gradients at its two ends are still a secant pair)
            worse = ~(cost <= prev_cost[idx] * (1.0 + 1e-12) + 1e-300)  # NaN is worse too
            if np.any(worse):
                w_idx = idx[worse]
                prev_step[w_idx] *= 0.5
                theta[w_idx] -= prev_step[w_idx]
                mode[w_idx] = _QUASI  # a chord step is no descent direction for sure: the exact gradient is
            keep = ~worse
            k_idx, km = idx[keep], m[keep]
            full = km == _FULL
            hess[k_idx[full]] = normal[k_idx[full]]
            upd = k_idx[(km == _QUASI) & exact_grad[k_idx]]
            if upd.size:
                hess[upd] = _bfgs(hess[upd], prev_step[upd], prev_grad[upd] - grad[upd])
            step = _solve_scaled(hess[k_idx], grad[k_idx])
            step[:, 0] = np.clip(step[:, 0], -_MAX_STEP, _MAX_STEP)
            # step sizes in samples: an alpha step counts as the shift that changes the model as much
            diag = np.einsum("npp->np", hess[k_idx])
            to_samples = np.sqrt(diag[:, 1:] / np.where(diag[:, :1] > 0.0, diag[:, :1], 1.0))
            size = np.maximum(np.abs(step[:, 0]),
                              np.max(np.abs(step[:, 1:]) * to_samples, axis=1, initial=0.0))
            prev_size = np.maximum(np.abs(prev_step[k_idx, 0]),
                                   np.max(np.abs(prev_step[k_idx, 1:]) * to_samples, axis=1, initial=0.0))
            prev_grad[k_idx] = grad[k_idx]
            exact_grad[k_idx] = km != _CHORD
            theta[k_idx] += step
            prev_step[k_idx] = step
            prev_cost[k_idx] = cost[keep]
            _drop_out_of_window(shifter, theta, delta0, k_idx, bad, active)
            small = size < tol_delta
            chord = km == _CHORD
            # done: a small step with the exact gradient, or a converged chord on a perfect fit
            done = small & (~chord | (cost[keep] <= exact_fit[k_idx]))
            active[k_idx[done]] = False
            # a chord's fixed point that is not the optimum, or a chord converging slowly (a residual
            # that does not vanish): quasi-Newton steps from here
            mode[k_idx[chord & ~done & (small | (size > _CHORD_RATE * prev_size))]] = _QUASI
            settle = full & ~done & (np.abs(step[:, 0]) < _CHORD_DELTA)
            mode[k_idx[settle]] = _CHORD if chord_first else _QUASI
    stats.out_of_window += int(bad.sum())
    return np.where(bad, np.nan, theta[:, 0]), ev.resid


def _drop_out_of_window(shifter: _Shifter, theta: FloatArray, delta0: FloatArray, nights: NDArray[np.int64],
                        bad: NDArray[np.bool_], active: NDArray[np.bool_]) -> None:
    """Nights whose shift left the precomputed range: marked bad, stopped, shift back at its start."""
    out = nights[~shifter.valid(theta[nights, 0])]
    if out.size:
        bad[out] = True
        active[out] = False
        theta[out, 0] = delta0[out]


def _distinct_columns(strength: FloatArray) -> list[tuple[int, list[int]]]:
    """Columns of ``strength`` that differ: ``(representative, [columns equal to it])``."""
    out: list[tuple[int, list[int]]] = []
    for f in range(strength.shape[1]):
        for rep, same in out:
            if np.array_equal(strength[:, rep], strength[:, f]):
                same.append(f)
                break
        else:
            out.append((f, [f]))
    return out


def _pilot_nights(strength: FloatArray, group: NDArray[np.int64]) -> NDArray[np.bool_]:
    """The nights fitted first: per group, the least, median and greatest strength of each column.

    ``strength`` (nights x fitted species) holds the true atmosphere's ``a_ns``; columns
    that are equal (the dry species all scale with the airmass) choose the same nights.
    Groups of fewer than :data:`_PILOT_MIN_GROUP` nights are all pilots (nothing to predict).
    """
    pilots = np.zeros(group.size, dtype=bool)
    cols = [rep for rep, _ in _distinct_columns(strength)]
    for g in np.unique(group):
        sel = np.flatnonzero(group == g)
        if sel.size < _PILOT_MIN_GROUP:
            pilots[sel] = True
            continue
        for rep in cols:
            by = sel[np.argsort(strength[sel, rep], kind="stable")]
            pilots[by[[0, by.size // 2, -1]]] = True
    return pilots


def _predicted_alpha(alpha0: FloatArray, fitted: FloatArray, strength: FloatArray, group: NDArray[np.int64],
                     pilots: NDArray[np.int64], ok: NDArray[np.bool_]) -> FloatArray:
    """Starting strengths of the other nights from the pilots' optima.

    Per group and fitted species ``s``, the pilots' correction ``c = alpha_opt / alpha0``
    as a polynomial (least squares, degree 2 from three or more distinct strengths, less
    from fewer) in the true strength ``a_ns``: the optimum's departure from
    :func:`_alpha0` follows the curve of growth of the lines, a smooth function of the
    column.  Species with equal strength columns share one fit.  Nights of a group
    without a usable pilot (left the window, or a non-finite or non-positive
    correction), or with a non-finite or non-positive prediction, keep ``alpha0``.

    Parameters
    ----------
    alpha0 : ndarray, shape (nights, n_fit)
        The analytic start (:func:`_alpha0`) of the fitted species.
    fitted : ndarray, shape (n_pilots, n_fit)
        The pilots' fitted strengths.
    strength : ndarray, shape (nights, n_fit)
        True strengths ``a_ns``.
    group, pilots, ok : ndarray
        Each night's group; the pilots' nights; the pilots whose fit stayed in the window.
    """
    poly = np.polynomial.polynomial
    out = alpha0.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = fitted / alpha0[pilots]
    usable = ok & np.all(np.isfinite(corr) & (corr > 0.0), axis=1)
    pg = group[pilots]
    cols = _distinct_columns(strength)
    for g in np.unique(group):
        use = usable & (pg == g)
        if not use.any():
            continue
        sel = np.flatnonzero(group == g)
        for rep, same_list in cols:
            same = np.asarray(same_list, dtype=np.int64)
            x, y = strength[pilots[use], rep], corr[use][:, same]
            deg = min(2, np.unique(x).size - 1)
            coef = poly.polyfit(x, y, deg) if deg > 0 else y.mean(axis=0, keepdims=True)
            c = poly.polyval(strength[sel, rep], coef).T.reshape(sel.size, same.size)
            with np.errstate(invalid="ignore"):
                good = np.isfinite(c) & (c > 0.0)
            block = alpha0[np.ix_(sel, same)]
            out[np.ix_(sel, same)] = np.where(good, block * c, block)
    return out


def _forward_model_in_waves(lsf: BandedLSF, shifter: _Shifter, obs: FloatArray, tau: TauArray,
                            coeff: FloatArray, month: NDArray[np.int64], fit: NDArray[np.bool_],
                            delta0: FloatArray, alpha0: FloatArray, strength: FloatArray,
                            group: NDArray[np.int64], max_iter: int, tol_delta: float, stats: _FMStats,
                            clock: _Clock | None = None, stage: str = "fm") -> tuple[FloatArray, FloatArray]:
    """The mismatched fit, pilot nights first, then the others from the pilots' optima.

    The strengths' start is what the fit's iterations are spent on: :func:`_alpha0`'s
    ratio of optical depths misses the optimum by 1-6 % on real orders (up to ~60 % for
    a weak species; it ignores the saturation of the lines, the LSF and the star), and
    each quasi-Newton step gains a factor of only ~10-25 there.  The nights of one
    atmospheric state pair (``group``: true and mismatch month) differ only in their
    strengths, so a few pilots per group (:func:`_pilot_nights`) fitted from ``alpha0``
    tell every other night where its optimum lies (:func:`_predicted_alpha`): 10-25x
    nearer, and ~14 % fewer model evaluations per order.  Each night still ends at its
    own least-squares optimum to the same tolerance (:func:`_forward_model`; tested
    against the one-wave fit), except where the cost has several optima (saturated
    bands: a comb of minima one native sample apart, docs/method.md "Known limitations").

    Returns the fitted shifts and the residuals, as :func:`_forward_model`.
    """
    fit_idx = np.flatnonzero(fit)
    pilots = _pilot_nights(strength[:, fit_idx], group)
    if fit_idx.size == 0 or pilots.all():
        return _forward_model(lsf, shifter, obs, tau, coeff, month, fit, delta0, max_iter, tol_delta, stats,
                              alpha0=alpha0, clock=clock, stage=stage)
    first = np.flatnonzero(pilots)
    a0, a_true = alpha0[:, fit_idx], strength[:, fit_idx]

    def predict(theta: FloatArray, ok: NDArray[np.bool_]) -> FloatArray:
        return _predicted_alpha(a0, theta[first, 1:], a_true, group, first, ok[first])

    return _forward_model(lsf, shifter, obs, tau, coeff, month, fit, delta0, max_iter, tol_delta, stats,
                          alpha0=alpha0, clock=clock, stage=stage, first=pilots, predict=predict)


def _bfgs(b: FloatArray, s: FloatArray, y: FloatArray) -> FloatArray:
    """BFGS update ``B + y y^T / y.s - B s s^T B / s.B.s`` of a batch of matrices.

    ``s`` the steps, ``y`` the changes of the Hessian-side gradient (here ``g_old -
    g_new`` with ``g = J^T r``, so that ``y ~ H s``).  A pair without positive curvature
    (``y.s <= 1e-12 |y| |s|``) leaves its matrix as it is (Nocedal & Wright 2006, sec. 6.1).
    """
    bs = np.einsum("nij,nj->ni", b, s)
    ys = np.einsum("ni,ni->n", y, s)
    sbs = np.einsum("ni,ni->n", s, bs)
    ok = (ys > 1e-12 * np.linalg.norm(y, axis=1) * np.linalg.norm(s, axis=1)) & (sbs > 0.0)
    ys, sbs = np.where(ok, ys, 1.0), np.where(ok, sbs, 1.0)
    new = (b + y[:, :, None] * y[:, None, :] / ys[:, None, None]
           - bs[:, :, None] * bs[:, None, :] / sbs[:, None, None])
    return np.where(ok[:, None, None], new, b)


def _solve_scaled(a: FloatArray, b: FloatArray) -> FloatArray:
    """Batched normal equations ``a x = b`` with Jacobi scaling and a 1e-12 ridge.

    Columns are scaled to unit diagonal, so the ridge is relative and does not
    bias well-conditioned fits (1e-12 of the curvature); a parameter with an
    all-zero Jacobian column (no lines left) gets a zero step instead of a
    singular matrix.
    """
    d = np.sqrt(np.einsum("npp->np", a))
    d = np.where(d > 0.0, d, 1.0)
    an = a / (d[:, :, None] * d[:, None, :])
    an = an + 1e-12 * np.eye(a.shape[1])[None]
    return np.linalg.solve(an, (b / d)[..., None])[..., 0] / d


def _species_depth(lsf: BandedLSF, tau: TauArray, coeff: FloatArray,
                   month: NDArray[np.int64]) -> FloatArray:
    """Max over nights of each species' LSF-convolved depth ``1 - K exp(-a_max tau)``.

    ``a_max`` the largest strength of each state's nights; every state's rows go
    through K in one call.
    """
    states = np.unique(month)
    ns = tau.shape[1]
    rows = np.empty((states.size * ns, tau.shape[2]))
    for i, m in enumerate(states):
        amax = coeff[month == m].max(axis=0)
        np.multiply(-amax[:, None], tau[m - 1], out=rows[i * ns: (i + 1) * ns])
    conv = lsf(np.exp(rows, out=rows))
    return np.asarray(np.max(1.0 - conv.min(axis=1).reshape(states.size, ns), axis=0, initial=0.0))


# --------------------------------------------------------------------------- the unit of work

_CCF_NAMES = ("ccf_no_correction", "ccf_division", "ccf_division_mismatch")


#: glibc ``mallopt`` parameters (malloc.h): freed blocks up to 32 MB stay in the heap for reuse
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
_KEEP_FREED = {_M_MMAP_THRESHOLD: 32 << 20, _M_TRIM_THRESHOLD: 256 << 20, _M_TOP_PAD: 64 << 20}
_KEPT_IN: list[int] = []  # the process that set them (a forked child sets its own)


def keep_freed_memory() -> bool:
    """Let glibc's malloc reuse freed arrays instead of returning them to the kernel (once per process).

    An order allocates and frees a few hundred arrays of 0.1-10 MB.  glibc serves blocks
    above its mmap threshold (128 KB, raised only as far as the largest block freed) with
    ``mmap`` and returns them with ``munmap``, and trims the heap's top beyond 128 KB:
    every new array is then fresh pages, each a page fault (~2 us on a VM).  With
    blocks up to 32 MB taken from the heap and up to 256 MB of free heap kept, arrays
    reuse resident memory: x1.15 less CPU per order, x1.08-1.15 on the study
    (docs/method.md, "Engine 0.2.4"), the same results bit for bit (only where the
    numbers live changes), a worker's memory at its peak (+<= 256 MB free).  Returns
    whether the settings are in force; without glibc (no ``mallopt``) nothing happens.
    """
    if _KEPT_IN and _KEPT_IN[0] == os.getpid():
        return True
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    applied = all(mallopt(param, value) == 1 for param, value in _KEEP_FREED.items())
    if applied:
        _KEPT_IN[:] = [os.getpid()]
    return applied


def run_order(task: OrderTask, *, chunk: int = 32, timings: dict[str, float] | None = None,
              fm_start: str = "truth") -> OrderResult:
    """All requested methods for one order over all nights (the unit of work).

    Parameters
    ----------
    task : OrderTask
    chunk : int
        Nights per observation batch; the CCF's coarse grid is sized per chunk, so
        ``chunk`` is part of that algorithm; 32 is the engine's (and every cached result's).
    timings : dict, optional
        Accumulates CPU seconds per stage: ``setup``, ``observation``, ``ccf:<method>``
        (correlations and peak search), ``fm:<method>`` (bookkeeping and solves) with
        ``fm:<method>:native`` (optical depths, shifted star, Jacobian columns, gradients)
        and ``fm:<method>:K`` (the LSF operator and its adjoint); see
        ``bench/bench_simulation.py``.
    fm_start : {"truth", "ccf"}
        Where the forward-model fits start: ``"truth"`` (the simulated shift; the
        mismatched templates' strengths scaled to the true atmosphere, :func:`_alpha0`)
        or ``"ccf"`` (a pipeline's start: the division CCF's shift, strengths 1).  The
        fits converge to each night's least-squares optimum, which does not depend on
        the start (tested to 1e-6 m/s); the truth is the nearer start, so fewer
        iterations.  An execution detail: never part of a cache key.

    BLAS runs single-threaded inside (``threadpoolctl``): the matrices
    are small, parallelism comes from running orders in processes, and multi-threaded
    BLAS spinning on a shared machine slows small products by 10-40x.
    """
    return run_order_group(OrderGroup((task,)), chunk=chunk, timings=timings, fm_start=fm_start)[0]


@dataclass(frozen=True)
class OrderGroup:
    """Tasks of one order seen through one atmosphere, e.g. two stars of a study (one unit of work).

    :func:`run_order_group` computes what depends only on the atmosphere and the
    order once for all of them (:func:`shares_atmosphere`), and returns the same
    results, bit for bit, as :func:`run_order` on each task.
    """

    tasks: tuple[OrderTask, ...]
    #: the caller's label of the group (executors hand it back with the group's results)
    tag: int = 0

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("OrderGroup: no tasks")


#: OrderTask fields that the atmosphere's work reads (:func:`shares_atmosphere`)
_ATMOSPHERE_SCALARS = ("step", "truncation_sigma", "species", "methods", "microtelluric_depth",
                       "fit_microtellurics")
_ATMOSPHERE_ARRAYS = ("tau_true", "tau_mismatch", "state_true", "state_mismatch", "scale_true",
                      "scale_mismatch")


def shares_atmosphere(a: OrderTask, b: OrderTask) -> bool:
    """Whether two tasks read the same atmosphere: same order, templates, nights' strengths and methods.

    Then the transmissions ``T_n`` (true and mismatched) on the order's native samples,
    their LSF convolutions ``K T_n``, the depth bins, the species' depths, the fitted
    species, the mismatched fit's start strengths and the LSF operator are the same for
    both, whatever their stars.  Arrays are compared by identity first, then by value.
    """
    def same(x: Any, y: Any) -> bool:
        return x is y or (x.dtype == y.dtype and np.array_equal(x, y))

    def geom(t: OrderTask) -> tuple[Any, ...]:
        g = t.geom
        return g.index, g.min_nm, g.max_nm, g.seg_start, g.seg_n, g.sigma_x

    if geom(a) != geom(b) or not same(a.geom.pixel_x, b.geom.pixel_x):
        return False
    return (all(getattr(a, f) == getattr(b, f) for f in _ATMOSPHERE_SCALARS)
            and all(same(getattr(a, f), getattr(b, f)) for f in _ATMOSPHERE_ARRAYS))


def run_order_group(group: OrderGroup, *, chunk: int = 32, timings: dict[str, float] | None = None,
                    fm_start: str = "truth") -> tuple[OrderResult, ...]:
    """:func:`run_order` of every task of ``group``, the atmosphere's work done once.

    Tasks that share the first one's atmosphere (:func:`shares_atmosphere`) run
    together: per chunk of nights the true and mismatched transmissions, their
    convolutions and depth bins once, then each task's star (shift, observation, CCFs,
    fits).  Any other task runs on its own.  The results, in the group's order, equal
    :func:`run_order`'s bit for bit (the same operations on the same arrays); the
    second star of a study's order costs ~18 % less.  Parameters as :func:`run_order`.
    """
    keep_freed_memory()
    tasks = group.tasks
    out: list[OrderResult | None] = [None] * len(tasks)
    todo = list(range(len(tasks)))
    with threadpool_limits(limits=1, user_api="blas"):
        while todo:
            lead = tasks[todo[0]]
            same = [k for k in todo if k == todo[0] or shares_atmosphere(lead, tasks[k])]
            for k, r in zip(same, _run_orders([tasks[k] for k in same], chunk, _Clock(timings), fm_start),
                            strict=True):
                out[k] = r
            todo = [k for k in todo if k not in same]
    return tuple(r for r in out if r is not None)


class _Atmosphere:
    """What an order's nights share whatever the star: the LSF, transmissions, their depths.

    Filled chunk by chunk by :meth:`chunk`; read by every star of a group.
    """

    def __init__(self, task: OrderTask, fm: list[str]) -> None:
        self.task = task
        self.lsf = BandedLSF(task.geom, task.step, task.truncation_sigma)
        nn, geom = task.delta_obs.size, task.geom
        self.need_mism = "ccf_division_mismatch" in task.methods or "forward_model_mismatch" in task.methods
        self.fit: dict[str, NDArray[np.bool_]] = {}
        self.depth_true = _species_depth(self.lsf, task.tau_true, task.scale_true, task.state_true)
        for name in fm:
            depth = self.depth_true if name == "forward_model" else _species_depth(
                self.lsf, task.tau_mismatch, task.scale_mismatch, task.state_mismatch)
            self.fit[name] = (depth > _MIN_FIT_DEPTH if task.fit_microtellurics
                              else depth >= task.microtelluric_depth)
        self.edges = np.linspace(0.0, 1.0, N_DEPTH_BINS + 1)
        self.resid_count = np.zeros(N_DEPTH_BINS)
        self.tsum = np.zeros(geom.n_pix)
        self.t_nat_mean = np.zeros(geom.seg_n)  # sum of the nights' true transmission on native samples
        self.max_depth = 0.0
        self.bins_all = np.empty((nn, geom.n_pix), dtype=np.intp)
        self._alpha0: FloatArray | None = None

    def chunk(self, sl: slice) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """Nights ``sl``: native ``T_true``, ``K T_true`` and ``K T_mismatch`` (None if unused)."""
        task, lsf = self.task, self.lsf
        t_true = _transmission(task.tau_true, task.scale_true[sl], task.state_true[sl] - 1)
        self.t_nat_mean += t_true.sum(axis=0)
        tconv = lsf(t_true)
        mconv = lsf(_transmission(task.tau_mismatch, task.scale_mismatch[sl], task.state_mismatch[sl] - 1)
                    ) if self.need_mism else None
        self.tsum += tconv.sum(axis=0)
        depth = depth_bins(tconv, self.edges, self.bins_all[sl], self.resid_count)
        self.max_depth = max(self.max_depth, depth)
        return t_true, tconv, mconv

    def alpha0(self) -> FloatArray:
        """The mismatched fit's start strengths (:func:`_alpha0`), once the chunks are done."""
        if self._alpha0 is None:
            nn = self.task.delta_obs.size
            self._alpha0 = _alpha0(self.task, self.t_nat_mean / max(nn, 1))
        return self._alpha0


class _Star:
    """One task's star over an order: shifted templates, observations and the CCFs' correlations."""

    def __init__(self, task: OrderTask, atm: _Atmosphere, ccf_names: list[str]) -> None:
        self.task = task
        lsf, h, nn = atm.lsf, task.step, task.delta_obs.size
        taps = shift_taps(task.spline_order)
        self.taps = taps
        d_rest = task.rapidity_injected / h
        self.j_lo = math.floor(min(task.delta_center.min() - task.window_samples, d_rest)) + int(taps[0]) - 2
        j_hi = math.floor(max(task.delta_center.max() + task.window_samples, d_rest)) + int(taps[-1]) + 2
        self.shifter = _Shifter(task, self.j_lo, j_hi)
        u = lsf(self.shifter.v)  # templates of integer shifts
        up = u - u.mean(axis=1, keepdims=True)
        self.gram = _gram_band(up, taps.size)
        # photon limit: the star at the injected velocity, no BC
        s0, ds0 = self.shifter(np.array([d_rest]), derivative=True)
        assert ds0 is not None
        self.f0, self.df0 = lsf(s0)[0], lsf(ds0)[0] / h
        self.obs_all = np.empty((nn, task.geom.n_pix))
        # correlations only with the shifts each chunk's CCF searches can reach (ccf_shift reads
        # a night's window, +-2 for its bracket, plus the spline taps; the rest stays NaN)
        self.corr = {name: np.full((nn, up.shape[0]), np.nan) for name in ccf_names}
        self.up_t = np.ascontiguousarray(up.T)
        self.n_shift = up.shape[0]
        lo = np.ceil(task.delta_center - task.window_samples).astype(np.int64)
        hi = np.floor(task.delta_center + task.window_samples).astype(np.int64)
        self.k_lo = lo - 2 + int(taps[0]) - self.j_lo
        self.k_hi = hi + 2 + int(taps[-1]) - self.j_lo + 1
        self.rng = (np.random.default_rng(np.random.SeedSequence(list(task.noise_seed))) if task.noise_snr > 0
                    else None)

    def chunk(self, sl: slice, atm: _Atmosphere, t_true: FloatArray, tconv: FloatArray,
              mconv: FloatArray | None, ccf_names: list[str], clock: _Clock) -> None:
        """Nights ``sl``: the observed spectra and their (divided) correlations with the templates."""
        task, lsf = self.task, atm.lsf
        no_fit = np.zeros(0, dtype=np.int64)
        q0, w, dw = self.shifter.taps_of(task.delta_obs[sl])
        st = shifted_blocks(self.shifter.v, q0, w, dw, t_true, task.tau_true, no_fit,
                            np.zeros((t_true.shape[0], 0)), no_fit, False)[:, 0]  # S(x - delta_obs) T_true
        obs = lsf(st)
        del st
        if self.rng is not None:
            obs = obs + self.rng.standard_normal(obs.shape) * np.sqrt(np.maximum(obs, 0.0)) / task.noise_snr
        self.obs_all[sl] = obs
        c0 = sl.start
        for name in ccf_names:
            clock(f"ccf:{name}")
            o = obs if name == "ccf_no_correction" else _divide(obs, tconv if name == "ccf_division"
                                                                else mconv)  # type: ignore[arg-type]
            for b0 in range(0, o.shape[0], _CORR_NIGHTS):  # each few nights' own shifts
                rows_b = slice(c0 + b0, c0 + min(b0 + _CORR_NIGHTS, o.shape[0]))
                u0, u1 = max(int(self.k_lo[rows_b].min()), 0), min(int(self.k_hi[rows_b].max()), self.n_shift)
                self.corr[name][rows_b, u0:u1] = o[b0: b0 + _CORR_NIGHTS] @ self.up_t[:, u0:u1]
        clock("observation")


def _run_orders(tasks: list[OrderTask], chunk: int, clock: _Clock, fm_start: str = "truth"
                ) -> list[OrderResult]:
    """Every task of one atmosphere (:func:`shares_atmosphere`): shared chunks, then each star's methods."""
    if fm_start not in ("truth", "ccf"):
        raise ValueError(f"fm_start={fm_start!r}: must be 'truth' or 'ccf'")
    clock("setup")
    lead = tasks[0]
    methods = lead.methods
    nn = lead.delta_obs.size
    fm: list[str] = [m for m in ("forward_model", "forward_model_mismatch") if m in methods]
    atm = _Atmosphere(lead, fm)
    need_true_div = "ccf_division" in methods or "forward_model" in methods
    ccf_names = [m for m in _CCF_NAMES if m in methods or (m == "ccf_division" and need_true_div)
                 or (m == "ccf_division_mismatch" and atm.need_mism)]
    stars = [_Star(task, atm, ccf_names) for task in tasks]
    clock("observation")
    # observations, their divisions and CCF correlations, in chunks of nights
    for c0 in range(0, nn, chunk):
        sl = slice(c0, min(c0 + chunk, nn))
        t_true, tconv, mconv = atm.chunk(sl)
        for star in stars:
            star.chunk(sl, atm, t_true, tconv, mconv, ccf_names, clock)
        del t_true, tconv, mconv
    return [_finish(star, atm, fm, ccf_names, chunk, clock, fm_start) for star in stars]


def _finish(star: _Star, atm: _Atmosphere, fm: list[str], ccf_names: list[str], chunk: int, clock: _Clock,
            fm_start: str) -> OrderResult:
    """One star's CCF peaks, forward-model fits and result, from its observations."""
    task, lsf, shifter = star.task, atm.lsf, star.shifter
    geom, h, nn, methods = task.geom, task.step, task.delta_obs.size, task.methods
    deltas = {m: np.full(nn, np.nan) for m in (*_CCF_NAMES, *fm)}
    edge_count = dict.fromkeys(_CCF_NAMES, 0)
    stats = {m: _FMStats() for m in fm}
    resid_sumsq = {m: np.zeros(N_DEPTH_BINS) for m in fm}
    tol_delta = _GN_TOL_V_M_S / (C_M_S * h)
    # CCF peaks: one vectorised root search per method and group of chunks (see _ccf_groups)
    for sel in _ccf_groups(task.delta_center, task.window_samples, chunk):
        for name in ccf_names:
            clock(f"ccf:{name}")
            d, edge = ccf_shift(star.corr[name][sel], star.gram, star.j_lo, task.delta_center[sel],
                                task.window_samples, task.spline_order)
            edge_count[name] += int(edge.sum())
            deltas[name][sel] = np.where(edge, np.nan, d)
    noiseless_truth = fm_start == "truth" and task.noise_snr == 0.0
    for name in fm:
        clock(f"fm:{name}")
        mism = name == "forward_model_mismatch"
        if fm_start == "ccf":  # a pipeline's start: the division CCF, alpha = 1
            ccf = deltas["ccf_division_mismatch" if mism else "ccf_division"]
            delta0, alpha0 = np.where(np.isfinite(ccf), ccf, task.delta_center), None
        else:  # the simulated shift, and the templates scaled to the true atmosphere
            delta0 = task.delta_obs.copy()
            alpha0 = atm.alpha0() if mism else None
        if alpha0 is not None:  # pilots first, the other nights from their optima
            group = task.state_true * (int(task.state_mismatch.max()) + 1) + task.state_mismatch
            d_fm, resid = _forward_model_in_waves(
                lsf, shifter, star.obs_all, task.tau_mismatch, task.scale_mismatch, task.state_mismatch,
                atm.fit[name], delta0, alpha0, task.scale_true, group, task.fm_max_iter, tol_delta,
                stats[name], clock=clock, stage=f"fm:{name}")
        else:
            d_fm, resid = _forward_model(
                lsf, shifter, star.obs_all, task.tau_mismatch if mism else task.tau_true,
                task.scale_mismatch if mism else task.scale_true,
                task.state_mismatch if mism else task.state_true, atm.fit[name], delta0, task.fm_max_iter,
                tol_delta, stats[name], chord_first=not mism, clock=clock, stage=f"fm:{name}",
                exact_start=not mism and noiseless_truth,
                # the noise-free observation is the perfect model at its start (the simulated shift)
                obs_is_start_model=not mism and noiseless_truth)
        deltas[name][:] = d_fm
        binned_sumsq(resid, atm.bins_all, chunk, resid_sumsq[name])

    clock(None)
    issues: list[tuple[str, str, int]] = []
    for name in _CCF_NAMES:
        if name in methods and edge_count[name]:
            issues.append((name, "ccf_window_edge", edge_count[name]))
    for name, fm_stats in stats.items():
        if fm_stats.unconverged:
            issues.append((name, "fm_not_converged", fm_stats.unconverged))
        if fm_stats.out_of_window:
            issues.append((name, "fm_left_window", fm_stats.out_of_window))
    tmean = atm.tsum / max(nn, 1)
    photon = {
        "none": photon_sigma_snr1(star.f0, star.df0),
        "T": photon_sigma_snr1(star.f0, star.df0, tmean),
        "T2": photon_sigma_snr1(star.f0, star.df0, tmean * tmean),
    }
    rv = {name: _rv_error((deltas[name] - task.delta_bc) * h, task.rapidity_injected) for name in methods}
    return OrderResult(
        index=geom.index, rv_m_s=rv, photon_sigma_snr1_m_s=photon, max_depth=atm.max_depth,
        species_max_depth=atm.depth_true.copy(), fitted={m: f.copy() for m, f in atm.fit.items()},
        resid_sumsq=resid_sumsq, resid_count=atm.resid_count.copy(),
        fm_iterations={m: st.iterations for m, st in stats.items()}, n_pix=geom.n_pix,
        issues=tuple(issues),
    )


def _alpha0(task: OrderTask, t_mean: FloatArray) -> FloatArray:
    """Starting strengths of the mismatched fit: each species' template scaled to the truth.

    ``alpha_s = a_true,s <w tau_true,s tau_mis,s> / (a_mis,s <w tau_mis,s^2>)`` over the native
    samples, ``w`` the order's mean true transmission (where light gets through), per night
    from its months' tables and strengths.  Only a start: the fit's optimum does not
    depend on it (tested), it saves iterations where the templates differ.
    """
    nn, ns = task.delta_obs.size, task.tau_true.shape[1]
    out = np.ones((nn, ns))
    for mt in np.unique(task.state_true):
        tt = task.tau_true[mt - 1].astype(np.float64)
        for mm in np.unique(task.state_mismatch):
            sel = (task.state_true == mt) & (task.state_mismatch == mm)
            if not sel.any():
                continue
            tm = task.tau_mismatch[mm - 1].astype(np.float64)
            num = np.einsum("si,si,i->s", tt, tm, t_mean)
            den = np.einsum("si,si,i->s", tm, tm, t_mean)
            ratio = np.divide(num, den, out=np.ones(ns), where=den > 0.0)
            s_m = task.scale_mismatch[sel]
            out[sel] = np.divide(task.scale_true[sel] * ratio, s_m, out=np.ones_like(s_m), where=s_m > 0.0)
    return out


def _divide(obs: FloatArray, tconv: FloatArray) -> FloatArray:
    """Telluric division; pixels whose convolved transmission underflows carry no photons.

    Both ``K[S T]`` and ``K[T]`` are sums of positive terms, so their ratio keeps full
    precision down to the smallest normal numbers; where ``K[T] < 1e-300`` (a saturated
    band, no light at all) the pixel is set to the continuum, 1 (no information).
    """
    return np.divide(obs, tconv, out=np.ones_like(obs), where=tconv > 1e-300)


def _rv_error(x: FloatArray, rapidity_injected: float) -> FloatArray:
    """Measured minus injected velocity (m/s) from star-frame rapidities.

    ``v = c tanh(x)``; the difference is formed as ``c sinh(x - x0) / (cosh x cosh x0)``
    (= c (tanh x - tanh x0)) so tiny errors keep full precision.
    """
    dx = x - rapidity_injected
    return C_M_S * np.sinh(dx) / (np.cosh(x) * math.cosh(rapidity_injected))
