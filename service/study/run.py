"""Run the study: simulate (or read from the cache) each star, write tables, figures and report."""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, wait
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from engine.data import DataDir
from engine.data.store import atomic_path
from engine.sim import ResultCache, SimulationConfig, as_source, simulate, simulation_key
from engine.sim.executors import OrderExecutor, PoolExecutor, make_executor
from engine.sim.inputs import InputsSource
from service.study.analysis_tables import analysis_document, analysis_markdown
from service.study.config import MissingDataError, StudyOptions, StudyOutput, missing_products, study_config
from service.study.figure_cache import FigureStore, NativeSpectra, write_figures
from service.study.report import report_html
from service.study.tables import _sections, section_budgets, tables_document, tables_markdown

__all__ = ["run_study"]

Progress = Callable[[str, float, str], None]


# ----------------------------------------------------------------------------- the study


def run_study(
    out: Path,
    data: DataDir,
    *,
    options: StudyOptions | None = None,
    cache: ResultCache | None = None,
    progress: Progress | None = None,
    inputs: Mapping[str, Any] | None = None,
    spectra: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    telluric: tuple[np.ndarray, np.ndarray] | None = None,
) -> StudyOutput:
    """Run (or read from the cache) the study and write tables, figures and the report.

    Parameters
    ----------
    out : Path
        Output folder (created).
    data : DataDir
        The data directory (products are read from it; its ``cache/simulations/`` is the default
        result cache).
    options : StudyOptions
    cache : ResultCache, optional
        Default ``ResultCache(data.simulations)``, the cache the CLI and the service share.
    progress : callable, optional
        ``progress(stage, fraction, message)``; engine stages are prefixed by the star.
    inputs : mapping star -> SimulationInputs, optional
        Pre-built inputs (tests: analytic spectra); default read from the data products.
    spectra, telluric : optional
        Native ``(wavelength_nm, flux)`` of each star and of a telluric transmission for
        figures 1 and 2; default taken from the inputs.

    Raises
    ------
    MissingDataError
        Data products are missing or stale (and no ``inputs`` were given).
    """
    t0 = time.perf_counter()
    options = options if options is not None else StudyOptions()
    configs = {star: study_config(star, options) for star in options.stars}
    if inputs is None and (missing := missing_products(data, list(configs.values()))):
        raise MissingDataError(missing)
    cache = cache if cache is not None else ResultCache(data.simulations)
    report = progress or (lambda stage, fraction, message: None)
    sources = {star: as_source(data if inputs is None else inputs[star]) for star in configs}
    cached = {star: cache.contains(simulation_key(cfg, sources[star])) for star, cfg in configs.items()}
    with _study_executor(options) as executor:
        results = _simulate_stars(configs, sources, cache, executor, options.workers, report)
    report("tables", 0.0, "budgets per range")
    budgets = {star: section_budgets(res, snr_photon=options.snr_photon, snr_weights=options.snr_weights)
               for star, res in results.items()}
    tables = tables_document(budgets)
    skipped = {star: [rid for sec, ranges in _sections().items() for rid in ranges
                      if rid not in tables[star][sec]] for star in results}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tj = _write_text(out / "tables.json", json.dumps(tables, indent=2, allow_nan=False) + "\n")
    desc = {star: str(res.provenance.get("inputs", "")) for star, res in results.items()}
    report("tables", 0.5, "uncertainty, sensitivity, periodograms")
    analysis = analysis_document(results, budgets, snr_weights=options.snr_weights)
    _write_text(out / "analysis.json", json.dumps(analysis, indent=1, allow_nan=False) + "\n")
    tm = _write_text(out / "tables.md", tables_markdown(tables, budgets, configs=configs,
                                                          snr_photon=options.snr_photon,
                                                          snr_weights=options.snr_weights, inputs_desc=desc)
                     + analysis_markdown(analysis, list(results)))
    report("tables", 1.0, "tables.json, tables.md, analysis.json")
    notes: list[str] = []
    native = NativeSpectra(data, configs, inputs, spectra, telluric, notes, report)
    figs = write_figures(out / "figures", results, options, native, FigureStore(cache.root / "figures"),
                          report, notes)
    report("report", 0.0, "report.html")
    page = report_html(tables=tables, budgets=budgets, results=results, figures=figs, data=data,
                       options=options, skipped=skipped, notes=notes, analysis=analysis)
    rp = _write_text(out / "report.html", page)
    report("report", 1.0, str(rp))
    return StudyOutput(out=out, tables=tables, tables_json=tj, tables_md=tm, figures=figs, report=rp,
                       results=results, seconds=time.perf_counter() - t0, cached=cached, analysis=analysis)



@contextmanager
def _study_executor(options: StudyOptions) -> Iterator[OrderExecutor]:
    """The executor of the stars' orders: one process pool for every star on this machine.

    Its workers start before any star's thread does, so no process forks while threads
    run, and once for the whole study instead of once per star (each loads the compiled
    kernels once, at its first order).  A Dask scheduler (``options.scheduler``) is used
    as it is.
    """
    if options.scheduler or options.workers <= 1 or (os.cpu_count() or 1) <= 1:
        with make_executor(options.scheduler, options.workers) as executor:
            yield executor
        return
    workers = min(options.workers, os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pool.submit(os.getpid).result()  # forks every worker now (a fork pool starts them all at once)
        yield PoolExecutor(pool, workers)


def _simulate_stars(configs: Mapping[str, SimulationConfig], sources: Mapping[str, InputsSource],
                    cache: ResultCache, executor: OrderExecutor, workers: int,
                    report: Progress) -> dict[str, Any]:
    """Each star's result (cached or simulated), the stars overlapping on the executor.

    A star's thread starts once the star before it runs its orders (or is done): its
    inputs then share that star's site templates (the same telluric products and range,
    :func:`engine.sim.inputs.load_inputs`), so only its stellar spectrum is read, and its
    orders queue behind the first star's, so the workers neither wait for the next
    star's inputs nor idle one by one on the last orders of a star.  Only a local pool
    overlaps the stars; a Dask client is driven from one thread, star by star.  The
    results do not depend on the overlap (each order is the same pure task).
    """
    stars = list(configs)
    lock = threading.Lock()  # one star's progress line at a time

    def prefixed(star: str) -> Progress:
        def tell(stage: str, f: float, msg: str) -> None:
            with lock:
                report(f"{star} {stage}", f, msg)
        return tell

    if not isinstance(executor, PoolExecutor) or len(stars) < 2:
        return {star: simulate(configs[star], sources[star], cache=cache, workers=workers, executor=executor,
                               progress=prefixed(star))
                for star in stars}
    started = {star: threading.Event() for star in stars}
    stop = threading.Event()  # a star failed (or the study was interrupted): the others stop too

    def run(k: int) -> Any:
        star = stars[k]
        if k > 0:
            started[stars[k - 1]].wait()
        if stop.is_set():
            raise _Stopped(star)
        tell = prefixed(star)

        def progress(stage: str, f: float, msg: str) -> None:
            if stop.is_set():
                raise _Stopped(star)  # cancels the star's orders not yet started
            if stage in ("orders", "cache", "assemble"):
                started[star].set()
            tell(stage, f, msg)

        try:
            return simulate(configs[star], sources[star], cache=cache, workers=workers, executor=executor,
                            progress=progress)
        except BaseException:
            stop.set()
            raise
        finally:
            started[star].set()  # done or failed: the next star's thread goes on (or stops)

    with ThreadPoolExecutor(max_workers=len(stars), thread_name_prefix="study-star") as threads:
        futures = [threads.submit(run, k) for k in range(len(stars))]
        try:
            out = {star: f.result() for star, f in zip(stars, futures, strict=True)}
        except BaseException:  # the first failure, or Ctrl-C here: the other stars stop at their next order
            stop.set()
            wait(futures)
            first = next((f.exception() for f in futures if f.done() and not f.cancelled()
                          and f.exception() is not None and not isinstance(f.exception(), _Stopped)), None)
            if first is not None:
                raise first from None
            raise
        return out


class _Stopped(RuntimeError):
    """A star's simulation stopped because another star's failed."""

    def __init__(self, star: str) -> None:
        super().__init__(f"{star}: stopped, another star of the study failed")


def _write_text(path: Path, text: str) -> Path:
    with atomic_path(path, suffix=path.suffix) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
