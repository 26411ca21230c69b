"""Run a simulation: nights, per-order tasks (process pool), assembly of the result."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import spline_filter1d

from engine._version import __version__
from engine.constants import C_KM_S
from engine.sim.config import SimulationConfig
from engine.sim.execution.executors import LocalExecutor, OrderExecutor
from engine.sim.execution.order import OrderGroup, shares_atmosphere
from engine.sim.execution.process import keep_freed_memory
from engine.sim.execution.task import N_DEPTH_BINS, OrderResult, OrderTask
from engine.sim.inputs.pwv import mismatch_pwv_mm
from engine.sim.inputs.types import SimulationInputs, SiteTemplates, input_margin_km_s
from engine.sim.result import SimulationResult
from engine.sim.setup.nights import STREAMS, Nights, make_nights
from engine.sim.setup.orders import order_edges_nm, order_geometry, rapidity, shift_taps

__all__ = [
    "PREFILTER_PAD", "Progress", "RunSpec", "assemble", "build_groups", "build_tasks", "order_range_nm",
    "order_stream", "run_orders", "run_simulation",
]

#: progress(stage, fraction 0..1, message)
Progress = Callable[[str, float, str], None]

FloatArray = NDArray[np.float64]


def _scales(nights: Nights, site: SiteTemplates, species: tuple[str, ...],
            pwv_mm: FloatArray | None = None) -> FloatArray:
    """``a_ns``: airmass for dry species, airmass x PWV / PWV_ref(month) for water (PWV: the
    night's, or ``pwv_mm``: the mismatched site's own, :mod:`engine.sim.inputs.pwv`)."""
    a = np.repeat(nights.airmass[:, None], len(species), axis=1)
    if "h2o" in species:
        ref = np.asarray(site.pwv_ref_mm)[nights.month - 1]
        a[:, species.index("h2o")] *= (nights.pwv_mm if pwv_mm is None else pwv_mm) / ref
    return a


def _tau_block(site: SiteTemplates, species: tuple[str, ...], start: int, n: int
               ) -> tuple[NDArray[np.float32 | np.float64], NDArray[np.int64]]:
    """Distinct monthly optical-depth states of a native segment and each month's state.

    Returns ``tau`` of shape (n_states, n_species, n) (zeros for absent species; the
    inputs' dtype, float32 from products) and ``state[month - 1]``.  Months sharing one
    state (analytic inputs) are sent once, so a task pickles 12x less.
    """
    sl = slice(start - site.grid.start, start - site.grid.start + n)
    if sl.start < 0 or sl.stop > site.grid.n:
        raise ValueError(f"telluric grid of {site.site} does not cover native samples {start}..{start + n}")
    ids: dict[int, int] = {}
    state = np.empty(12, dtype=np.int64)
    for m in range(12):
        state[m] = ids.setdefault(id(site.tau[m]), len(ids))
    firsts = [next(m for m in range(12) if state[m] == k) for k in range(len(ids))]
    dtype = np.result_type(*[a.dtype for a in site.tau[0].values()]) if site.tau[0] else np.float64
    out = np.zeros((len(ids), len(species), n), dtype=dtype)
    for k, m in enumerate(firsts):
        for j, sp in enumerate(species):
            arr = site.tau[m].get(sp)
            if arr is not None:
                out[k, j] = arr[sl]
    return out, state


#: samples of stellar spectrum beyond an order's coefficient window that enter its spline
#: prefilter (the quintic B-spline prefilter's influence decays as 0.43^k: 1e-15 at 40)
PREFILTER_PAD = 40


def order_stream(min_nm: float, max_nm: float) -> int:
    """A random-stream id of one order, from its edges (not its index in a coverage)."""
    blob = f"{SimulationConfig.round_nm(min_nm)!r}:{SimulationConfig.round_nm(max_nm)!r}".encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:8], "little")


def build_tasks(config: SimulationConfig, inputs: SimulationInputs, nights: Nights,
                orders: Sequence[int] | None = None) -> Iterator[OrderTask]:
    """The per-order tasks of a simulation, lazily (each holds only its order's arrays).

    ``orders``: the indices to build (default all).  Each task depends only on its own
    order: its spline coefficients are prefiltered over the order's own window (plus
    :data:`PREFILTER_PAD` samples), its noise stream comes from its edges, so an order's
    result is the same whichever other orders run with it.
    """
    keep_freed_memory()  # each task's ~5 MB of arrays reuses the memory of the tasks already sent
    h = inputs.star_grid.step
    species = tuple(config.species)
    scale_t = _scales(nights, inputs.true, species)
    scale_m = _scales(nights, inputs.mismatch, species,
                      mismatch_pwv_mm(config, nights.month, nights.pwv_mm, inputs))
    rap_inj = float(rapidity(config.injected_rv_m_s / 1e3))
    rap_bc = rapidity(nights.bc_km_s)
    delta_bc = rap_bc / h
    delta_obs = (rap_inj + rap_bc) / h
    delta_center = delta_obs.copy()  # BC plus the known systemic velocity
    window = config.ccf_window_km_s / (C_KM_S * h)
    star_flux = np.asarray(inputs.star_flux, dtype=np.float64)
    taps = shift_taps(config.shift_spline_order)
    edges = order_edges_nm(config.min_nm, config.max_nm, config.n_orders, config.order_edges_nm)
    pad = 8
    d_rest = rap_inj / h  # the photon limit uses the star without BC
    j_lo = math.floor(min(delta_center.min() - window, d_rest)) - pad
    j_hi = math.ceil(max(delta_center.max() + window, d_rest)) + pad
    for i in (range(config.n_orders) if orders is None else orders):
        geom = order_geometry(i, float(edges[i]), float(edges[i + 1]), config.resolving_power,
                              config.sampling_px_per_resel, h, config.lsf_truncation_sigma)
        c0 = geom.seg_start - j_hi - int(taps.max()) - pad
        c1 = geom.seg_start + geom.seg_n - j_lo - int(taps.min()) + pad
        s0 = c0 - inputs.star_grid.start
        s1 = c1 - inputs.star_grid.start
        if s0 - PREFILTER_PAD < 0 or s1 + PREFILTER_PAD > inputs.star_grid.n:
            raise ValueError(f"order {i}: the stellar grid does not reach the shifted order; "
                             "widen the inputs")
        coef = spline_filter1d(star_flux[s0 - PREFILTER_PAD:s1 + PREFILTER_PAD],
                               order=config.shift_spline_order, mode="mirror")[PREFILTER_PAD:-PREFILTER_PAD]
        tau_t, state_t = _tau_block(inputs.true, species, geom.seg_start, geom.seg_n)
        tau_m, state_m = _tau_block(inputs.mismatch, species, geom.seg_start, geom.seg_n)
        yield OrderTask(
            geom=geom, step=h, spline_order=config.shift_spline_order,
            truncation_sigma=config.lsf_truncation_sigma, coef_start=c0,
            coef=np.ascontiguousarray(coef), species=species,
            tau_true=tau_t, tau_mismatch=tau_m, state_true=state_t[nights.month - 1] + 1,
            state_mismatch=state_m[nights.month - 1] + 1,
            scale_true=scale_t, scale_mismatch=scale_m, month=np.asarray(nights.month),
            delta_obs=delta_obs, delta_bc=delta_bc, delta_center=delta_center,
            rapidity_injected=rap_inj, window_samples=window, methods=tuple(config.methods),
            microtelluric_depth=config.microtelluric_depth, fit_microtellurics=config.fit_microtellurics,
            fm_max_iter=config.fm_max_iter, noise_snr=config.photon_noise_snr,
            noise_seed=(int(config.seed), STREAMS["noise"],
                        order_stream(float(edges[i]), float(edges[i + 1]))),
        )


#: one run of :func:`build_groups`: a configuration, its inputs and nights, the orders to build
RunSpec = tuple[SimulationConfig, SimulationInputs, Nights, Sequence[int]]


def build_groups(runs: Sequence[RunSpec]) -> Iterator[tuple[OrderGroup, tuple[int, ...]]]:
    """The tasks of several runs, the tasks of one order through one atmosphere in one group.

    Yields, lazily and in wavelength order, each :class:`~engine.sim.execution.order.OrderGroup` and,
    per task, the position of its run in ``runs``.  Tasks of the runs' orders with equal
    edges that read the same atmosphere (:func:`engine.sim.execution.order.shares_atmosphere`: e.g.
    two stars of a study, same sites, nights and methods) share a group; the others are
    groups of one.  Runs whose inputs hold the same site templates (the study's stars,
    :func:`engine.sim.inputs.products.load_inputs` shares them) give their tasks the first task's
    optical-depth arrays, which are then compared by identity and sent once per group.
    """
    gens = [build_tasks(cfg, inputs, nights, orders) for cfg, inputs, nights, orders in runs]
    heads = [next(g, None) for g in gens]

    def edges(t: OrderTask) -> tuple[float, float]:
        return t.geom.min_nm, t.geom.max_nm

    while True:
        live = [k for k, t in enumerate(heads) if t is not None]
        if not live:
            return
        here = min(edges(t) for t in heads if t is not None)
        todo = [k for k in live if edges(heads[k]) == here]  # type: ignore[arg-type]
        while todo:
            lead_k, lead = todo[0], heads[todo[0]]
            assert lead is not None
            members, rest = [(lead_k, lead)], []
            for k in todo[1:]:
                t = heads[k]
                assert t is not None
                a, b = runs[lead_k][1], runs[k][1]
                if (a.true is b.true and a.mismatch is b.mismatch and t.species == lead.species
                        and (t.geom.seg_start, t.geom.seg_n) == (lead.geom.seg_start, lead.geom.seg_n)):
                    # the same slices of the same templates: the lead's arrays (compared, sent once)
                    t = dataclasses.replace(t, tau_true=lead.tau_true, tau_mismatch=lead.tau_mismatch)
                if shares_atmosphere(lead, t):
                    members.append((k, t))
                else:
                    rest.append(k)
            yield OrderGroup(tuple(t for _, t in members)), tuple(k for k, _ in members)
            todo = rest
        for k in live:
            if edges(heads[k]) == here:  # type: ignore[arg-type]
                heads[k] = next(gens[k], None)


_ISSUE_TEXT = {
    "ccf_window_edge": "CCF peak on the edge of the search window (RV error beyond "
                       "+-{w} km/s; set to NaN)",
    "fm_left_window": "forward-model fit left the +-{w} km/s search window (NaN)",
    "fm_not_converged": "Gauss-Newton not converged after fm_max_iter={it} (last iterate kept)",
}


def _summarise_issues(results: list[OrderResult], config: SimulationConfig) -> tuple[str, ...]:
    """One warning per (method, kind): how many night-orders, in which orders."""
    groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for r in results:
        for method, kind, n in r.issues:
            groups.setdefault((method, kind), []).append((r.index, n))
    out = []
    for (method, kind), hits in sorted(groups.items()):
        orders = [i for i, _ in hits]
        shown = ", ".join(str(i) for i in orders[:10]) + (", ..." if len(orders) > 10 else "")
        text = _ISSUE_TEXT[kind].format(w=config.ccf_window_km_s, it=config.fm_max_iter)
        out.append(f"{method}: {text} on {sum(n for _, n in hits)} night-orders in {len(orders)} "
                   f"orders ({shown})")
    return tuple(out)


def run_simulation(
    config: SimulationConfig,
    inputs: SimulationInputs,
    *,
    progress: Progress | None = None,
    workers: int = 1,
    orders: Sequence[int] | None = None,
    executor: OrderExecutor | None = None,
) -> SimulationResult:
    """Simulate a year of nightly observations and measure RVs with every method.

    Parameters
    ----------
    config : SimulationConfig
        The physics.
    inputs : SimulationInputs
        Star, telluric templates and PWV climatology (:func:`load_inputs` or
        :func:`analytic_inputs`), covering the orders asked for.
    progress : callable, optional
        ``progress(stage, fraction, message)``; stages ``"nights"``, ``"orders"``, ``"assemble"``.
    workers : int
        Processes running the per-order tasks (1: in this process).  An execution
        knob: it never changes the result (bit-identical) nor the cache key.
    orders : sequence of int, optional
        Only these order indices (default all): the result holds just them, with the
        same values as in the whole simulation.
    executor : OrderExecutor, optional
        Where the per-order tasks run (:mod:`engine.sim.execution.executors`): default
        ``LocalExecutor(workers)``; a ``DaskExecutor`` runs them on a cluster.  Also
        an execution knob (bit-identical results, same key).

    Returns
    -------
    SimulationResult

    Raises
    ------
    engine.sim.inputs.types.InputsError
        The inputs do not cover the range plus the velocity margins.
    """
    if progress:
        progress("nights", 0.0, f"{config.n_nights} nights")
    nights = make_nights(config, inputs)
    results = run_orders(config, inputs, nights, orders, progress=progress, workers=workers,
                         executor=executor)
    if progress:
        progress("assemble", 1.0, "assembling result")
    return assemble(config, nights, results, inputs.checksums, inputs.description)


def order_range_nm(config: SimulationConfig, orders: Sequence[int] | None) -> tuple[float, float]:
    """The wavelengths spanned by some orders of ``config`` (default all)."""
    if orders is None:
        return config.min_nm, config.max_nm
    edges = order_edges_nm(config.min_nm, config.max_nm, config.n_orders, config.order_edges_nm)
    return float(edges[min(orders)]), float(edges[max(orders) + 1])


def run_orders(
    config: SimulationConfig,
    inputs: SimulationInputs,
    nights: Nights,
    orders: Sequence[int] | None = None,
    *,
    progress: Progress | None = None,
    workers: int = 1,
    executor: OrderExecutor | None = None,
    on_result: Callable[[OrderResult], None] | None = None,
) -> list[OrderResult]:
    """The per-order results of ``orders`` (default all), sorted by index.

    ``on_result(r)`` is called in this process as each order finishes (e.g. to store it).
    """
    if workers < 1:
        raise ValueError(f"workers={workers}: must be >= 1")
    idx = list(range(config.n_orders)) if orders is None else sorted(set(int(i) for i in orders))
    if not idx:
        return []
    if idx[0] < 0 or idx[-1] >= config.n_orders:
        raise ValueError(f"orders {idx[0]}..{idx[-1]}: the configuration has orders 0..{config.n_orders - 1}")
    inputs.check_covers(*order_range_nm(config, idx), input_margin_km_s(config) - 10.0)
    tasks = build_tasks(config, inputs, nights, idx)
    executor = executor if executor is not None else LocalExecutor(workers)
    return sorted(executor.run(tasks, len(idx), progress, on_result), key=lambda r: r.index)


def assemble(
    config: SimulationConfig,
    nights: Nights,
    results: Sequence[OrderResult],
    checksums: Mapping[str, str],
    description: str,
) -> SimulationResult:
    """A :class:`SimulationResult` from per-order results (all orders, or some of them)."""
    results = sorted(results, key=lambda r: r.index)
    edges = order_edges_nm(config.min_nm, config.max_nm, config.n_orders, config.order_edges_nm)
    index = np.array([r.index for r in results], dtype=np.int64)
    lo, hi = edges[index].copy(), edges[index + 1].copy()
    center = np.sqrt(lo * hi)
    n = len(nights.day)
    rv = {m: (np.stack([r.rv_m_s[m] for r in results], axis=1) if results else np.zeros((n, 0)))
          for m in config.methods}
    ph = {w: np.array([r.photon_sigma_snr1_m_s[w] for r in results], dtype=np.float64)
          for w in ("none", "T", "T2")}
    n_sp = len(config.species)
    extras: dict[str, NDArray[Any]] = {
        "order_index": index,
        "max_telluric_depth": np.array([r.max_depth for r in results], dtype=np.float64),
        "species_max_depth": (np.stack([r.species_max_depth for r in results]) if results
                              else np.zeros((0, n_sp))),
        "photon_sigma_snr1_star_m_s": ph["none"],
        "photon_sigma_snr1_T_m_s": ph["T"],
        "photon_sigma_snr1_T2_m_s": ph["T2"],
        "resid_depth_edges": np.linspace(0.0, 1.0, N_DEPTH_BINS + 1),
        "resid_count": (np.stack([r.resid_count for r in results]) if results
                        else np.zeros((0, N_DEPTH_BINS))),
        "hour_angle_h": np.asarray(nights.hour_angle_h),
        "pixels_per_order": np.array([r.n_pix for r in results], dtype=np.int64),
    }
    for m in ("forward_model", "forward_model_mismatch"):
        if m in config.methods and results:
            extras[f"resid_sumsq__{m}"] = np.stack([r.resid_sumsq[m] for r in results])
            extras[f"fitted__{m}"] = np.stack([r.fitted[m] for r in results])
            extras[f"fm_iterations__{m}"] = np.array([r.fm_iterations[m] for r in results])
    warn = _summarise_issues(list(results), config)
    provenance = {
        "engine_version": __version__,
        "data": dict(checksums),
        "inputs": description,
        "seed": int(config.seed),
        "random_streams": dict(STREAMS),
        "frame": "detector fixed in the observatory frame; star shifted by rapidity(v_inj) + rapidity(BC)",
        "species": list(config.species),
    }  # deterministic: execution details (workers, timings) stay out, so equal keys give equal results
    key = config.key(checksums)
    arrays: list[NDArray[Any]] = [lo, hi, center, ph[config.photon_telluric_weighting], *rv.values(),
                                  *extras.values()]
    for a in arrays:
        a.setflags(write=False)
    return SimulationResult(
        config=config, key=key, order_min_nm=lo, order_max_nm=hi, order_center_nm=center,
        photon_sigma_snr1_m_s=ph[config.photon_telluric_weighting],
        night_day=np.asarray(nights.day), night_month=np.asarray(nights.month),
        airmass=np.asarray(nights.airmass), pwv_mm=np.asarray(nights.pwv_mm),
        bc_km_s=np.asarray(nights.bc_km_s), rv_m_s=rv, extras=extras, provenance=provenance,
        warnings=warn,
    )
