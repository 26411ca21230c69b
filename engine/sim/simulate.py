"""Simulations through the cache: the content address, ``simulate``, ``simulate_many``, cached lookups.

:func:`simulate` answers from the whole-simulation file, else assembles the per-order
cache's entries and computes only the missing orders (through an executor); every
order it computes is stored as it finishes.  :func:`simulate_many` does the same for
several simulations at once, each order of those that read one atmosphere being one
unit of work.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence

from engine.data.layout import DataDir
from engine.sim.cache import OrderCache, ResultCache
from engine.sim.config import SimulationConfig
from engine.sim.execution.executors import OrderExecutor
from engine.sim.execution.order import OrderGroup
from engine.sim.execution.task import OrderResult
from engine.sim.inputs.products import as_source
from engine.sim.inputs.types import InputsSource, SimulationInputs
from engine.sim.result import SimulationResult
from engine.sim.setup.nights import Nights
from engine.sim.setup.orders import order_edges_nm

__all__ = ["assembled_result", "cached_result", "simulate", "simulate_many", "simulation_key"]


def simulation_key(config: SimulationConfig, source: InputsSource | DataDir | SimulationInputs) -> str:
    """The content address of ``config``'s result: the one key function of the project.

    ``config.key(source.checksums(config))``: the canonical physics, the checksums of
    the data the configuration reads (product sha256s, or what supplied inputs carry)
    and the engine version.  The CLI, the service (and its worker processes) and the
    study all call this; execution knobs never enter it.
    """
    return config.key(as_source(source).checksums(config))


def simulate(
    config: SimulationConfig,
    source: InputsSource | DataDir | SimulationInputs,
    *,
    cache: ResultCache | None = None,
    progress: Callable[[str, float, str], None] | None = None,
    workers: int = 1,
    orders: Sequence[int] | None = None,
    executor: OrderExecutor | None = None,
) -> SimulationResult:
    """The result of ``config`` (or of some of its orders): cached orders reused, the rest computed.

    Parameters
    ----------
    config : SimulationConfig
    source : InputsSource, DataDir or SimulationInputs
        Where the inputs come from (:func:`engine.sim.inputs.products.as_source`): a data
        directory's built products, inputs already in memory, or any source.
    cache : ResultCache, optional
        Whole results and per-order entries.  Without it everything is computed.
    progress : callable, optional
        ``progress(stage, fraction, message)``; stage ``"cache"`` reports a hit.
    workers : int
        Processes for the per-order tasks (not part of any key).
    orders : sequence of int, optional
        Only these orders (indices into ``config``'s orders); the result then holds just
        them, with the values they have in the whole simulation.  Default: every order
        (and the whole result is stored too).
    executor : engine.sim.execution.executors.OrderExecutor, optional
        Where the per-order tasks run (default ``LocalExecutor(workers)``; not part of any key).

    Raises
    ------
    RuntimeError
        The inputs carry other checksums than the source announced (a source bug).
    """
    return _simulate_all([_Want(config, as_source(source), orders, progress)], cache, workers, executor)[0]


def simulate_many(
    configs: Sequence[SimulationConfig],
    sources: Sequence[InputsSource | DataDir | SimulationInputs],
    *,
    cache: ResultCache | None = None,
    progress: Sequence[Callable[[str, float, str], None] | None] | None = None,
    workers: int = 1,
    executor: OrderExecutor | None = None,
) -> list[SimulationResult]:
    """:func:`simulate` of several whole simulations at once, each order's shared work done once.

    The orders still to compute run as :class:`~engine.sim.execution.order.OrderGroup` s
    (:func:`engine.sim.execution.plan.build_groups`): an order that two configurations see
    through the same atmosphere (a study's stars: same sites, nights, coverage and
    methods) is one unit of work, whose transmissions, convolutions and depth bins
    are computed once (:func:`engine.sim.execution.order.run_order_group`, ~18 % less for the
    second star).  Every result, order and cache entry is the same, bit for bit, as
    :func:`simulate` of each configuration alone; cached orders and whole results are
    reused the same way.  ``progress[k]`` reports configuration ``k``'s stages.
    """
    if len(configs) != len(sources) or (progress is not None and len(progress) != len(configs)):
        raise ValueError(f"simulate_many: {len(configs)} configurations, {len(sources)} sources, "
                         f"{'no' if progress is None else len(progress)} progress callbacks: one of each per "
                         "configuration")
    tell = progress if progress is not None else [None] * len(configs)
    wants = [_Want(c, as_source(s), None, p) for c, s, p in zip(configs, sources, tell, strict=True)]
    return _simulate_all(wants, cache, workers, executor)


@dataclasses.dataclass
class _Want:
    """One simulation asked of :func:`_simulate_all`, and its state there."""

    config: SimulationConfig
    source: InputsSource
    orders: Sequence[int] | None
    progress: Callable[[str, float, str], None] | None
    got: dict[int, OrderResult] = dataclasses.field(default_factory=dict)
    okeys: dict[int, str] = dataclasses.field(default_factory=dict)  # order index -> order key
    result: SimulationResult | None = None

    def tell(self, stage: str, fraction: float, message: str) -> None:
        if self.progress is not None:
            self.progress(stage, fraction, message)

    @property
    def idx(self) -> list[int]:
        n = self.config.n_orders
        return list(range(n)) if self.orders is None else sorted(set(int(i) for i in self.orders))


def _simulate_all(wants: list[_Want], cache: ResultCache | None, workers: int,
                  executor: OrderExecutor | None) -> list[SimulationResult]:
    """Every wanted result: cache hits, then the missing orders of all of them, grouped."""
    from engine.sim.execution.plan import assemble, order_range_nm
    from engine.sim.setup.nights import make_nights

    checksums = [dict(w.source.checksums(w.config)) for w in wants]
    keys = [w.config.key(c) for w, c in zip(wants, checksums, strict=True)]
    if cache is None:
        runs = []
        for w, key in zip(wants, keys, strict=True):
            lo, hi = order_range_nm(w.config, w.orders)
            inputs = _load(w, lo, hi, executor)
            _check_checksums(key, w.config, inputs)
            w.tell("nights", 0.0, f"{w.config.n_nights} nights")
            runs.append((w, inputs, make_nights(w.config, inputs), w.idx))
        _run_groups(runs, workers, executor, None)
        for w, inputs, nights, idx in runs:
            w.tell("assemble", 1.0, "assembling result")
            w.result = assemble(w.config, nights, [w.got[i] for i in idx], inputs.checksums,
                                inputs.description)
        return [w.result for w in wants if w.result is not None]
    shared: list[tuple[Nights, str] | None] = []
    for w, c, key in zip(wants, checksums, keys, strict=True):
        if (hit := cached_result(w.config, c, cache, w.orders)) is not None:
            w.tell("cache", 1.0, f"cached result {key}")
            w.result = hit
        edges = order_edges_nm(w.config.min_nm, w.config.max_nm, w.config.n_orders, w.config.order_edges_nm)
        if w.result is None:
            w.okeys = {i: w.config.order_key(float(edges[i]), float(edges[i + 1]), c) for i in w.idx}
            w.got = {i: r for i in w.idx if (r := cache.orders.get(w.okeys[i], i)) is not None}
        shared.append(cache.orders.get_nights(w.config.nights_key(c)) if w.result is None else None)
    open_ = [k for k, w in enumerate(wants) if w.result is None]

    def pending(k: int) -> list[int]:
        return [i for i in wants[k].idx if i not in wants[k].got]

    while any(pending(k) or shared[k] is None for k in open_):
        claim = sorted({wants[k].okeys[i] for k in open_ for i in pending(k)})
        with cache.orders.claim(claim) as claimed_keys:
            claimed = set(claimed_keys)
            runs = []
            for k in open_:
                w = wants[k]
                mine = [i for i in pending(k) if w.okeys[i] in claimed]
                for i in mine:  # finished by another process since we looked
                    if (r := cache.orders.get(w.okeys[i], i)) is not None:
                        w.got[i] = r
                mine = [i for i in mine if i not in w.got]
                if not mine and shared[k] is not None:
                    continue
                lo, hi = order_range_nm(w.config, mine or w.idx[:1])
                w.tell("inputs", 0.0, f"loading inputs for {len(mine)} orders ({lo:.1f}-{hi:.1f} nm)")
                inputs = _load(w, lo, hi, executor)
                _check_checksums(keys[k], w.config, inputs)
                w.tell("nights", 0.0, f"{w.config.n_nights} nights")
                nights = make_nights(w.config, inputs)
                if shared[k] is None:
                    cache.orders.put_nights(w.config.nights_key(checksums[k]), nights, inputs.description)
                    shared[k] = (nights, inputs.description)
                runs.append((w, inputs, nights, mine))
            _run_groups(runs, workers, executor, cache.orders)
        for k in open_:  # computed by another process right now: wait, then read
            w = wants[k]
            for i in pending(k):
                cache.orders.wait(w.okeys[i])
                if (r := cache.orders.get(w.okeys[i], i)) is not None:
                    w.got[i] = r
        # an owner that died left its orders to us: the loop claims them
    for k in open_:
        w, sk = wants[k], shared[k]
        assert sk is not None
        cache.put_manifest(w.config, checksums[k])  # only once its orders exist: the views then show them
        w.tell("assemble", 1.0, "assembling result")
        w.result = assemble(w.config, sk[0], [w.got[i] for i in w.idx], checksums[k], sk[1])
        if w.orders is None:
            cache.put(w.result)
    return [w.result for w in wants if w.result is not None]


def _load(w: _Want, lo: float, hi: float, executor: OrderExecutor | None = None) -> SimulationInputs:
    """``w.source.load`` of ``[lo, hi]``, after its ``prepare`` where the source has one: what it
    builds on first use (a new site's telluric windows, an on-demand star's segments,
    :meth:`engine.sim.inputs.products.ProductInputs.prepare`), with progress."""
    prepare = getattr(w.source, "prepare", None)
    if prepare is not None:  # on the orders' cluster where they run on one (a Dask executor's task pool)
        task_pool = getattr(executor, "task_pool", None)
        prepare(w.config, lo, hi, progress=w.tell, pool=None if task_pool is None else task_pool())
    return w.source.load(w.config, min_nm=lo, max_nm=hi)


def _run_groups(runs: list[tuple[_Want, SimulationInputs, Nights, list[int]]], workers: int,
                executor: OrderExecutor | None, store: OrderCache | None) -> None:
    """The orders of ``runs`` as groups (:func:`engine.sim.execution.plan.build_groups`) on the executor.

    Each result goes to its run's ``got`` (and to ``store`` under its order key) as it
    arrives; each run reports ``orders k/n`` of its own orders.
    """
    from engine.sim.execution.executors import LocalExecutor
    from engine.sim.execution.plan import build_groups, order_range_nm
    from engine.sim.inputs.types import input_margin_km_s

    runs = [r for r in runs if r[3]]
    if not runs:
        return
    for w, inputs, _, idx in runs:
        if idx[0] < 0 or idx[-1] >= w.config.n_orders:
            raise ValueError(f"orders {idx[0]}..{idx[-1]}: the configuration has orders "
                             f"0..{w.config.n_orders - 1}")
        inputs.check_covers(*order_range_nm(w.config, idx), input_margin_km_s(w.config) - 10.0)
    members: list[tuple[int, ...]] = []  # each group's runs, by tag

    def groups() -> Iterator[OrderGroup]:
        for tag, (g, of) in enumerate(build_groups([(w.config, inp, n, idx) for w, inp, n, idx in runs])):
            members.append(of)
            yield dataclasses.replace(g, tag=tag)

    done = [0] * len(runs)
    for w, _, _, idx in runs:
        w.tell("orders", 0.0, f"0/{len(idx)} orders")

    def arrived(tagged: tuple[int, tuple[OrderResult, ...]]) -> None:
        tag, results = tagged
        for k, r in zip(members[tag], results, strict=True):
            w, _, _, idx = runs[k]
            if store is not None:
                store.put(w.okeys[r.index], r)
            w.got[r.index] = r
            done[k] += 1
            w.tell("orders", done[k] / len(idx), f"{done[k]}/{len(idx)} orders")

    ex = executor if executor is not None else LocalExecutor(workers)
    ex.run_groups(groups(), max(len(idx) for *_, idx in runs), None, arrived)


def assembled_result(key: str, cache: ResultCache) -> SimulationResult | None:
    """Simulation ``key`` as far as it was computed: the whole file, else its cached orders.

    A budget of some ranges computes only their orders; the simulation's own views
    (``/v1/simulations/{id}``, figures) then show the orders computed so far
    (``extras["order_index"]`` says which).  ``None`` when nothing of it is cached.
    """
    whole = cache.get(key)
    if whole is not None:
        return whole
    known = cache.manifest(key)
    if known is None:
        return None
    config, checksums = known
    edges = order_edges_nm(config.min_nm, config.max_nm, config.n_orders, config.order_edges_nm)
    have = [i for i in range(config.n_orders)
            if cache.orders.contains(config.order_key(float(edges[i]), float(edges[i + 1]), checksums))]
    return cached_result(config, checksums, cache, have) if have else None


def cached_result(config: SimulationConfig, checksums: Mapping[str, str], cache: ResultCache,
                  orders: Sequence[int] | None = None) -> SimulationResult | None:
    """The result of ``config`` (or of some of its orders) if the cache holds it, else ``None``.

    A whole-simulation file answers any subset; otherwise every asked order and the
    shared nights must be present (then they are assembled; nothing is computed).
    """
    from engine.sim.execution.plan import assemble

    key = config.key(checksums)
    whole = cache.get(key)
    if whole is not None:
        return whole
    idx = list(range(config.n_orders)) if orders is None else sorted(set(int(i) for i in orders))
    shared = cache.orders.get_nights(config.nights_key(checksums))
    if shared is None:
        return None
    edges = order_edges_nm(config.min_nm, config.max_nm, config.n_orders, config.order_edges_nm)
    got = []
    for i in idx:
        r = cache.orders.get(config.order_key(float(edges[i]), float(edges[i + 1]), checksums), i)
        if r is None:
            return None
        got.append(r)
    result = assemble(config, shared[0], got, checksums, shared[1])
    if orders is None:
        cache.put(result)
    return result


def _check_checksums(key: str, config: SimulationConfig, inputs: SimulationInputs) -> None:
    got = config.key(inputs.checksums)
    if got != key:
        raise RuntimeError(f"simulation key mismatch: the source announced {key}, its inputs give "
                           f"{got}; InputsSource.checksums must equal load().checksums")
