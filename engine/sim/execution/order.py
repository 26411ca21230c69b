"""The unit of work: one order x all nights, every method (pure, picklable).

:func:`run_order` takes an :class:`~engine.sim.execution.task.OrderTask` (plain arrays
and numbers, no file handles) and returns an :class:`~engine.sim.execution.task.OrderResult`;
:func:`run_order_group` runs the tasks of one order that read one atmosphere (the
study's two stars) with the atmosphere's work done once.  The native-resolution hot
loops are compiled kernels (:mod:`engine.sim.methods._kernels`);
``bench/_reference_core.py`` keeps the plain numpy version this code must equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from engine.constants import C_M_S
from engine.sim.execution.process import keep_freed_memory
from engine.sim.execution.task import N_DEPTH_BINS, FloatArray, OrderResult, OrderTask, TauArray
from engine.sim.methods._kernels import (
    binned_sumsq,
    depth_bins,
    shifted_blocks,
)
from engine.sim.methods.ccf import _CORR_NIGHTS, _ccf_groups, _gram_band, ccf_shift
from engine.sim.methods.forward_model import (
    _GN_TOL_V_M_S,
    _MIN_FIT_DEPTH,
    _Clock,
    _FMStats,
    _forward_model,
    _forward_model_in_waves,
)
from engine.sim.methods.photon import photon_sigma_snr1
from engine.sim.methods.shift import _Shifter, _transmission
from engine.sim.setup.orders import BandedLSF, shift_taps

__all__ = ["OrderGroup", "run_order", "run_order_group", "shares_atmosphere"]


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


_CCF_NAMES = ("ccf_no_correction", "ccf_division", "ccf_division_mismatch")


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
    def same(x: NDArray[np.generic], y: NDArray[np.generic]) -> bool:
        return x is y or (x.dtype == y.dtype and np.array_equal(x, y))

    def geom(t: OrderTask) -> tuple[float | int, ...]:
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
