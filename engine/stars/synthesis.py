"""LTE spectral synthesis with SME over interpolated MARCS atmospheres, in cached segments.

Physics: SME (Valenti & Piskunov 1996, A&AS 118, 595; Piskunov & Valenti 2017,
A&A 597, A16; package ``pysme-astro``) solves LTE radiative transfer with its own
molecular-equilibrium equation of state at 7 disk angles and integrates the
disk flux.  Atmosphere: MARCS (Gustafsson et al. 2008) interpolated at fixed
Rosseland depth (:mod:`engine.stars.marcs`).  Lines: linemake atoms and molecules
(TiO, H2O, FeH, CO, CN, OH, CH, NH, SiH, SiO, C2, HCl, HF), hydrogen dropped
(:mod:`engine.stars.linemake`).  Solar abundance pattern: Grevesse et al. (2007),
the one MARCS used, scaled by [M/H].

Grid: the spectrum is computed on an anchored :class:`~engine.grid.LogGrid` of step
``synth_step`` (default 2e-6, i.e. R_sampling = 500,000, every other native sample),
so resampling onto the native grid (step 1e-6) is exact at the shared samples and a
cubic spline between them.

Segments: the range is cut into blocks of ``segment_ln_width`` in ln(lambda),
aligned on a lattice independent of the requested range, each synthesised with the
lines within ``line_margin_nm`` beyond its edges (the overlap: wings of strong
lines outside a segment still reach into it).  Every finished segment is written
atomically to ``<cache_dir>/<key>/<i0>_<i1>.npz`` (key: stellar parameters, line
and atmosphere pins, synthesis settings), so an interrupted build resumes where it
stopped, and later requests reuse them.  Segments run in a process pool
(``workers``, default 2) and SME is fed an *embedded* atmosphere, so it never tries
to download atmosphere, NLTE or H-profile files.

SME's home: pysme hard-codes its configuration folder as ``~/.sme`` and SMElib
writes ``syntherr.log`` into the working directory.  The caller names a folder
(``sme_home``; the stars product builder passes ``products/stars/segments/sme_home``
inside the data directory) and each worker process of the pool runs
:func:`prepare_sme_process` on it, which sets that process's ``HOME`` and working
directory there.  This is the one place the engine sets process state, and only in
the worker processes it starts: the caller's process is never changed.

If ``pysme`` is not installable (only CPython 3.11 x86-64 wheels exist),
:class:`SynthesisUnavailable` says so and points to the PHOENIX or user-file sources.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from engine.grid import LogGrid
from engine.jsontypes import JSONValue
from engine.stars.linemake import LIST_FILES, LineArrays, read_linemake
from engine.stars.marcs import MarcsGrid, MarcsModel, interpolate_model

if TYPE_CHECKING:
    from engine.stars.products import SynthesisParams

__all__ = [
    "SYNTHESIS_VERSION",
    "SegmentJob",
    "SegmentResult",
    "SynthesisSettings",
    "SynthesisUnavailable",
    "SyntheticSpectrum",
    "isolated_segment",
    "plan_segments",
    "prepare_sme_process",
    "segment_cache_key",
    "sme_available",
    "synthesize",
    "synthesize_segment",
    "transfer_grid",
]

Progress = Callable[[float, str], None]
SYNTHESIS_VERSION = "1"  # bump when the physics of a segment changes (invalidates caches)


class SynthesisUnavailable(RuntimeError):
    """SME (``pysme-astro``) cannot be imported on this platform."""

    def __init__(self, detail: str) -> None:
        super().__init__(
            "spectral synthesis needs pysme-astro (CPython 3.11, Linux x86-64 wheels only): "
            f"{detail}. Install it with `pip install pysme-astro==1.2.0`, or use the PHOENIX "
            "or user-file stellar sources instead."
        )
        self.detail = detail


def sme_available() -> bool:
    """Whether ``pysme`` can be imported (without importing it here)."""
    import importlib.util

    return importlib.util.find_spec("pysme") is not None


@dataclass(frozen=True)
class SynthesisSettings:
    """Execution-independent settings of one synthesis (all enter the cache key).

    Parameters
    ----------
    synth_step : float
        ln(lambda) step of the synthesis grid (2e-6: R_sampling = 500,000).
    segment_ln_width : float
        Width of one segment in ln(lambda) (0.01: 3.5 nm at 350 nm, 25 nm at 2.5 um);
        short enough to balance the pool, long enough that line-margin overhead is small.
    line_margin_nm : float
        Lines within this distance outside a segment are included (wings of strong
        lines: Ca II H&K, Na D and Mg b wings reach ~1-2 nm in the Sun).
    vmicro_km_s : float or None
        Microturbulence; None takes the MARCS model's (1 km/s for dwarfs).
    tio_mode : str
        See :func:`engine.stars.linemake.read_linemake`.
    abundance_pattern : str
        SME solar pattern name, scaled by [M/H] (``grevesse2007``, as in MARCS).
    line_files : tuple of str
        linemake lists to use.
    transfer_oversampling : int
        0: SME solves the transfer on its own adaptive wavelength grid (refined until
        linear interpolation reaches SME's ``accwi``) and the result is interpolated
        onto the synthesis grid.  N >= 1: the transfer is solved on a fixed grid N times
        finer than ``synth_step`` (:func:`transfer_grid`) and every N-th sample is kept;
        pysme's disk integration still averages each point of that grid over its own
        width, so N = 1 would smooth the lines by a whole sample (N = 2 is what the
        on-demand stars use: docs/stars.md).  Omitted from the record (and the cache
        key) when 0.
    accrt : float or None
        SME's line-screening threshold: a line's opacity is computed only where it
        exceeds ``accrt`` times the continuum opacity (its range; Valenti & Piskunov
        1996).  None keeps pysme's default (1e-4) and is omitted from the record.
    """

    synth_step: float = 2e-6
    segment_ln_width: float = 0.01
    line_margin_nm: float = 1.5
    vmicro_km_s: float | None = None
    tio_mode: str = "renormalise"
    abundance_pattern: str = "grevesse2007"
    line_files: tuple[str, ...] = LIST_FILES
    transfer_oversampling: int = 0
    accrt: float | None = None

    def record(self) -> dict[str, JSONValue]:
        """The settings as JSON (tuples as lists), the cache key's and the metadata's form.

        A setting added after the built presets (:data:`_RECORDED_WHEN_SET`) is left out
        at its default value, so those presets' keys and records are unchanged by it.
        """
        out: dict[str, JSONValue] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _RECORDED_WHEN_SET and value == f.default:
                continue
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_params(cls, params: SynthesisParams) -> SynthesisSettings:
        """Settings from JSON-like parameters (a product's ``synthesis``; lists for tuples).

        Missing names take the defaults.

        Raises
        ------
        ValueError
            For a name that is not a setting (the message lists the valid ones).
        """
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ValueError(f"unknown synthesis settings {unknown}; valid names are {names}")
        d = cls()
        vmicro = params.get("vmicro_km_s", d.vmicro_km_s)
        accrt = params.get("accrt", d.accrt)
        return cls(
            synth_step=float(params.get("synth_step", d.synth_step)),
            segment_ln_width=float(params.get("segment_ln_width", d.segment_ln_width)),
            line_margin_nm=float(params.get("line_margin_nm", d.line_margin_nm)),
            vmicro_km_s=None if vmicro is None else float(vmicro),
            tio_mode=str(params.get("tio_mode", d.tio_mode)),
            abundance_pattern=str(params.get("abundance_pattern", d.abundance_pattern)),
            line_files=tuple(str(f) for f in params.get("line_files", d.line_files)),
            transfer_oversampling=int(params.get("transfer_oversampling", d.transfer_oversampling)),
            accrt=None if accrt is None else float(accrt),
        )


#: settings left out of :meth:`SynthesisSettings.record` at their defaults
_RECORDED_WHEN_SET = frozenset({"transfer_oversampling", "accrt"})


@dataclass(frozen=True)
class SyntheticSpectrum:
    """Absolute disk flux and continuum of a synthesis, on ``grid`` (synthesis step).

    ``flux`` and ``continuum`` are SME's disk-integrated fluxes (arbitrary common
    units); ``flux / continuum`` is the exact line-to-continuum ratio.
    """

    grid: LogGrid
    flux: NDArray[np.float64]
    continuum: NDArray[np.float64]
    meta: dict[str, Any]


def plan_segments(min_nm: float, max_nm: float, settings: SynthesisSettings) -> list[tuple[int, int]]:
    """Lattice index ranges ``[i0, i1)`` (synthesis step) covering ``[min_nm, max_nm]``.

    Blocks lie on a fixed lattice of width ``segment_ln_width``, clipped to the range,
    so a sub-range reuses the full build's segments wherever they coincide.
    """
    grid = LogGrid.covering(min_nm, max_nm, settings.synth_step)
    per = max(1, round(settings.segment_ln_width / settings.synth_step))
    out = []
    b = (grid.start // per) * per
    while b < grid.stop:
        out.append((max(b, grid.start), min(b + per, grid.stop)))
        b += per
    return out


def segment_cache_key(model: MarcsModel, settings: SynthesisSettings, pins: dict[str, str]) -> str:
    """The segment cache folder of a synthesis (what :func:`synthesize` writes under ``cache_dir``)."""
    return _cache_key(model, settings, pins)


def _cache_key(model: MarcsModel, settings: SynthesisSettings, pins: dict[str, str]) -> str:
    blob = json.dumps(
        {
            "teff": round(model.teff, 1), "logg": round(model.logg, 3), "mh": round(model.mh, 3),
            "settings": settings.record(), "pins": pins, "version": SYNTHESIS_VERSION,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- worker side
_WORKER_STATE: dict[str, Any] = {}


def prepare_sme_process(sme_home: Path | str) -> None:
    """Make the *current* process ready for SME with its files under ``sme_home``.

    Sets this process's ``HOME`` to ``sme_home`` (pysme hard-codes ``~/.sme`` for its
    configuration and file caches) and its working directory (SMElib writes
    ``syntherr.log`` there), imports pysme quietly and silences its logging.
    :func:`synthesize` runs it as the initializer of its worker processes; call it
    yourself only in a process dedicated to synthesis (it changes process-wide state).

    Parameters
    ----------
    sme_home : Path or str
        Folder for SME's configuration and logs (created if missing), e.g. inside the
        data directory.
    """
    import logging

    home = os.fspath(Path(sme_home).resolve())
    os.makedirs(home, exist_ok=True)
    os.environ["HOME"] = home
    os.chdir(home)
    with contextlib.redirect_stdout(io.StringIO()):
        import pysme.synthesize  # noqa: F401
    for name in ("pysme", "root"):
        logging.getLogger(name).setLevel(logging.WARNING)
    logging.getLogger("pysme").propagate = False
    _WORKER_STATE["ready"] = True


def synthesize_segment(
    model: MarcsModel,
    lines: LineArrays,
    wave_nm: NDArray[np.float64],
    settings: SynthesisSettings,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """SME disk flux and continuum of one segment at vacuum wavelengths ``wave_nm``.

    Runs in the calling process (which must have been prepared by
    :func:`prepare_sme_process` for offline use; :func:`synthesize` does that in its pool).
    """
    try:
        import pandas as pd
        from pysme.abund import Abund
        from pysme.atmosphere.atmosphere import Atmosphere
        from pysme.linelist.linelist import LineList
        from pysme.sme import SME_Structure
        from pysme.synthesize import Synthesizer
    except ImportError as exc:  # pragma: no cover - platform without wheels
        raise SynthesisUnavailable(str(exc)) from exc

    captured: list[tuple[Any, Any]] = []

    # keeps SME's continuum next to the flux; pysme has no type information, so its
    # Synthesizer is Any to mypy (disallow_subclassing_any)
    class _Capture(Synthesizer):  # type: ignore[misc]
        def synthesize_segment(self, sme: object, segment: int, *args: object, **kwargs: object) -> object:
            out = super().synthesize_segment(sme, segment, *args, **kwargs)
            captured.append((np.array(out[0]), np.array(out[2])))
            return out

    vmic = model.vmicro_km_s if settings.vmicro_km_s is None else settings.vmicro_km_s
    sme = SME_Structure()
    sme.teff, sme.logg, sme.monh = model.teff, model.logg, model.mh
    sme.vmic, sme.vmac, sme.vsini = vmic, 0.0, 0.0
    if settings.accrt is not None:
        sme.accrt = settings.accrt
    sme.abund = Abund(monh=model.mh, pattern=settings.abundance_pattern)
    sme.atmo = Atmosphere(
        teff=model.teff, logg=model.logg, monh=model.mh, vturb=vmic, method="embedded",
        geom="PP" if model.geometry == "PP" else "SPH", depth="TAU", interp="TAU",
        tau=10**model.lg_tau5, temp=model.temp_k, rho=model.rho, xne=model.xne, xna=model.xna,
        rhox=model.rhox, wlstd=5000.0, abund=settings.abundance_pattern,
        opflag=[1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 1, 0, 0, 0, 0, 0],  # MARCS standard
    )
    n = len(lines)
    if n == 0:  # SME needs at least one line: a vanishingly weak Fe I line at the centre
        lines = LineArrays(
            np.array([float(np.median(wave_nm))]), np.array(["Fe 1"]), np.array([10.0]),
            np.array([-20.0]), np.array([0.0]),
        )
        n = 1
    frame = pd.DataFrame({
        "species": lines.species.astype(str), "wlcent": lines.wl_vac_nm * 10.0,
        "excit": lines.excit_ev, "gflog": lines.loggf, "gamrad": np.zeros(n),
        "gamqst": np.zeros(n), "gamvw": lines.gamvw,
    })
    sme.linelist = LineList(frame, lineformat="short", medium="vac")
    over = settings.transfer_oversampling
    wave = transfer_grid(wave_nm, over)
    sme.wave = [wave * 10.0]
    if over >= 1:  # SME's transfer on these very wavelengths (no adaptive grid)
        sme.wint = [wave * 10.0]
    sme.normalize_by_continuum = False
    synth = _Capture()
    with contextlib.redirect_stdout(io.StringIO()):
        sme = synth.synthesize_spectrum(sme)
    flux = np.asarray(sme.synth[0], dtype=np.float64)[:: max(1, over)]
    wgrid, cint = captured[-1]
    cont = np.interp(wave_nm * 10.0, wgrid, cint)
    return flux, cont


def transfer_grid(wave_nm: NDArray[np.float64], oversampling: int) -> NDArray[np.float64]:
    """The fixed transfer grid of :attr:`SynthesisSettings.transfer_oversampling`.

    ``oversampling - 1`` wavelengths equally spaced in ln(lambda) between each pair of
    ``wave_nm`` (itself equally spaced in ln(lambda)), whose own values are kept exactly
    at every ``oversampling``-th sample.
    """
    ln = np.log(np.asarray(wave_nm, dtype=np.float64))
    if oversampling <= 1 or ln.size < 2:
        return np.asarray(wave_nm, dtype=np.float64)
    fine = np.linspace(ln[0], ln[-1], (ln.size - 1) * oversampling + 1)
    out = np.exp(fine)
    out[::oversampling] = wave_nm
    return out


@dataclass(frozen=True)
class SegmentJob:
    """One segment's synthesis: the atmosphere, the segment's lines and its lattice indices ``[i0, i1)``."""

    model: MarcsModel
    lines: LineArrays
    i0: int
    i1: int
    settings: SynthesisSettings

    def run(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Flux and continuum (:func:`synthesize_segment`) in the calling, SME-prepared process."""
        grid = LogGrid(start=self.i0, n=self.i1 - self.i0, step=self.settings.synth_step)
        return synthesize_segment(self.model, self.lines, grid.wavelength_nm(), self.settings)


#: one segment's result: its lattice indices, flux and continuum
SegmentResult = tuple[int, int, NDArray[np.float64], NDArray[np.float64]]


def _segment_task(job: SegmentJob) -> SegmentResult:
    """A segment in a worker of the local pool (prepared by :func:`prepare_sme_process`)."""
    flux, cont = job.run()
    return job.i0, job.i1, flux, cont


def isolated_segment(job: SegmentJob) -> SegmentResult:
    """A segment in a fresh Python process of its own (the task a Dask cluster runs).

    SME needs process state (``HOME``, the working directory: :func:`prepare_sme_process`)
    that must never enter a Dask worker, which runs other tasks and threads; so the
    worker runs ``python -m engine.stars.segment_process`` on the pickled job in a private
    temporary folder (SME's home included) and reads the arrays back.  The worker needs
    no data directory: the job carries the atmosphere and the lines.

    Raises
    ------
    RuntimeError
        The segment's process failed (its last output in the message).
    """
    import pickle
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="telluric-rv-segment-") as tmp:
        src, dst = Path(tmp) / "job.pickle", Path(tmp) / "segment.npz"
        src.write_bytes(pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL))
        proc = subprocess.run([sys.executable, "-m", "engine.stars.segment_process", str(src), str(dst)],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0 or not dst.exists():
            raise RuntimeError(f"segment {job.i0}-{job.i1}: its synthesis process exited with "
                               f"{proc.returncode}: {(proc.stderr or proc.stdout)[-2000:]}")
        with np.load(dst) as arrays:
            return job.i0, job.i1, np.array(arrays["flux"]), np.array(arrays["continuum"])


def synthesize(
    teff: float,
    logg: float,
    mh: float,
    min_nm: float,
    max_nm: float,
    *,
    marcs_dir: Path,
    linemake_dir: Path,
    cache_dir: Path,
    sme_home: Path,
    settings: SynthesisSettings | None = None,
    pins: dict[str, str] | None = None,
    workers: int = 2,
    progress: Progress | None = None,
    lines_cache_dir: Path | None = None,
    pool: Executor | None = None,
) -> SyntheticSpectrum:
    """Synthesise ``[min_nm, max_nm]`` (vacuum) for (Teff, log g, [M/H]), resumably.

    Parameters
    ----------
    teff, logg, mh, min_nm, max_nm : float
        K, log10(cgs), dex; the vacuum wavelength range, nm.
    marcs_dir, linemake_dir : Path
        Extracted MARCS grid and linemake lists.
    cache_dir : Path
        Segment cache root (inside the data directory).
    sme_home : Path
        SME's configuration folder and working directory in the worker processes
        (:func:`prepare_sme_process`); e.g. inside the data directory.
    settings : SynthesisSettings, optional
    pins : dict, optional
        Checksums of the source archives (part of the cache key).
    workers : int
        Processes synthesising segments in parallel (not part of the key).
    progress : callable, optional
        ``progress(fraction, message)``.
    lines_cache_dir : Path, optional
        Where each segment's line selection is cached (:func:`_segment_lines`; star
        independent, so a new star over segments some star used reads no line list).

    Raises
    ------
    SynthesisUnavailable
        If pysme cannot be imported.
    """
    if not sme_available():
        raise SynthesisUnavailable("module 'pysme' not found")
    settings = settings or SynthesisSettings()
    report = progress or (lambda f, m: None)
    model = interpolate_model(MarcsGrid(marcs_dir), teff, logg, mh)
    key = _cache_key(model, settings, pins or {})
    folder = Path(cache_dir) / key
    folder.mkdir(parents=True, exist_ok=True)
    segments = plan_segments(min_nm, max_nm, settings)
    paths = {s: folder / f"{s[0]}_{s[1]}.npz" for s in segments}
    todo = [s for s in segments if not paths[s].exists()]
    report(0.0, f"{len(segments) - len(todo)}/{len(segments)} segments cached")
    if todo:
        step = settings.synth_step
        blocks = _segment_lines(todo, linemake_dir, settings, pins or {}, lines_cache_dir)
        jobs = [SegmentJob(model, blocks[(i0, i1)], i0, i1, settings) for i0, i1 in todo]
        _run_segments(jobs, paths, len(segments) - len(todo), len(segments), step,
                      _LocalPool(workers, sme_home) if pool is None else _Given(pool), report)
    from engine.data.store import load_arrays

    flux_parts, cont_parts = [], []
    for s in segments:
        arrays, _ = load_arrays(paths[s])
        flux_parts.append(arrays["flux"])
        cont_parts.append(arrays["continuum"])
    grid = LogGrid(start=segments[0][0], n=segments[-1][1] - segments[0][0], step=settings.synth_step)
    meta = {
        "teff": teff, "logg": logg, "mh": mh, "cache_key": key, "n_segments": len(segments),
        "atmosphere": model.name, "atmosphere_sources": list(model.sources),
        "settings": settings.record(),
        "code": "SME (pysme-astro), LTE", "missing": "hydrogen lines; 48TiO (proxied, see linemake)",
    }
    return SyntheticSpectrum(grid=grid, flux=np.concatenate(flux_parts),
                             continuum=np.concatenate(cont_parts), meta=meta)


@dataclass(frozen=True)
class _LocalPool:
    """A pool of ``workers`` SME processes on this machine, each prepared once."""

    workers: int
    sme_home: Path

    @contextlib.contextmanager
    def open(self) -> Iterator[tuple[Executor, Callable[[SegmentJob], SegmentResult]]]:
        with ProcessPoolExecutor(max_workers=max(1, self.workers), initializer=prepare_sme_process,
                                 initargs=(str(self.sme_home),)) as pool:
            yield pool, _segment_task


@dataclass(frozen=True)
class _Given:
    """The caller's executor (a Dask cluster's): each segment in a process of its own."""

    pool: Executor

    @contextlib.contextmanager
    def open(self) -> Iterator[tuple[Executor, Callable[[SegmentJob], SegmentResult]]]:
        yield self.pool, isolated_segment


def _run_segments(jobs: list[SegmentJob], paths: Mapping[tuple[int, int], Path], done: int, total: int,
                  step: float, where: _LocalPool | _Given, report: Progress) -> None:
    """Synthesise ``jobs``, the heaviest (most lines) first, each written to its path as it arrives."""
    from engine.data.store import save_arrays

    jobs = sorted(jobs, key=lambda j: -len(j.lines))  # for a balanced pool
    n_lines = {(j.i0, j.i1): len(j.lines) for j in jobs}
    with where.open() as (pool, task):
        futures = [pool.submit(task, j) for j in jobs]
        for fut in as_completed(futures):
            i0, i1, flux, cont = fut.result()
            save_arrays(paths[(i0, i1)], {"flux": flux, "continuum": cont},
                        {"i0": i0, "i1": i1, "n_lines": n_lines[(i0, i1)]})
            done += 1
            lo, hi = math.exp(i0 * step), math.exp(i1 * step)
            report(done / total, f"segment {done}/{total} ({lo:.1f}-{hi:.1f} nm)")


_LINE_FIELDS = ("wl_vac_nm", "species", "excit_ev", "loggf", "gamvw")


def _segment_lines(todo: Sequence[tuple[int, int]], linemake_dir: Path, settings: SynthesisSettings,
                   pins: Mapping[str, str], cache: Path | None) -> dict[tuple[int, int], LineArrays]:
    """The lines of each segment (within ``line_margin_nm`` of its edges), cached per segment.

    With ``cache``, a segment's selection is stored in ``<cache>/<key>/<i0>_<i1>.npz``
    (key: the line files, TiO mode, margin, step and the archive pins), the same arrays
    the linemake read selects, so a synthesis from cached selections is the same
    synthesis; only when a segment is missing are the lists read (once, over the range).
    """
    step, margin = settings.synth_step, settings.line_margin_nm
    folder = None
    if cache is not None:
        blob = json.dumps({"files": list(settings.line_files), "tio_mode": settings.tio_mode,
                           "margin": margin, "step": step, "pins": dict(pins), "version": SYNTHESIS_VERSION},
                          sort_keys=True)
        folder = Path(cache) / hashlib.sha256(blob.encode()).hexdigest()[:16]
    from engine.data.store import load_arrays, save_arrays

    out: dict[tuple[int, int], LineArrays] = {}
    for seg in todo:
        path = None if folder is None else folder / f"{seg[0]}_{seg[1]}.npz"
        if path is not None and path.exists():
            arrays, _ = load_arrays(path)
            out[seg] = LineArrays(*(np.array(arrays[f]) for f in _LINE_FIELDS))
    missing = sorted(seg for seg in todo if seg not in out)
    runs: list[list[tuple[int, int]]] = []
    for seg in missing:  # contiguous runs of missing segments: each read once, over its own range
        if runs and runs[-1][-1][1] == seg[0]:
            runs[-1].append(seg)
        else:
            runs.append([seg])
    for run in runs:
        lines = read_linemake(linemake_dir, settings.line_files, tio_mode=settings.tio_mode,
                              min_nm=math.exp(run[0][0] * step) - margin,
                              max_nm=math.exp(run[-1][1] * step) + margin)
        for i0, i1 in run:
            sel = lines.select(math.exp(i0 * step) - margin, math.exp(i1 * step) + margin)
            out[(i0, i1)] = sel
            if folder is not None:
                folder.mkdir(parents=True, exist_ok=True)
                save_arrays(folder / f"{i0}_{i1}.npz", {f: getattr(sel, f) for f in _LINE_FIELDS}, {})
    return out


def resample_to(grid_from: LogGrid, values: NDArray[np.float64], grid_to: LogGrid) -> NDArray[np.float64]:
    """Cubic-spline resampling between anchored log grids (exact at shared samples)."""
    from scipy.interpolate import make_interp_spline

    spline = make_interp_spline(grid_from.ln_wavelength(), values, k=3)
    return np.asarray(spline(grid_to.ln_wavelength()), dtype=np.float64)


def segment_files(cache_dir: Path) -> Sequence[Path]:
    """Every cached segment file (for status and cleanup)."""
    return sorted(Path(cache_dir).glob("*/*.npz"))
