"""Content-addressed, atomic on-disk cache of simulation results, per order and whole.

Two levels, one folder:

- ``<root>/orders/<order key>.npz``: one order's result over all nights
  (:class:`OrderCache`).  The order key (:meth:`SimulationConfig.order_key`) holds exactly
  what determines that order: the physics without the coverage, the order's own edges,
  the data checksums and the engine version.  Any design that shares an order with an
  earlier request, study or CLI run reuses it; ``<root>/orders/nights-<key>.npz`` holds
  the nights every order of a physics shares.
- ``<root>/<key>.npz``: a whole simulation (:class:`ResultCache`), keyed by
  :meth:`SimulationConfig.key`; written when every order of a configuration was asked
  for, read first: whole files written before the order level existed stay readable
  and are never recomputed (they do not seed other designs' orders).

Files are compressed npz written by :func:`engine.data.store.save_arrays` (temporary
file + rename, so readers never see a partial file); arrays come back read-only.  An
order being computed is locked (``fcntl.flock`` on ``<root>/orders/locks/<key>``), so
concurrent processes that need the same order compute it once; a lock dies with its
process.

An entry that cannot be read back (truncated, overwritten, written by an incompatible
version) is moved aside to ``<file>.corrupt`` and reported through the cache's
``on_corrupt`` callback; the lookup is then a miss, so the result is recomputed
instead of failing forever.  A hit refreshes the file's modification time (the last
use, which ``telluric-rv cache prune`` drops oldest first).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import re
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from engine.data.layout import DataDir
from engine.data.store import load_arrays, read_json, save_arrays, write_json_atomic
from engine.sim.config import SimulationConfig
from engine.sim.core import OrderGroup, OrderResult
from engine.sim.executors import OrderExecutor
from engine.sim.inputs import InputsSource, SimulationInputs, as_source
from engine.sim.nights import Nights
from engine.sim.orders import order_edges_nm
from engine.sim.result import SimulationResult

__all__ = ["CORRUPT_ERRORS", "OrderCache", "ResultCache", "cached_result", "simulate", "simulate_many",
           "simulation_key"]

#: what reading a damaged ``.npz`` raises (numpy, zipfile, zlib, json, a missing member or field)
CORRUPT_ERRORS: tuple[type[BaseException], ...] = (
    zipfile.BadZipFile, EOFError, ValueError, KeyError, TypeError, OSError, zlib.error, json.JSONDecodeError,
)

#: ``on_corrupt(path, moved_to, error)``
CorruptHook = Callable[[Path, Path, BaseException], None]


def _quarantine(p: Path, error: BaseException, on_corrupt: CorruptHook | None) -> Path | None:
    """Move an unreadable entry aside to ``<file>.corrupt``; returns where (None: already gone)."""
    aside = p.with_name(p.name + ".corrupt")
    try:
        os.replace(p, aside)
    except FileNotFoundError:
        return None
    if on_corrupt is not None:
        on_corrupt(p, aside, error)
    return aside


def _read(p: Path, on_corrupt: CorruptHook | None, build: Callable[[Any, Any], Any]) -> Any | None:
    """``build(arrays, meta)`` of the entry at ``p``; ``None`` when absent or corrupt (moved aside)."""
    if not p.exists():
        return None
    try:
        arrays, meta = load_arrays(p)
        value = build(arrays, meta)
    except FileNotFoundError:  # removed concurrently (prune, another reader's quarantine)
        return None
    except CORRUPT_ERRORS as exc:
        _quarantine(p, exc, on_corrupt)
        return None
    try:
        os.utime(p)
    except OSError:  # a read-only shared cache
        pass
    return value

_KEY = re.compile(r"^[0-9a-f]{8,64}$")
#: the per-order and per-night arrays of a result (stored under their names)
_FIELDS = ("order_min_nm", "order_max_nm", "order_center_nm", "photon_sigma_snr1_m_s",
           "night_day", "night_month", "airmass", "pwv_mm", "bc_km_s")


class ResultCache:
    """Simulation results keyed by their content address.

    Parameters
    ----------
    root : Path
        Folder of the cache (e.g. ``DataDir.cache``); created on first write.
    on_corrupt : callable, optional
        ``on_corrupt(path, moved_to, error)``, called after an unreadable entry (whole or
        per order) was moved aside (the service logs it; the engine itself prints nothing).
    """

    def __init__(self, root: Path, on_corrupt: CorruptHook | None = None) -> None:
        self.root = Path(root)
        self.on_corrupt = on_corrupt
        self.orders = OrderCache(self.root / "orders", on_corrupt=on_corrupt)

    def path(self, key: str) -> Path:
        """File of a key (the key is validated: hex digits only)."""
        if not _KEY.match(key):
            raise ValueError(f"key={key!r}: not a simulation key (8-64 lowercase hex digits)")
        return self.root / f"{key}.npz"

    def contains(self, key: str) -> bool:
        return self.path(key).exists()

    def get(self, key: str) -> SimulationResult | None:
        """The cached result of ``key``, or None (also when the entry was corrupt: moved aside)."""
        p = self.path(key)
        result = _read(p, self.on_corrupt, self._result)
        if result is not None and result.key != key:
            _quarantine(p, ValueError(f"entry holds key {result.key}, not {key}"), self.on_corrupt)
            return None
        return result

    def quarantine(self, key: str, error: BaseException) -> Path | None:
        """Move the entry of ``key`` aside to ``<key>.npz.corrupt``; returns where (None: already gone)."""
        return _quarantine(self.path(key), error, self.on_corrupt)

    @staticmethod
    def _result(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> SimulationResult:
        rv = {m: arrays[f"rv__{m}"] for m in meta["methods"]}
        extras = {k[len("extra__"):]: v for k, v in arrays.items() if k.startswith("extra__")}
        config = SimulationConfig.from_physics(meta["config"])
        # per-order RMS stored with the result: the first range query needs no pass over nights
        memo = {(m, config.rms_about): arrays[f"rms__{m}"] for m in meta["methods"] if f"rms__{m}" in arrays}
        return SimulationResult(
            config=config, key=str(meta["key"]),
            order_min_nm=arrays["order_min_nm"], order_max_nm=arrays["order_max_nm"],
            order_center_nm=arrays["order_center_nm"], photon_sigma_snr1_m_s=arrays["photon_sigma_snr1_m_s"],
            night_day=arrays["night_day"], night_month=arrays["night_month"], airmass=arrays["airmass"],
            pwv_mm=arrays["pwv_mm"], bc_km_s=arrays["bc_km_s"], rv_m_s=rv, extras=extras,
            provenance=meta.get("provenance", {}), warnings=tuple(meta.get("warnings", ())), _memo=memo,
        )

    def put(self, result: SimulationResult) -> Path:
        """Store a result atomically; returns its path."""
        p = self.path(result.key)
        arrays: dict[str, np.ndarray] = {f: np.asarray(getattr(result, f)) for f in _FIELDS}
        arrays.update({f"rv__{m}": np.asarray(v) for m, v in result.rv_m_s.items()})
        arrays.update({f"extra__{k}": np.asarray(v) for k, v in result.extras.items()})
        arrays.update({f"rms__{m}": np.asarray(result.rms_m_s(m)) for m in result.rv_m_s})
        meta = {
            "key": result.key,
            "config": result.config.physics(),
            "methods": list(result.rv_m_s),
            "provenance": dict(result.provenance),
            "warnings": list(result.warnings),
        }
        save_arrays(p, arrays, meta)
        return p

    def put_manifest(self, config: SimulationConfig, checksums: Mapping[str, str]) -> None:
        """Record what a simulation key stands for, so its computed orders can be assembled."""
        key = config.key(checksums)
        path = self.root / f"{key}.json"
        if not path.exists():
            write_json_atomic(path, {"key": key, "config": config.physics(), "data": dict(checksums)})

    def manifest(self, key: str) -> tuple[SimulationConfig, dict[str, str]] | None:
        """The configuration and data checksums of ``key`` (from :meth:`put_manifest`), or None."""
        path = self.path(key).with_suffix(".json")
        if not path.exists():
            return None
        doc = read_json(path)
        return SimulationConfig.from_physics(doc["config"]), dict(doc["data"])


_NIGHT_FIELDS = tuple(f.name for f in dataclasses.fields(Nights))


def _order_arrays(r: OrderResult) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """An order result as npz arrays + JSON meta (every field, by its kind)."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"maps": {}, "scalars": {}}
    for f in dataclasses.fields(r):
        if f.name == "index":
            continue
        v = getattr(r, f.name)
        if isinstance(v, np.ndarray):
            arrays[f.name] = v
        elif isinstance(v, Mapping):
            meta["maps"][f.name] = {}
            for k, x in v.items():
                if isinstance(x, np.ndarray):
                    arrays[f"{f.name}__{k}"] = x
                else:
                    meta["maps"][f.name][k] = x.item() if hasattr(x, "item") else x
        elif f.name == "issues":
            meta["issues"] = [list(i) for i in v]
        else:
            meta["scalars"][f.name] = v.item() if hasattr(v, "item") else v
    return arrays, meta


def _order_from(index: int, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> OrderResult:
    kw: dict[str, Any] = {"index": index}
    for f in dataclasses.fields(OrderResult):
        if f.name in arrays:
            kw[f.name] = arrays[f.name]
        elif f.name in meta["maps"]:
            m = dict(meta["maps"][f.name])
            prefix = f"{f.name}__"
            m.update({k[len(prefix):]: a for k, a in arrays.items() if k.startswith(prefix)})
            kw[f.name] = m
        elif f.name in meta["scalars"]:
            kw[f.name] = meta["scalars"][f.name]
    kw["issues"] = tuple(tuple(i) for i in meta.get("issues", ()))
    return OrderResult(**kw)


class OrderCache:
    """Per-order results and shared nights, keyed by content; with cross-process locks.

    Parameters
    ----------
    root : Path
        Folder of the entries (``<ResultCache root>/orders``); created on first write.
    on_corrupt : callable, optional
        As for :class:`ResultCache`.
    """

    def __init__(self, root: Path, on_corrupt: CorruptHook | None = None) -> None:
        self.root = Path(root)
        self.on_corrupt = on_corrupt

    def path(self, key: str) -> Path:
        if not _KEY.match(key):
            raise ValueError(f"key={key!r}: not an order key (8-64 lowercase hex digits)")
        return self.root / f"{key}.npz"

    def contains(self, key: str) -> bool:
        return self.path(key).exists()

    def get(self, key: str, index: int) -> OrderResult | None:
        """The cached order ``key``, labelled as order ``index`` of the asking configuration."""
        return _read(
            self.path(key), self.on_corrupt, lambda arrays, meta: _order_from(index, arrays, meta)
        )

    def put(self, key: str, result: OrderResult) -> None:
        arrays, meta = _order_arrays(result)
        save_arrays(self.path(key), arrays, meta)

    def get_nights(self, key: str) -> tuple[Nights, str] | None:
        """The shared nights of a physics and the description of the inputs they came from."""
        if not _KEY.match(key):
            return None
        return _read(
            self.root / f"nights-{key}.npz",
            self.on_corrupt,
            lambda arrays, meta: (
                Nights(**{f: arrays[f] for f in _NIGHT_FIELDS}), str(meta.get("inputs", ""))
            ),
        )

    def put_nights(self, key: str, nights: Nights, description: str) -> None:
        if not _KEY.match(key):
            raise ValueError(f"key={key!r}: not a nights key")
        arrays = {f: np.asarray(getattr(nights, f)) for f in _NIGHT_FIELDS}
        save_arrays(self.root / f"nights-{key}.npz", arrays, {"inputs": description})

    @contextlib.contextmanager
    def claim(self, keys: Sequence[str]) -> Iterator[list[str]]:
        """Lock the keys no other process holds; yields those claimed (released on exit)."""
        locks = self.root / "locks"
        locks.mkdir(parents=True, exist_ok=True)
        held: list[tuple[str, IO[bytes]]] = []
        try:
            for k in keys:
                fh = open(locks / k, "ab")
                try:
                    fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    fh.close()
                    continue
                held.append((k, fh))
            yield [k for k, _ in held]
        finally:
            for _, held_fh in held:
                fcntl.flock(held_fh.fileno(), fcntl.LOCK_UN)
                held_fh.close()

    def wait(self, key: str) -> None:
        """Block until no process holds ``key``'s lock."""
        locks = self.root / "locks"
        locks.mkdir(parents=True, exist_ok=True)
        with open(locks / key, "ab") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH)
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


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
        Where the inputs come from (:func:`engine.sim.inputs.as_source`): a data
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
    executor : engine.sim.executors.OrderExecutor, optional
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

    The orders still to compute run as :class:`~engine.sim.core.OrderGroup` s
    (:func:`engine.sim.run.build_groups`): an order that two configurations see
    through the same atmosphere (a study's stars: same sites, nights, coverage and
    methods) is one unit of work, whose transmissions, convolutions and depth bins
    are computed once (:func:`engine.sim.core.run_order_group`, ~18 % less for the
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
    from engine.sim.nights import make_nights
    from engine.sim.run import assemble, order_range_nm

    checksums = [dict(w.source.checksums(w.config)) for w in wants]
    keys = [w.config.key(c) for w, c in zip(wants, checksums, strict=True)]
    if cache is None:
        runs = []
        for w, key in zip(wants, keys, strict=True):
            lo, hi = order_range_nm(w.config, w.orders)
            inputs = w.source.load(w.config, min_nm=lo, max_nm=hi)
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
                inputs = w.source.load(w.config, min_nm=lo, max_nm=hi)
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


def _run_groups(runs: list[tuple[_Want, SimulationInputs, Nights, list[int]]], workers: int,
                executor: OrderExecutor | None, store: OrderCache | None) -> None:
    """The orders of ``runs`` as groups (:func:`engine.sim.run.build_groups`) on the executor.

    Each result goes to its run's ``got`` (and to ``store`` under its order key) as it
    arrives; each run reports ``orders k/n`` of its own orders.
    """
    from engine.sim.executors import LocalExecutor
    from engine.sim.inputs import input_margin_km_s
    from engine.sim.run import build_groups, order_range_nm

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
    from engine.sim.run import assemble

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
