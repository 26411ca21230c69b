"""Where the per-order work units run: one interface, a local pool and Dask.

:func:`engine.sim.run_simulation` hands its :class:`~engine.sim.execution.task.OrderTask` s to an
:class:`OrderExecutor`; every executor returns the same :class:`OrderResult` s (bit for
bit: :func:`engine.sim.execution.order.run_order` is a pure function of its task, and BLAS runs
single-threaded inside it), so the executor is an execution knob like the number of
workers, never part of a cache key.

A unit of work is one order (:class:`~engine.sim.execution.task.OrderTask`, :meth:`OrderExecutor.run`)
or a group of tasks of one order seen through one atmosphere, e.g. a study's two stars
(:class:`~engine.sim.execution.order.OrderGroup`, :meth:`OrderExecutor.run_groups`: the
atmosphere's work done once, :func:`~engine.sim.execution.order.run_order_group`).

* :class:`LocalExecutor` (the default): the tasks in this process (1 worker) or a
  ``concurrent.futures`` process pool with a bounded number of tasks in flight.
* :class:`PoolExecutor`: a process pool someone else owns and keeps warm across runs
  (the service's order workers, started at service start with :func:`warm_up` as their
  initializer, so a run pays neither the interpreter start nor the kernels' loading).
* :class:`DaskExecutor`: a ``dask.distributed`` cluster (a scheduler address, a
  ``LocalCluster`` for one big machine, or a ``dask-jobqueue`` ``SLURMCluster`` /
  ``PBSCluster``).  The inputs reach each worker once: the arrays that every order
  shares (the nights' airmass, PWV and barycentric scalings and shifts) are
  broadcast to every worker once per run, each order's own slices of the stellar
  coefficients and optical depths are scattered once to the worker that runs it, and
  the task itself carries only the order geometry and scalars.

The engine never reads the environment: the CLI (``--scheduler``) and the service
(``TELLURIC_RV_SCHEDULER``) build the executor with :func:`make_executor`.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, Self, TypeVar, runtime_checkable

import numpy as np

from engine.sim.execution.order import OrderGroup, run_order_group
from engine.sim.execution.task import OrderResult, OrderTask

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "NIGHT_ARRAYS", "ORDER_ARRAYS", "DaskExecutor", "GroupResults", "LocalExecutor", "OrderExecutor",
    "PoolExecutor", "Progress", "Tagged", "make_executor", "task_payload",
]

#: progress(stage, fraction 0..1, message)
Progress = Callable[[str, float, str], None]

#: OrderTask fields holding one order's own native-resolution arrays (scattered per order)
ORDER_ARRAYS: tuple[str, ...] = ("coef", "tau_true", "tau_mismatch")
#: OrderTask fields holding per-night arrays that every order of a run shares (broadcast once)
NIGHT_ARRAYS: tuple[str, ...] = ("state_true", "state_mismatch", "scale_true", "scale_mismatch", "month",
                                 "delta_obs", "delta_bc", "delta_center")


#: the results of one :class:`~engine.sim.execution.order.OrderGroup`, in its tasks' order
GroupResults = tuple[OrderResult, ...]
#: a group's tag and its results
Tagged = tuple[int, GroupResults]

_R = TypeVar("_R")


@runtime_checkable
class OrderExecutor(Protocol):
    """Runs per-order tasks somewhere and returns their results (in any order)."""

    def run(self, tasks: Iterable[OrderTask], n: int, progress: Progress | None = None,
            on_result: Callable[[OrderResult], None] | None = None) -> list[OrderResult]:
        """Run ``tasks`` (``n`` of them) and return one :class:`OrderResult` per task.

        ``progress("orders", k / n, "k/n orders")`` is reported and ``on_result(r)`` called
        (in the calling process: e.g. to store each order as it finishes) as results arrive.
        """
        ...

    def run_groups(self, groups: Iterable[OrderGroup], n: int, progress: Progress | None = None,
                   on_result: Callable[[Tagged], None] | None = None) -> list[Tagged]:
        """Run ``groups`` (``n`` of them): per group ``(group.tag, its tasks' results in its order)``.

        As :meth:`run`, one :func:`~engine.sim.execution.order.run_order_group` per group: equal to
        :func:`~engine.sim.execution.order.run_order` on each task, the atmosphere's work done once.
        """
        ...


def _singles(tasks: Iterable[OrderTask]) -> Iterator[OrderGroup]:
    return (OrderGroup((t,)) for t in tasks)


def _first(on_result: Callable[[OrderResult], None] | None) -> Callable[[Tagged], None] | None:
    return None if on_result is None else (lambda tagged: on_result(tagged[1][0]))


def _collector(n: int, progress: Progress | None, on_result: Callable[[_R], None] | None
               ) -> tuple[list[_R], Callable[[_R], None]]:
    """The results list and ``add(r)``: append, hand to ``on_result``, report progress."""
    results: list[_R] = []

    def add(r: _R) -> None:
        results.append(r)
        if on_result is not None:
            on_result(r)
        if progress is not None:
            progress("orders", len(results) / n if n else 1.0, f"{len(results)}/{n} orders")

    if progress is not None:
        progress("orders", 0.0, f"0/{n} orders")
    return results, add


class _Executing:
    """What every executor shares: :meth:`run` as groups of one task, and the context manager."""

    def run_groups(self, groups: Iterable[OrderGroup], n: int, progress: Progress | None = None,
                   on_result: Callable[[Tagged], None] | None = None) -> list[Tagged]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def run(self, tasks: Iterable[OrderTask], n: int, progress: Progress | None = None,
            on_result: Callable[[OrderResult], None] | None = None) -> list[OrderResult]:
        return [rs[0] for _, rs in self.run_groups(_singles(tasks), n, progress, _first(on_result))]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class LocalExecutor(_Executing):
    """This machine: in-process for one worker, else a process pool of ``workers``.

    At most ``2 * workers`` tasks are in flight, so a 230-order run holds only a few
    orders' arrays at a time; ``workers`` is capped by the cores and the number of tasks.
    """

    workers: int = 1

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers={self.workers}: must be >= 1")

    def close(self) -> None:
        """Nothing to release (the pool lives only during :meth:`run`)."""

    def run_groups(self, groups: Iterable[OrderGroup], n: int, progress: Progress | None = None,
                   on_result: Callable[[Tagged], None] | None = None) -> list[Tagged]:
        """As :meth:`run`, one :func:`~engine.sim.execution.order.run_order_group` per group."""
        workers = min(self.workers, os.cpu_count() or 1, max(n, 1))
        if workers <= 1:
            results, add = _collector(n, progress, on_result)
            for g in groups:
                add((g.tag, run_order_group(g)))
            return results
        with ProcessPoolExecutor(max_workers=workers) as pool:
            return _run_on_pool(pool, workers, groups, n, progress, on_result)


def _run_on_pool(pool: Executor, workers: int, groups: Iterable[OrderGroup], n: int,
                 progress: Progress | None, on_result: Callable[[Tagged], None] | None
                 ) -> list[Tagged]:
    """``groups`` on ``pool``, at most ``2 * workers`` in flight; results as they finish.

    Whatever stops the run (a failed task, ``progress`` or ``on_result`` raising, e.g. a
    cancellation) cancels the tasks not yet started; tasks already running finish on
    their worker and their results are dropped.
    """
    results, add = _collector(n, progress, on_result)
    pending: dict[Future[GroupResults], int] = {}  # each future's group tag

    def collect(done: set[Future[GroupResults]]) -> None:
        for f in done:
            add((pending.pop(f), f.result()))

    try:
        for g in groups:
            pending[pool.submit(run_order_group, g)] = g.tag
            if len(pending) >= 2 * workers:
                collect(wait(pending, return_when=FIRST_COMPLETED).done)
        while pending:
            collect(wait(pending, return_when=FIRST_COMPLETED).done)
    finally:
        for f in pending:
            f.cancel()
    return results


@dataclass(frozen=True)
class PoolExecutor(_Executing):
    """A process pool that outlives the run: warm workers, owned (and closed) by the caller.

    Parameters
    ----------
    pool : concurrent.futures.Executor
        E.g. a ``ProcessPoolExecutor`` whose initializer is :func:`warm_up`.
    workers : int
        Its worker count (bounds the tasks in flight to ``2 * workers``).

    The pool is not shut down by :meth:`run` or :meth:`close`.  Results are bit-identical
    to :class:`LocalExecutor`'s (the same pure ``run_order`` on the same tasks).
    """

    pool: Executor
    workers: int

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers={self.workers}: must be >= 1")

    def close(self) -> None:
        """Nothing to release (the pool is the caller's)."""

    def run_groups(self, groups: Iterable[OrderGroup], n: int, progress: Progress | None = None,
                   on_result: Callable[[Tagged], None] | None = None) -> list[Tagged]:
        """As :meth:`run`, one :func:`~engine.sim.execution.order.run_order_group` per group."""
        return _run_on_pool(self.pool, self.workers, groups, n, progress, on_result)


# --------------------------------------------------------------------------- Dask


def _empty_like(a: np.ndarray) -> np.ndarray:
    return np.empty((0,) * a.ndim, dtype=a.dtype)


def _split(task: OrderTask, shared: dict[str, np.ndarray] | None
           ) -> tuple[OrderTask, dict[str, np.ndarray], tuple[str, ...]]:
    """``task`` as (light task, its own arrays, names of the shared per-night fields it uses).

    A per-night field is shared when it equals the run's shared copy (``shared``, or
    this task's own when ``shared`` is None); a field that differs stays in the light
    task, so reassembly on the worker is exact whatever built the tasks.
    """
    own = {f: getattr(task, f) for f in ORDER_ARRAYS}
    ref = {f: getattr(task, f) for f in NIGHT_ARRAYS} if shared is None else shared
    names = tuple(f for f in NIGHT_ARRAYS
                  if getattr(task, f).dtype == ref[f].dtype and np.array_equal(getattr(task, f), ref[f]))
    empty: dict[str, Any] = {f: _empty_like(getattr(task, f)) for f in (*ORDER_ARRAYS, *names)}
    light = dataclasses.replace(task, **empty)
    return light, own, names


def _run_split(lights: tuple[OrderTask, ...], owns: list[dict[str, np.ndarray]],
               shared: dict[str, np.ndarray], names: tuple[tuple[str, ...], ...]) -> GroupResults:
    """Worker side: reassemble a group's tasks from their parts and run them."""
    tasks = []
    for light, own, used in zip(lights, owns, names, strict=True):
        parts: dict[str, Any] = {**own, **{f: shared[f] for f in used}}
        tasks.append(dataclasses.replace(light, **parts))
    return run_order_group(OrderGroup(tuple(tasks)))


def task_payload(task: OrderTask) -> dict[str, int]:
    """Bytes a task costs a cluster: pickled whole, and split as :class:`DaskExecutor` sends it.

    Returns ``whole`` (the task pickled into every submission), ``task`` (the light
    task that is submitted), ``order`` (its own arrays, scattered once) and ``shared``
    (the per-night arrays, broadcast once per worker per run).
    """
    light, own, names = _split(task, None)
    return {
        "whole": len(pickle.dumps(task, protocol=5)),
        "task": len(pickle.dumps(light, protocol=5)),
        "order": len(pickle.dumps(own, protocol=5)),
        "shared": len(pickle.dumps({f: getattr(task, f) for f in names}, protocol=5)),
    }


@dataclass
class DaskExecutor(_Executing):
    """A ``dask.distributed`` cluster.

    Parameters
    ----------
    address : str, Cluster, Client or None
        A scheduler address (``"tcp://host:8786"``), a cluster object
        (``distributed.LocalCluster``, ``dask_jobqueue.SLURMCluster`` ...), an existing
        ``distributed.Client``, or None for a default ``LocalCluster``.
    max_in_flight : int, optional
        Orders submitted ahead of the results (default: 2 per worker thread, at least
        4, re-read as workers join); bounds the memory the scattered order arrays hold
        on the workers.
    own_cluster : object, optional
        A cluster this executor started and closes with itself (see :func:`make_executor`).

    The client connects on the first :meth:`run`; :meth:`close` (or ``with``)
    disconnects it.  ``last_payload`` holds the bytes the last run sent.
    """

    address: Any = None
    max_in_flight: int | None = None
    own_cluster: Any = None
    last_payload: dict[str, int] = field(default_factory=dict)
    _client: Client | None = field(default=None, repr=False)
    _own_client: bool = field(default=False, repr=False)

    @property
    def client(self) -> Client:
        if self._client is None:
            from distributed import Client  # optional dependency, imported when used

            if isinstance(self.address, Client):
                self._client = self.address
            else:
                self._client = Client(self.address) if self.address is not None else Client(processes=True)
                self._own_client = True
        return self._client

    def task_pool(self) -> Executor:
        """The cluster as a :class:`concurrent.futures.Executor` (``Client.get_executor``).

        What a simulation builds on first use runs there, next to the orders: an
        on-demand star's synthesis segments, one task each
        (:func:`engine.stars.synthesis.isolated_segment`).
        """
        pool: Executor = self.client.get_executor(pure=False)
        return pool

    def close(self) -> None:
        """Disconnect the client (and close the cluster this executor started)."""
        if self._client is not None and self._own_client:
            self._client.close()
        self._client = None
        if self.own_cluster is not None:
            self.own_cluster.close()
            self.own_cluster = None

    def run_groups(self, groups: Iterable[OrderGroup], n: int, progress: Progress | None = None,
                   on_result: Callable[[Tagged], None] | None = None) -> list[Tagged]:
        """As :meth:`run`; a group's own arrays are scattered as one object (arrays its tasks share, once)."""
        from dask.sizeof import sizeof
        from distributed import as_completed

        client = self.client

        def in_flight_limit() -> int:  # workers of a batch-system cluster join while we run
            return self.max_in_flight or max(4, 2 * sum(client.nthreads().values()))

        limit = in_flight_limit()
        results, add = _collector(n, progress, on_result)
        payload = {"tasks": 0, "task_bytes": 0, "order_bytes": 0, "shared_bytes": 0, "whole_bytes": 0}
        shared: dict[str, np.ndarray] | None = None
        shared_future: Any = None
        queue = as_completed()
        tags: dict[Any, int] = {}  # each future's group tag
        in_flight = submitted = 0
        for g in groups:
            if shared is None:  # the first task's per-night arrays: to every worker, once
                shared = {f: getattr(g.tasks[0], f) for f in NIGHT_ARRAYS}
                shared_future = client.scatter([shared], broadcast=True, hash=False)[0]
                payload["shared_bytes"] = sizeof(shared)
            parts = [_split(t, shared) for t in g.tasks]
            lights = tuple(p[0] for p in parts)
            owns = [p[1] for p in parts]
            own_future = client.scatter([owns], hash=False)[0]  # this order's arrays, once
            fut = client.submit(_run_split, lights, own_future, shared_future, tuple(p[2] for p in parts),
                                pure=False)
            tags[fut.key] = g.tag
            queue.add(fut)
            # bytes counted from the arrays (dask.sizeof), not by pickling 5 MB per task again;
            # an array two tasks of the group share (the same object) is sent and counted once
            distinct = {id(a): a for own in owns for a in own.values()}
            light_bytes = len(pickle.dumps(lights, protocol=5))
            own_bytes = sum(sizeof(a) for a in distinct.values())
            payload["tasks"] += len(g.tasks)
            payload["task_bytes"] += light_bytes
            payload["order_bytes"] += own_bytes
            payload["whole_bytes"] += light_bytes + own_bytes + sizeof(shared)
            in_flight += 1
            submitted += 1
            if submitted % 8 == 0:
                limit = in_flight_limit()
            while in_flight >= limit:
                done = next(queue)
                add((tags.pop(done.key), done.result()))
                in_flight -= 1
        for done in queue:
            add((tags.pop(done.key), done.result()))
        self.last_payload = payload
        return results


def make_executor(scheduler: str | None, workers: int = 1) -> LocalExecutor | DaskExecutor:
    """The executor a CLI flag or a service setting names.

    Parameters
    ----------
    scheduler : str or None
        None or ``""``: :class:`LocalExecutor` with ``workers`` processes;
        ``"local"``: a ``distributed.LocalCluster`` of ``workers`` single-threaded
        worker processes on this machine; anything else: the address of a running
        Dask scheduler (``tcp://host:8786``).
    workers : int
        Processes of the local pool or of the LocalCluster (ignored for an address:
        the cluster has its own workers).
    """
    if workers < 1:
        raise ValueError(f"workers={workers}: must be >= 1")
    if not scheduler:
        return LocalExecutor(workers)
    if scheduler == "local":
        from distributed import LocalCluster

        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        return DaskExecutor(cluster, own_cluster=cluster)
    if "://" not in scheduler and ":" not in scheduler:
        raise ValueError(f"scheduler={scheduler!r}: expected 'local' or a Dask scheduler address "
                         "such as tcp://host:8786")
    return DaskExecutor(scheduler)
