"""What runs in a job worker process: one simulation computed and stored in the cache.

:func:`compute_simulation` is the pool's entry point.  It reports progress into the job
rows of its key and server (:class:`~service.jobs.store.JobStore`), stops at the next
report once no live job wants the computation (:class:`~service.jobs.errors.JobCancelled`)
or past its wall-clock limit (:class:`~service.jobs.errors.JobTimedOut`, with a hard stop of
the process as the last resort), and turns every other failure into a picklable
:class:`~service.jobs.errors.JobFailure`.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import threading
import time
import traceback
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from engine.data import ChecksumError, FetchError, ProductError
from engine.sim import InputsSource, ResultCache, SimulationConfig, simulate
from engine.sim.execution.executors import make_executor
from service.jobs.errors import JobCancelled, JobFailure, JobTimedOut
from service.jobs.store import JobStore
from service.problem_base import timed_out_problem
from service.workers import order_executor, reset_order_pool

__all__ = ["HARD_STOP_GRACE_S", "SimulationTask", "compute_simulation", "simulation_of", "work_key"]

log = logging.getLogger("telluric_rv.service.jobs")

#: a worker still running this long past ``max_seconds`` (no progress report came) is killed
HARD_STOP_GRACE_S = 30.0
#: errors of a write the file system refused (the cache folder is read-only or not ours)
_UNWRITABLE = (errno.EROFS, errno.EACCES, errno.EPERM)


@dataclass(frozen=True)
class SimulationTask:
    """Everything a worker process needs to compute (and cache) one simulation.

    ``source`` is the :class:`engine.sim.InputsSource` (the data directory's products,
    or analytic inputs); it is picklable and loads the inputs inside the worker.
    ``owner`` is the server instance whose job rows the worker reports into;
    ``max_seconds`` the wall-clock limit of the computation (``None``: unlimited).
    """

    sim_key: str
    config: SimulationConfig
    source: InputsSource
    cache_root: Path
    db_path: Path
    progress_interval_s: float = 0.2
    owner: str | None = None
    max_seconds: float | None = None
    #: Dask scheduler of the per-order tasks (``TELLURIC_RV_SCHEDULER``); None: this process
    scheduler: str | None = None
    #: only these orders (the ones the request's ranges hold); None: every order
    orders: tuple[int, ...] | None = None


def compute_simulation(task: SimulationTask) -> str:
    """Worker-process entry point: run the simulation, store it in the cache, return its key.

    Raises
    ------
    JobCancelled
        At a progress report once no live job wants this simulation.
    JobTimedOut
        At a progress report past ``task.max_seconds``.
    JobFailure
        Any other failure (picklable; see :class:`JobFailure`).
    """
    try:
        return _compute(task)
    except (JobCancelled, JobTimedOut):
        raise
    except ProductError as exc:
        raise JobFailure("data-missing", str(exc), {"product": exc.product_id}) from None
    except (FetchError, ChecksumError) as exc:  # a product built on demand lacks a source it cannot fetch
        source = exc.source.id if isinstance(exc, FetchError) else exc.path.name
        raise JobFailure("data-missing", "a data product built on demand needs a source: "
                         f"{str(exc).rstrip('.')}", {"source": source}) from None
    except OSError as exc:
        if exc.errno not in _UNWRITABLE:
            raise JobFailure("internal", repr(exc), {"traceback": traceback.format_exc()}) from None
        where = exc.filename or task.cache_root
        raise JobFailure(
            "cache-unwritable",
            f"the simulation cache {task.cache_root} cannot be written "
            f"({os.strerror(exc.errno or 0)}: {where})",
            {"path": str(where)},
        ) from None
    except ValueError as exc:  # ConfigError, InputsError: the engine rejects this configuration
        raise JobFailure("invalid", str(exc), {"traceback": traceback.format_exc()}) from None
    except Exception as exc:
        raise JobFailure("internal", repr(exc), {"traceback": traceback.format_exc()}) from None


def _log_corrupt(path: Path, aside: Path, error: BaseException) -> None:
    log.warning("corrupt cache entry %s (%r) moved aside to %s; recomputing", path, error, aside)


def _hard_stop(task: SimulationTask, started: float) -> None:
    """Last resort of the time limit: fail the jobs and end this worker process."""
    assert task.max_seconds is not None
    problem = timed_out_problem(task.max_seconds).body(None)
    JobStore(task.db_path, owner=task.owner).finish(
        task.sim_key, "failed", problem=problem, message=str(problem["detail"])[:500]
    )
    log.error("simulation %s ran %.0f s without a progress report: worker stopped", task.sim_key,
              time.monotonic() - started)
    os._exit(75)


def _compute(task: SimulationTask) -> str:
    store = JobStore(task.db_path, owner=task.owner)
    started = time.monotonic()
    last = {"t": 0.0, "stage": ""}

    def progress(stage: str, fraction: float, message: str) -> None:
        now = time.monotonic()
        if task.max_seconds is not None and now - started > task.max_seconds:
            raise JobTimedOut(task.max_seconds)
        if stage == last["stage"] and now - last["t"] < task.progress_interval_s and fraction < 1.0:
            return
        last.update(t=now, stage=stage)
        if store.report(task.sim_key, stage, fraction, message) == 0:
            raise JobCancelled(task.sim_key)

    timer = None
    if task.max_seconds is not None:
        timer = threading.Timer(task.max_seconds + HARD_STOP_GRACE_S, _hard_stop, (task, started))
        timer.daemon = True
        timer.start()
    try:
        progress("starting", 0.0, "worker started")
        # simulate() answers from the cache (a corrupt entry is moved aside: a miss) or
        # computes and stores; the key is the engine's
        cache = ResultCache(task.cache_root, on_corrupt=_log_corrupt)
        try:
            with _executor(task.scheduler) as executor:
                result = simulate(task.config, task.source, cache=cache, progress=progress,
                                  executor=executor, orders=task.orders)
        except BrokenProcessPool:  # an order worker died: new workers; the orders stored so far stay
            log.warning("an order worker of simulation %s died; retrying its missing orders", task.sim_key)
            reset_order_pool()
            with _executor(task.scheduler) as executor:
                result = simulate(task.config, task.source, cache=cache, progress=progress,
                                  executor=executor, orders=task.orders)
    finally:
        if timer is not None:
            timer.cancel()
    if result.key != simulation_of(task.sim_key):
        raise RuntimeError(f"simulation key mismatch: service expected {task.sim_key}, engine {result.key}")
    return str(result.key)


def work_key(sim_key: str, orders: tuple[int, ...] | None) -> str:
    """The key of one computation: the simulation's, plus a digest of its orders when partial.

    Jobs attach to computations by this key (single flight), so two requests of one
    configuration that need other orders are two computations, and identical ones one.
    """
    if orders is None:
        return sim_key
    digest = hashlib.sha256(",".join(str(i) for i in orders).encode()).hexdigest()[:8]
    return f"{sim_key}.{digest}"


def simulation_of(key: str) -> str:
    """The simulation key of a computation's :func:`work_key`."""
    return key.split(".", 1)[0]


@contextmanager
def _executor(scheduler: str | None) -> Iterator[Any]:
    """The per-order executor of one computation.

    No scheduler: this job worker's warm order pool (:func:`service.workers.order_executor`),
    or None (the engine's in-process default) when the pool has no order workers.
    """
    if not scheduler:
        yield order_executor()
        return
    executor = make_executor(scheduler, os.cpu_count() or 1)
    try:
        yield executor
    finally:
        executor.close()
