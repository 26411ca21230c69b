"""A never-seen star from ``POST /v1/budgets`` to its budget, and the synthesis cost per segment.

Usage::

    python bench/bench_star_ondemand.py e2e [--teff 4440 --logg 4.59 --mh 0] [--range J] [--repeats 50]
    python bench/bench_star_ondemand.py direct [--teff 4440 --logg 4.59 --mh 0] [--range J]
    python bench/bench_star_ondemand.py segments [--teff 3210 --logg 4.92 --mh 0] [--sample 6]
    python bench/bench_star_ondemand.py whole [--teff 3210 --logg 4.92 --mh 0] [--workers 2]

``e2e`` starts a real ``telluric-rv serve`` on the data directory (``--data``, default the
user's), posts a budget of the star given by parameters over one range (the other orders
of the fiducial 230 are not computed), follows the job to its end (synthesis of the
range's segments included: the progress messages it saw are printed), then posts the
same body ``--repeats`` times and reports the cached answer's latency (median, p95).
Give parameters no request has used, or the synthesis is already cached.

``direct`` runs what the job does, in this process, on a scratch data directory (the
real one's sources and telluric products linked, the Kitt Peak PWV product built there,
no synthesised segment): plan, key, ``simulate`` of the range's orders with the star's
synthesis (progress printed), budget; then the cached repeat from memory as the service
answers it (key memo and serialised budget) and from the disk cache.  For a data
directory whose products are not all built yet (``e2e`` needs a ready server).

``segments`` times the synthesis of ``--sample`` lattice segments spread over 350-2500 nm
(one worker, in a scratch data directory with the real one's MARCS and linemake sources and
line selections, so nothing is cached for later) and estimates the whole 350-2500 nm
synthesis on ``--workers`` processes by interpolating the per-segment time (in ln lambda)
over every segment.  ``whole`` synthesises the whole 350-2500 nm of the star on
``--workers`` processes in such a scratch directory and reports the wall time: what a
never-seen star's whole-range request costs.  ``--adaptive`` gives the on-demand star the
built presets' transfer (SME's adaptive grid and default line screening) instead of its
fixed grid, for a before/after comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from _server import start_server

from engine.data.layout import DataDir
from engine.stars.presets import StarPreset, get_star, star_id
from engine.stars.synthesis import SynthesisSettings, plan_segments
from service.config import default_data_root


def e2e(args: argparse.Namespace) -> None:
    star = {"teff_k": args.teff, "logg": args.logg, "m_h": args.mh}
    body = {"star": star, "ranges": [{"preset": args.range}], "methods": ["ccf_division", "forward_model"]}
    extra = ("--analytic-inputs",) if args.analytic else ()  # analytic: the HTTP path only, no synthesis
    proc, url = start_server("--workers", "1", *extra, env={"TELLURIC_RV_DATA": str(args.data)},
                             ready="/readyz", timeout_s=300.0)
    try:
        with httpx.Client(base_url=url, timeout=60.0) as c:
            t0 = time.perf_counter()
            r = c.post("/v1/budgets", json=body)
            if r.status_code == 200:
                print("already cached: give parameters no request has used")
                return
            r.raise_for_status()
            job, seen = r.json(), []
            while True:
                j = c.get(f"/v1/jobs/{job['job_id']}", params={"wait": 5}).json()
                if j.get("message") and (not seen or seen[-1] != j["message"]):
                    seen.append(j["message"])
                if j["state"] in ("done", "failed", "cancelled"):
                    break
            total = time.perf_counter() - t0
            print(f"{star_id(args.teff, args.logg, args.mh)} {args.range}: job {j['state']} in {total:.1f} s "
                  f"(POST to budget, synthesis included)")
            for m in seen:
                if m.startswith("star:") or "segments cached" in m:
                    print(f"  progress: {m}")
            if j["state"] != "done":
                print(j)
                return
            lat = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                r = c.post("/v1/budgets", json=body)
                lat.append((time.perf_counter() - t) * 1e3)
                assert r.status_code == 200 and r.headers.get("x-cache") == "hit", r.text
            lat.sort()
            print(f"repeat (cached budget, {args.repeats} POSTs): median {statistics.median(lat):.2f} ms, "
                  f"p95 {lat[int(0.95 * (len(lat) - 1))]:.2f} ms")
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def _scratch(real: DataDir, root: Path, share_lines: bool = False) -> DataDir:
    """A data directory at ``root`` with ``real``'s sources and telluric products, and a PWV product."""
    from engine.data.products import all_products, build_products, product_status

    scratch = DataDir(root)
    for sub, names in (("raw", None), ("products", ("tellurics",))):
        (scratch.root / sub).mkdir(parents=True, exist_ok=True)
        for d in (real.root / sub).iterdir():
            if (names is None or d.name in names) and not (scratch.root / sub / d.name).exists():
                (scratch.root / sub / d.name).symlink_to(d, target_is_directory=True)
    if share_lines and (real.product("stars/lines")).is_dir():  # star-independent line selections
        scratch.product("stars").mkdir(parents=True, exist_ok=True)
        if not scratch.product("stars/lines").exists():
            scratch.product("stars/lines").symlink_to(real.product("stars/lines"), target_is_directory=True)
    pwv = [p for p in all_products() if p.id == "sites/kitt_peak_pwv"]
    if product_status(pwv[0], scratch)["state"] != "built":
        build_products(pwv, scratch)
    return scratch


def direct(args: argparse.Namespace) -> None:
    from api_schemas import BudgetRequest
    from engine.sim import ResultCache, simulate, simulation_key
    from engine.sim.inputs.products import ProductInputs
    from engine.sim.simulate import cached_result
    from service.adapters.budgets import budget_response, plan_budget

    if args.adaptive:  # the presets' transfer for the on-demand star, for a before/after budget
        import engine.stars.ondemand as ondemand

        ondemand.ONDEMAND_TRANSFER_OVERSAMPLING, ondemand.ONDEMAND_ACCRT = 0, None
    star = {"teff_k": args.teff, "logg": args.logg, "m_h": args.mh}
    body = {"star": star, "ranges": [{"preset": args.range}],
            "methods": args.methods.split(",") if args.methods else ["ccf_division", "forward_model"]}
    with tempfile.TemporaryDirectory(dir=args.scratch) as tmp:
        data = _scratch(DataDir(Path(args.data)), Path(tmp), args.share_lines)
        t0 = time.perf_counter()
        last: dict[str, float] = {}

        def progress(stage: str, fraction: float, message: str) -> None:
            if stage == "star" or stage not in last:
                print(f"  {time.perf_counter() - t0:7.1f} s {stage}: {message}", flush=True)
            last[stage] = fraction

        plan = plan_budget(BudgetRequest.model_validate(body))
        source = ProductInputs(data)
        key = simulation_key(plan.config, source)
        cache = ResultCache(data.simulations)
        result = simulate(plan.config, source, cache=cache, orders=plan.orders, progress=progress)
        out = budget_response(result, plan)
        total = time.perf_counter() - t0
        print(f"{plan.config.star} {args.range} ({len(plan.orders or ())} orders): budget in {total:.1f} s "
              f"(synthesis included), photon limit {out.ranges[0].photon_limited_m_s:.3f} m/s, key {key}")
        for name, m in out.ranges[0].methods.items():
            print(f"  {name}: RMS {m.rms_m_s:.4f} m/s")
        memo = {(key, plan.budget_key): out.model_dump_json().encode()}
        lat_mem, lat_disk = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            p2 = plan_budget(BudgetRequest.model_validate(body))
            assert memo[(key, p2.budget_key)]
            lat_mem.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            hit = cached_result(p2.config, dict(source.checksums(p2.config)), cache, p2.orders)
            assert hit is not None
            budget_response(hit, p2).model_dump_json()
            lat_disk.append((time.perf_counter() - t) * 1e3)
        for name, lat in (("plan + memoised budget", lat_mem), ("checksums + disk cache + budget", lat_disk)):
            lat.sort()
            print(f"repeat, {name} ({args.repeats}x): median {statistics.median(lat):.2f} ms, "
                  f"p95 {lat[int(0.95 * (len(lat) - 1))]:.2f} ms")


def _source_only(real: DataDir, root: Path) -> DataDir:
    """A data directory at ``root`` with ``real``'s MARCS and linemake sources and line selections.

    The line selections (``products/stars/lines``) are what ``make setup``'s presets'
    build leaves, star-independent: a never-seen star in the service reads them too.
    """
    scratch = DataDir(root)
    (scratch.root / "raw").mkdir(parents=True)
    for sid in ("marcs_atmospheres", "linemake_lists"):
        scratch.raw(sid).symlink_to(real.raw(sid), target_is_directory=True)
    if real.product("stars/lines").is_dir():
        scratch.product("stars").mkdir(parents=True)
        scratch.product("stars/lines").symlink_to(real.product("stars/lines"), target_is_directory=True)
    return scratch


def _settings(args: argparse.Namespace, preset: StarPreset) -> SynthesisSettings:
    from engine.stars.ondemand import ondemand_settings

    settings = ondemand_settings(preset)
    if args.adaptive:
        settings = dataclasses.replace(settings, transfer_oversampling=0, accrt=None)
    return settings


def _label(settings: SynthesisSettings) -> str:
    if settings.transfer_oversampling < 1:
        return "adaptive transfer grid, SME's default accrt"
    return f"fixed {settings.transfer_oversampling}x transfer grid, accrt {settings.accrt}"


def segments(args: argparse.Namespace) -> None:
    from engine.stars.ondemand import synthesize_segments

    real = DataDir(Path(args.data))
    preset = get_star(star_id(args.teff, args.logg, args.mh))
    settings = _settings(args, preset)
    full = plan_segments(350.0, 2500.0, settings)
    pick = np.unique(np.linspace(1, len(full) - 2, args.sample).round().astype(int))
    with tempfile.TemporaryDirectory() as tmp:
        scratch = _source_only(real, Path(tmp))
        x, cost = [], []
        step = settings.synth_step
        for k in pick:
            i0, i1 = full[k]
            # exactly one lattice segment: its edges pulled in by the 60 km/s edge margin (and,
            # at the top, by two samples: synthesis_range_nm widens to the segment of its last one)
            lo = math.exp(i0 * step + 2e-4 + 1e-7)
            hi = math.exp((i1 - 2) * step - 2e-4)
            t = time.perf_counter()
            syn = synthesize_segments(scratch, preset, lo, hi, workers=1, settings=settings)
            dt = time.perf_counter() - t
            assert syn.meta["n_segments"] == 1, syn.meta["n_segments"]
            x.append(0.5 * (i0 + i1) * step)
            cost.append(dt)
            lo_nm, hi_nm = math.exp(i0 * step), math.exp(i1 * step)
            print(f"segment {lo_nm:7.1f}-{hi_nm:7.1f} nm: {dt:6.1f} s", flush=True)
    centres = np.array([0.5 * (a + b) * step for a, b in full])
    est = float(np.sum(np.interp(centres, x, cost)))
    print(f"{preset.id} ({_label(settings)}): {len(full)} segments over "
          f"350-2500 nm; estimated {est / 60:.1f} CPU-min, {est / 60 / args.workers:.1f} min on "
          f"{args.workers} workers (from {len(x)} timed segments)")


def whole(args: argparse.Namespace) -> None:
    """The whole 350-2500 nm synthesis of a star, timed, as the service runs it (``--workers`` processes)."""
    from engine.stars.ondemand import synthesize_segments

    real = DataDir(Path(args.data))
    preset = get_star(star_id(args.teff, args.logg, args.mh))
    settings = _settings(args, preset)
    with tempfile.TemporaryDirectory() as tmp:
        scratch = _source_only(real, Path(tmp))
        t0 = time.perf_counter()
        marks = []

        def progress(fraction: float, message: str) -> None:
            marks.append((time.perf_counter() - t0, message))
            if len(marks) % 20 == 0:
                print(f"  {marks[-1][0]:7.1f} s {message}", flush=True)

        syn = synthesize_segments(scratch, preset, 350.0, 2500.0, workers=args.workers, progress=progress,
                                  settings=settings)
        dt = time.perf_counter() - t0
    print(f"{preset.id} ({_label(settings)}): whole 350-2500 nm, "
          f"{syn.meta['n_segments']} segments, {syn.grid.n} samples, in {dt:.1f} s = {dt / 60:.2f} min "
          f"on {args.workers} workers")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("e2e", "direct", "segments", "whole"))
    p.add_argument("--scratch", type=Path, default=None, help="where direct's scratch data directory goes")
    p.add_argument("--share-lines", action="store_true",
                   help="direct: the scratch directory reads the real one's cached line selections "
                        "(products/stars/lines: what any earlier star's synthesis left)")
    p.add_argument("--analytic", action="store_true",
                   help="e2e on a server with --analytic-inputs (give --data an empty folder): the cached "
                        "repeat's HTTP latency without data products")
    p.add_argument("--data", type=Path, default=default_data_root())
    p.add_argument("--teff", type=float, default=None)
    p.add_argument("--logg", type=float, default=None)
    p.add_argument("--mh", type=float, default=0.0)
    p.add_argument("--range", default="J")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--sample", type=int, default=6)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--adaptive", action="store_true",
                   help="direct, segments, whole: the built presets' transfer (SME's adaptive grid, its "
                        "default accrt) instead of the on-demand stars' fixed grid: before/after")
    p.add_argument("--methods", default=None,
                   help="direct: comma-separated methods (default ccf_division, forward_model)")
    args = p.parse_args()
    defaults = {"e2e": (4440.0, 4.59), "direct": (4440.0, 4.59), "segments": (3210.0, 4.92),
                "whole": (3210.0, 4.92)}[args.what]
    args.teff = defaults[0] if args.teff is None else args.teff
    args.logg = defaults[1] if args.logg is None else args.logg
    run = {"e2e": e2e, "direct": direct, "segments": segments, "whole": whole}[args.what]
    run(args)  # K5V, M4V by default
    return 0


if __name__ == "__main__":
    sys.exit(main())
