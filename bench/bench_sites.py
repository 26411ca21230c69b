"""A never-seen site: its on-demand products, its budget, and the cached repeat.

Parts (``--part``, default all):

``windows``
    In a scratch data directory (the pinned sources linked from the user's), the
    products a K-band budget of a never-seen site needs: the GDAS PWV climatology of
    La Silla and its 12 months of tiles (2000-2400 nm), then a custom site's tiles
    (no GDAS), built by :func:`engine.sim.inputs.products.prepare_inputs` on ``--jobs``
    processes.  Prints the wall time of each and per month-window.
``whole``
    A new custom site's 12 whole months (the tiles of 350-2500 nm plus the margins),
    built by :func:`engine.sim.inputs.products.prepare_inputs` on ``--jobs`` processes in
    a scratch data directory: the wall time and the tiles built.
``estimate``
    The 12 whole-range months of a new site, estimated from the build times the
    user's Kitt Peak and Maunakea products recorded in their sidecars (the same
    builder over 348-2512 nm), divided over ``--jobs`` cores.
``e2e``
    ``POST /v1/budgets`` of a never-seen site, K band only, against a real server on a
    scratch data directory holding links to the user's built products (needs the
    user's ``stars/M2V``; skipped with a message otherwise), then the cached repeat.
``cached``
    A live ``--analytic-inputs`` server: a custom site's budget once, then the cached
    repeat's round trip (median of 50).
``engine_k``
    Without a built star product: a custom site's K band (2000-2400 nm, 21 orders, 365
    nights, R = 120,000) from nothing to the budget in the engine, its 12 windows built,
    its inputs read from them (the star an analytic stand-in) and simulated on
    ``--jobs`` workers: the figure ``e2e`` measures, less the HTTP and job overheads.

Run: ``PYTHONPATH=$PWD python bench/bench_sites.py [--part windows] [--jobs 2] [--gdas-raw DIR]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from bench._server import start_server
from engine.atmosphere.sites import custom_site
from engine.atmosphere.synthesis import SYNTHESIS_SOURCES
from engine.data import SOURCES, DataDir, ensure_source
from engine.data.products import product_status
from engine.sim import SimulationConfig
from engine.sim.inputs.products import prepare_inputs
from engine.stars.products import star_product
from service.config import default_data_root

K = {"min_nm": 2000.0, "max_nm": 2400.0}
PWV = [1.5, 1.6, 1.8, 2.0, 2.5, 3.0, 4.0, 4.2, 3.5, 2.5, 2.0, 1.7]
CUSTOM = {"latitude_deg": 28.76, "longitude_deg": -17.88, "altitude_m": 2396.0, "pwv_median_mm": PWV,
          "profile": "std"}


def _scratch(root: Path, gdas_raw: Path | None) -> DataDir:
    real = DataDir(default_data_root())
    data = DataDir(root)
    (data.root / "raw").mkdir(parents=True)
    for sid in SYNTHESIS_SOURCES:
        data.raw(sid).symlink_to(ensure_source(SOURCES[sid], real), target_is_directory=True)
    gdas = gdas_raw if gdas_raw is not None else ensure_source(SOURCES["gdas_profiles"], real)
    data.raw("gdas_profiles").symlink_to(Path(gdas), target_is_directory=True)
    return data


def part_windows(jobs: int, gdas_raw: Path | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        data = _scratch(Path(tmp), gdas_raw)
        for label, site in (("la_silla", "la_silla"), ("custom", custom_site(**CUSTOM).id)):
            cfg = SimulationConfig(site=site, n_orders=21, **K)
            t0 = time.perf_counter()
            stages: dict[str, float] = {}

            def progress(stage: str, f: float, msg: str, t0: float = t0,
                         stages: dict[str, float] = stages) -> None:
                if "_pwv" in msg and "built" in msg:
                    stages["gdas_pwv_s"] = round(time.perf_counter() - t0, 2)

            built = prepare_inputs(cfg, data, progress=progress, jobs=jobs)
            wall = time.perf_counter() - t0
            n_win = sum(1 for b in built if b.startswith("tellurics/"))
            lbl_s = wall - stages.get("gdas_pwv_s", 0.0)
            out[label] = {"built": len(built), "windows": n_win, "wall_s": round(wall, 2), **stages,
                          "per_month_window_cpu_s": round(lbl_s * jobs / n_win, 2)}
            print(label, json.dumps(out[label]), flush=True)
            t1 = time.perf_counter()
            again = prepare_inputs(cfg, data, jobs=jobs)
            out[label]["repeat_s"] = round(time.perf_counter() - t1, 3)
            assert again == [], again
    return out


def part_whole(jobs: int, gdas_raw: Path | None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        data = _scratch(Path(tmp), gdas_raw)
        cfg = SimulationConfig(site=custom_site(**CUSTOM).id)  # the default coverage: 350-2500 nm
        t0 = time.perf_counter()
        built = prepare_inputs(cfg, data, jobs=jobs)
        out = {"wall_s": round(time.perf_counter() - t0, 1), "tiles": len(built), "jobs": jobs}
    print("whole", json.dumps(out), flush=True)
    return out


def part_estimate(jobs: int) -> dict[str, Any]:
    real = DataDir(default_data_root())
    secs = []
    for site in ("kitt_peak", "maunakea"):
        for m in range(1, 13):
            side = real.product(f"tellurics/{site}/{m:02d}.npz.json")
            if side.exists():
                secs.append(float(json.loads(side.read_text())["build_seconds"]))
    if not secs:
        return {"skipped": "no built telluric products in the user's data directory"}
    per = statistics.median(secs)
    out = {"n_sidecars": len(secs), "median_month_348_2512_s": round(per, 1),
           "estimate_12_months_s": round(12 * per / jobs, 1), "jobs": jobs}
    print("estimate", json.dumps(out), flush=True)
    return out


def _post_until_done(url: str, body: dict[str, Any],
                     timeout_s: float = 900.0) -> tuple[float, dict[str, Any]]:
    t0 = time.perf_counter()
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=60)
    if r.status_code == 202:
        location = r.headers["location"]
        while (job := httpx.get(f"{url}{location}", timeout=30).json())["state"] in ("queued", "running"):
            if time.perf_counter() - t0 > timeout_s:
                raise TimeoutError(job)
            time.sleep(0.2)
        if job["state"] != "done":
            raise RuntimeError(job)
        r = httpx.post(f"{url}/v1/budgets", json=body, timeout=60)
    r.raise_for_status()
    return time.perf_counter() - t0, dict(r.json())


def _repeat_ms(url: str, body: dict[str, Any], n: int = 50) -> float:
    times = []
    with httpx.Client(timeout=30) as client:
        for _ in range(n):
            t0 = time.perf_counter()
            r = client.post(f"{url}/v1/budgets", json=body)
            times.append((time.perf_counter() - t0) * 1e3)
            assert r.status_code == 200, r.text
    return round(statistics.median(times), 3)


def part_cached() -> dict[str, Any]:
    body = {"site": CUSTOM, "resolving_power": 30000, "nights": {"n_nights": 20},
            "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
            "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"}]}
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = start_server("--analytic-inputs", env={"TELLURIC_RV_DATA": tmp}, quiet=True)
        try:
            first, _ = _post_until_done(url, body)
            base = {k: v for k, v in body.items() if k != "site"}
            _post_until_done(url, base)
            out = {"first_s": round(first, 2), "repeat_median_ms": _repeat_ms(url, body),
                   "baseline_kitt_peak_repeat_median_ms": _repeat_ms(url, base)}
        finally:
            stop_server(proc)
    print("cached", json.dumps(out), flush=True)
    return out


def part_e2e(gdas_raw: Path | None) -> dict[str, Any]:
    real = DataDir(default_data_root())
    if product_status(star_product("M2V"), real)["state"] != "built":
        out = {"skipped": "stars/M2V is not built in the user's data directory (telluric-rv data build)"}
        print("e2e", json.dumps(out), flush=True)
        return out
    with tempfile.TemporaryDirectory() as tmp:
        data = _scratch(Path(tmp), gdas_raw)
        for rel in ("tellurics/kitt_peak", "tellurics/maunakea", "stars", "sites"):
            (data.products / rel).parent.mkdir(parents=True, exist_ok=True)
            (data.products / rel).symlink_to(real.products / rel, target_is_directory=True)
        proc, url = start_server("--workers", "1", env={"TELLURIC_RV_DATA": tmp}, quiet=True)
        try:
            body = {"site": "calar_alto", "ranges": [{"preset": "K"}]}
            wall, budget = _post_until_done(url, body)
            out = {"site": "calar_alto", "post_to_budget_s": round(wall, 1),
                   "repeat_median_ms": _repeat_ms(url, body), "simulation_id": budget["simulation_id"]}
        finally:
            stop_server(proc)
    print("e2e", json.dumps(out), flush=True)
    return out


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    proc.terminate()
    proc.wait(timeout=30)


def part_engine_k(jobs: int, gdas_raw: Path | None) -> dict[str, Any]:
    import engine.stars
    from engine.grid import LogGrid
    from engine.sim import budget, load_inputs, run_simulation
    from engine.sim.inputs.analytic import gaussian_line_optical_depth
    from engine.sim.setup.ranges import resolve_range
    from engine.stars.spectrum import StellarSpectrum

    def star(data: DataDir, preset: Any, *, min_nm: float, max_nm: float) -> StellarSpectrum:
        g = LogGrid.covering(min_nm, max_nm)
        centers = list(np.arange(min_nm + 0.3, max_nm, 0.7))  # a line per 0.7 nm
        flux = np.exp(-gaussian_line_optical_depth(g, centers, [0.4] * len(centers), 4.0))
        return StellarSpectrum(g, flux, preset, {})

    engine.stars.load_star = star  # type: ignore[assignment]  # the bench's stand-in star
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        data = _scratch(Path(tmp), gdas_raw)
        real = DataDir(default_data_root())  # the default mismatched site's whole products, linked
        (data.products / "tellurics").mkdir(parents=True)
        (data.products / "tellurics" / "maunakea").symlink_to(real.products / "tellurics" / "maunakea",
                                                             target_is_directory=True)
        cfg = SimulationConfig(site=custom_site(**CUSTOM).id, n_orders=21, **K)
        t0 = time.perf_counter()
        prepare_inputs(cfg, data, jobs=jobs)
        t1 = time.perf_counter()
        inputs = load_inputs(cfg, data)
        t2 = time.perf_counter()
        res = run_simulation(cfg, inputs, workers=jobs)
        rows = budget(res, [resolve_range("K")])
        t3 = time.perf_counter()
        out = {"windows_s": round(t1 - t0, 1), "inputs_s": round(t2 - t1, 1), "simulate_s": round(t3 - t2, 1),
               "total_s": round(t3 - t0, 1), "K_rows": len(rows)}
    print("engine_k", json.dumps(out), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("windows", "whole", "estimate", "e2e", "cached", "engine_k", "all"),
                    default="all")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--gdas-raw", type=Path, default=None,
                    help="an extracted gdas_profiles source (default: the user's, fetched if missing)")
    args = ap.parse_args()
    res: dict[str, Any] = {}
    if args.part in ("estimate", "all"):
        res["estimate"] = part_estimate(args.jobs)
    if args.part == "whole":  # minutes of both cores: only when asked for
        res["whole"] = part_whole(args.jobs, args.gdas_raw)
    if args.part in ("windows", "all"):
        res["windows"] = part_windows(args.jobs, args.gdas_raw)
    if args.part in ("cached", "all"):
        res["cached"] = part_cached()
    if args.part in ("e2e", "all"):
        res["e2e"] = part_e2e(args.gdas_raw)
    if args.part in ("engine_k", "all"):
        res["engine_k"] = part_engine_k(args.jobs, args.gdas_raw)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
