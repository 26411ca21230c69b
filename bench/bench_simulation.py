"""Benchmark: one full simulation (365 nights x 230 orders x 5 methods, R = 120k, M dwarf).

Uses the built data products when they exist (``--data DIR``, default the user's data
directory), else analytic inputs with a realistic line density over 350-2500 nm on
the native grid (step 1e-6).  Prints wall time and peak memory (this process and
the largest worker); asserts nothing.  Goal: <= 60 s and < 4 GB on 2 cores.

    .venv/bin/python bench/bench_simulation.py [--workers 2] [--orders 230] [--nights 365]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

from engine.data import DataDir
from engine.sim import METHODS, SimulationConfig, analytic_inputs, budget, load_inputs, run_simulation
from engine.sim.inputs import REALISTIC_BANDS_NM
from engine.sim.presets import BANDS, INSTRUMENTS


def _cpu_s() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _peak_mb(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # Linux: kB


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--orders", type=int, default=230)
    ap.add_argument("--nights", type=int, default=365)
    ap.add_argument("--min-nm", type=float, default=350.0)
    ap.add_argument("--max-nm", type=float, default=2500.0)
    ap.add_argument("--data", type=Path, default=Path.home() / ".cache" / "telluric-rv")
    ap.add_argument("--analytic", action="store_true", help="force analytic inputs")
    a = ap.parse_args(argv)
    cfg = SimulationConfig(n_orders=a.orders, n_nights=a.nights, min_nm=a.min_nm, max_nm=a.max_nm,
                           methods=METHODS)
    t0 = time.perf_counter()
    source = "analytic"
    inputs = None
    if not a.analytic:
        try:
            inputs = load_inputs(cfg, DataDir(a.data))
            source = f"data products in {a.data}"
        except Exception as exc:  # products absent or incomplete: analytic fallback
            print(f"data products unavailable ({type(exc).__name__}: {str(exc)[:120]}); analytic inputs")
    if inputs is None:
        inputs = analytic_inputs(cfg, seed=1, star_lines_per_nm=30.0, telluric_lines_per_nm=3.0,
                                 species=tuple(REALISTIC_BANDS_NM), telluric_bands=REALISTIC_BANDS_NM)
    t_in = time.perf_counter() - t0
    print(f"inputs: {source}; {inputs.star_grid.n} native samples; {t_in:.1f} s")
    t1 = time.perf_counter()
    c1 = _cpu_s()
    res = run_simulation(cfg, inputs, workers=a.workers)
    wall = time.perf_counter() - t1
    cpu = _cpu_s() - c1
    print(f"simulation: {cfg.n_nights} nights x {cfg.n_orders} orders x {len(cfg.methods)} methods, "
          f"R={cfg.resolving_power:.0f}, workers={a.workers}: {wall:.1f} s "
          f"({wall / cfg.n_orders * a.workers:.2f} s per order per worker)")
    print(f"CPU time, all processes: {cpu:.1f} s ({cpu / cfg.n_orders:.2f} s per order); on 2 idle cores "
          f"the wall time would be ~{cpu / max(a.workers, 1):.0f} s (this machine is shared: load "
          f"{os.getloadavg()[0]:.1f})")
    print(f"peak RSS: main {_peak_mb(resource.RUSAGE_SELF):.0f} MB, "
          f"largest worker {_peak_mb(resource.RUSAGE_CHILDREN):.0f} MB")
    rows = budget(res, [INSTRUMENTS["EFE_VIS"], INSTRUMENTS["EFE_NIR"], BANDS["J"], BANDS["K"]])
    for r in rows:
        figs = "  ".join(f"{m}={b.rms_m_s:.3g}" for m, b in r.methods.items())
        print(f"  {r.name:8s} n={r.n_orders:3d} photon@100={r.photon_limited_m_s:.3g} m/s  {figs}")
    print(f"warnings: {len(res.warnings)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
