"""The service's long-lived state, built once by the app's lifespan.

Holds the data directory, the engine's result cache, the job store and manager, an
in-memory LRU of decoded results and of serialised budgets (a cached budget is
answered without touching the disk), and the readiness of the data products
(:mod:`service.readiness`: checked per request plan).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fastapi.concurrency import run_in_threadpool

from api_schemas import BudgetRequest
from engine.data import DataDir
from engine.sim import (
    InputsSource,
    ProductInputs,
    ResultCache,
    SimulationConfig,
    SimulationResult,
    simulation_key,
)
from engine.sim.inputs.stars import DEFAULT_STAR_SOURCE, StarFromProducts, ensure_star
from engine.sim.simulate import assembled_result, cached_result
from engine.stars.phoenix import PhoenixError
from service.adapters.budgets import budget_response, check_upload_star, plan_budget
from service.adapters.plan import BudgetPlan
from service.config import ServiceSettings
from service.figures.render import FigureRenderer
from service.instruments import open_store as open_instrument_store
from service.jobs import (
    INTERRUPTED_REASON,
    JobManager,
    JobRecord,
    JobStore,
    SimulationTask,
    simulation_of,
    work_key,
)
from service.problems import data_missing_problem, problem_for_exception, star_source_problem
from service.readiness import Readiness

__all__ = ["Readiness", "ServiceState"]

log = logging.getLogger("telluric_rv.service")


def _log_corrupt(path: Path, aside: Path, error: BaseException) -> None:
    log.error("corrupt cache entry %s (%r): moved aside to %s; it is recomputed on the next POST",
              path.name, error, aside)


class _LRU:
    """A small thread-safe LRU mapping."""

    def __init__(self, size: int) -> None:
        self._size = max(0, size)
        self._items: OrderedDict[Any, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Any) -> Any | None:
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: Any, value: Any) -> None:
        if self._size == 0:
            return
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


class ServiceState:
    """Opened by the lifespan, closed at shutdown.

    Parameters
    ----------
    settings : ServiceSettings
        Paths, workers and limits.
    inputs : engine.sim.InputsSource, optional
        Where simulation inputs come from instead of the data products (picklable; e.g.
        ``service.adapters.analytic.AnalyticInputs``).
    """

    def __init__(self, settings: ServiceSettings, inputs: InputsSource | None = None) -> None:
        self.settings = settings
        self.limits = settings.limits
        self.data = DataDir(Path(settings.data_root))
        open_instrument_store(self.data.root)  # user instruments named by budget requests (issue 13)
        #: products unless another source was supplied (``supplied_inputs``); a supplied
        #: source takes the star of a non-default ``star_source`` from the data products
        self.supplied_inputs = inputs is not None
        self.source: InputsSource = (StarFromProducts(inputs, self.data) if inputs is not None
                                     else ProductInputs(self.data))
        self._star_lock = threading.Lock()
        #: this server instance: the owner of the job rows it creates
        self.instance = uuid.uuid4().hex[:12]
        self.cache_root = self.data.simulations
        self.cache = ResultCache(self.cache_root, on_corrupt=_log_corrupt)
        self.store = JobStore(settings.job_db_path, owner=self.instance, verify=True)
        # only the jobs of servers that are gone: another one may share this data directory
        failed = self.store.fail_interrupted(INTERRUPTED_REASON)
        if failed:
            log.warning("marked %d interrupted job(s) failed", failed)
        self.jobs = JobManager(
            self.store,
            workers=settings.workers,
            problem_for=problem_for_exception,
            max_pending=self.limits.max_pending_jobs,
            max_seconds=self.limits.max_job_seconds,
            retry_after_s=settings.queue_retry_after_s,
            order_workers=0 if settings.scheduler else settings.order_workers,
        )
        self.figures = FigureRenderer(
            self.cache_root,
            self.data.cache / "figures" / "service",
            max_pending=self.limits.max_pending_figures,
            timeout_s=self.limits.figure_timeout_s,
        )
        self.readiness = Readiness(self.data, supplied_inputs=self.supplied_inputs)
        self._results = _LRU(settings.memory_results)
        self._budgets = _LRU(256)
        self._keys = _LRU(256)
        self._checksums = _LRU(256)
        self._plans = _LRU(1024)
        # data checksums are re-read after this long (a rebuilt product changes the key)
        self._key_ttl_s = float("inf") if self.supplied_inputs else 5.0
        self._store_check: tuple[float, str | None] | None = None
        # retention: at startup, then every prune_interval_s (service.retention)
        self._stop = threading.Event()
        self._pruner = threading.Thread(target=self._retention_loop, name="retention", daemon=True)
        self._pruner.start()

    def close(self) -> None:
        self._stop.set()
        self.figures.close()
        self.jobs.close("the service shut down while this job ran; POST the budget again to recompute it")

    # -- reliability ---------------------------------------------------------------------------
    def store_problem(self) -> str | None:
        """``None`` when the job store is sound (``PRAGMA quick_check``, memoised 5 s), else what failed."""
        now = time.monotonic()
        memo = self._store_check
        if memo is None or now - memo[0] > 5.0:
            memo = (now, self.store.integrity_problem())
            self._store_check = memo
        return memo[1]

    def prune(self, *, dry_run: bool = False) -> Any:
        """One retention pass with the settings' limits (see :mod:`service.retention`)."""
        from service.retention import prune

        keep = self.jobs.inflight_keys()
        return prune(
            self.data,
            store=self.store,
            job_retention_s=self.settings.job_retention_s,
            cache_max_bytes=self.settings.cache_max_bytes,
            keep=keep,
            dry_run=dry_run,
        )

    def _retention_loop(self) -> None:
        while not self._stop.is_set():
            try:
                report = self.prune()
                if report.files_deleted or report.jobs_deleted:
                    log.info("retention: %s", report.summary())
            except Exception:  # never let the pruner take the service down; say why in the log
                log.exception("retention pass failed")
            self._stop.wait(self.settings.prune_interval_s)

    # -- simulations -------------------------------------------------------------------------
    def plan(self, request: BudgetRequest) -> BudgetPlan:
        """:func:`~service.adapters.budgets.plan_budget` memoised on the request's canonical JSON."""
        canon = request.model_dump_json()
        hit = self._plans.get(canon)
        if hit is None:
            hit = plan_budget(request, self.limits)
            check_upload_star(hit, self.data)  # an uploaded star: stored, covering, sampled, its Teff
            self._plans.put(canon, hit)
        return hit  # type: ignore[no-any-return]

    async def plan_async(self, request: BudgetRequest) -> BudgetPlan:
        """:meth:`plan` for the routes: a memoised plan on the event loop, a new one in the thread pool.

        Planning a target's request the first time computes its season and observability
        (astropy, seconds once per site and target): never on the event loop.  A repeat is a
        dictionary look-up.
        """
        hit = self._plans.get(request.model_dump_json())
        if hit is not None:
            return hit  # type: ignore[no-any-return]
        return await run_in_threadpool(self.plan, request)

    async def lookup(self, plan: BudgetPlan) -> tuple[str, bytes | None]:
        """The plan's simulation key and its serialised budget when cached, else ``None``.

        The one lookup of ``POST /v1/budgets``.  What is in memory (the key memoised for a
        few seconds per configuration, the serialised budget) is answered on the event
        loop; computing the key (reading product checksums) and reading a cached result
        from disk run in the thread pool.
        """
        now = time.monotonic()
        hit = self._keys.get(plan.config)
        if hit is not None and now - hit[1] < self._key_ttl_s:
            key = str(hit[0])
        else:
            if plan.config.star_source != DEFAULT_STAR_SOURCE:
                await run_in_threadpool(self.prepare_star, plan.config)
            key = await run_in_threadpool(simulation_key, plan.config, self.source)
            self._keys.put(plan.config, (key, now))
        return key, await self.budget(key, plan)

    def check_products(self, plan: BudgetPlan, context: str = "this budget") -> None:
        """Raise the 503 ``data-missing`` problem when the plan reads a product that is not built
        and that no job builds on demand (:meth:`service.readiness.Readiness.missing`; blocking:
        reads sidecars, memoised per product).

        Raises
        ------
        service.problems.ApiProblem
            503 with ``Retry-After``, naming each product and the ``telluric-rv data build``
            command of its group.
        """
        missing = self.readiness.missing(plan.config)
        if missing:
            raise data_missing_problem([n.document() for n in missing], context=context,
                                       retry_after_s=self.settings.ready_retry_after_s)

    def prepare_star(self, config: SimulationConfig) -> None:
        """Build (download, once) the star product of a non-default ``star_source`` (blocking).

        Raises
        ------
        service.problems.ApiProblem
            Naming ``star_source`` when the PHOENIX files cannot be had (offline, an
            unreachable mirror, a checksum mismatch): never a 500, never longer than the
            settings' network timeout per file.
        """
        url = self.settings.phoenix_url
        with self._star_lock:  # one download at a time; the others find it built
            try:
                ensure_star(config, self.data, phoenix_url=url, timeout_s=self.settings.phoenix_timeout_s)
            except PhoenixError as exc:
                log.warning("star_source=%s for %s unavailable from %s: %s", config.star_source, config.star,
                            url, exc)
                raise star_source_problem(exc, star=config.star, base_url=url,
                                          retry_after_s=self.settings.ready_retry_after_s) from exc

    async def budget(self, key: str, plan: BudgetPlan) -> bytes | None:
        """The serialised budget of the cached simulation ``key`` (memory, else disk), or ``None``."""
        body = self._budgets.get((key, plan.budget_key))
        if body is None:
            body = await run_in_threadpool(self._budget_from_cache, key, plan)
        return body  # type: ignore[no-any-return]

    def result(self, key: str) -> SimulationResult | None:
        """The cached ``SimulationResult`` for ``key`` (memory first, then the disk cache)."""
        hit = self._results.get(key)
        if hit is not None:
            return hit  # type: ignore[no-any-return]
        if not self.has_result(key):
            return None
        result = assembled_result(key, self.cache)  # the whole file, else the orders computed so far
        if result is not None and result.n_orders == result.config.n_orders:
            self._results.put(key, result)  # partial results grow: only whole ones are memoised
        return result

    def _whole(self, key: str) -> SimulationResult | None:
        """The whole simulation ``key`` if cached (memory, then its file)."""
        hit = self._results.get(key)
        if hit is not None:
            return hit  # type: ignore[no-any-return]
        result = self.cache.get(key)
        if result is not None:
            self._results.put(key, result)
        return result

    def has_result(self, key: str) -> bool:
        """Whether ``key`` is cached (``False`` for strings that are not simulation keys)."""
        if self._results.get(key) is not None:
            return True
        try:
            return self.cache.contains(key) or self.cache.path(key).with_suffix(".json").exists()
        except ValueError:  # not a key (the cache validates: hex digits only)
            return False

    def _budget_from_cache(self, key: str, plan: BudgetPlan) -> bytes | None:
        """The serialised budget from the cache, memoised (blocking I/O).

        The whole simulation's file when there is one, else the plan's own orders
        assembled from the per-order cache (``engine.sim.simulate.cached_result``).
        """
        result = self._whole(key)  # never a partial assembly: it may lack the plan's orders
        if result is None:
            checksums = self._checksums.get(key)
            if checksums is None:
                checksums = dict(self.source.checksums(plan.config))
                self._checksums.put(key, checksums)
            result = cached_result(plan.config, checksums, self.cache, plan.orders)
        if result is None:
            return None
        body = budget_response(result, plan).model_dump_json().encode()
        self._budgets.put((key, plan.budget_key), body)
        return body

    def _task(self, key: str, plan: BudgetPlan) -> SimulationTask:
        return SimulationTask(
            sim_key=work_key(key, plan.orders),
            orders=plan.orders,
            config=plan.config,
            source=self.source,
            cache_root=self.cache_root,
            db_path=self.store.path,
            scheduler=self.settings.scheduler,
        )

    def submit(self, key: str, plan: BudgetPlan) -> JobRecord:
        """A job computing the orders the plan's ranges hold (single flight per key and orders)."""
        return self.jobs.submit(self._task(key, plan), plan.request.model_dump(mode="json"))

    def submit_many(self, points: list[tuple[str, BudgetPlan]]) -> list[JobRecord]:
        """One job per ``(key, plan)``, admitted whole or refused whole (``QueueFull``): a sweep."""
        return self.jobs.submit_many(
            [(self._task(key, plan), plan.request.model_dump(mode="json")) for key, plan in points]
        )

    def job_links(self, record: JobRecord) -> Mapping[str, str | None]:
        done = record.state == "done"
        return {
            "result_url": f"/v1/jobs/{record.job_id}/result" if done else None,
            "simulation_url": f"/v1/simulations/{simulation_of(record.sim_key)}" if done else None,
        }
