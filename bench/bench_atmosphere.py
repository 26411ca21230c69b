"""Benchmark: build one telluric site-month product, 350-2500 nm, and print the figure.

Usage: ``python bench/bench_atmosphere.py [--site kitt_peak] [--month 7] [--min-nm 350] [--max-nm 2500]``

Builds through the same code path as ``telluric-rv data build`` into a temporary data
directory whose raw sources link to the user's data cache.  Prints wall time, CPU
time, per-stage timings, the file size and peak memory.  Not a test: no assertions.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time

from bench._data import scratch_data_dir
from engine.atmosphere.products import telluric_product
from engine.data import build_products


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="kitt_peak")
    ap.add_argument("--month", type=int, default=7)
    ap.add_argument("--min-nm", type=float, default=350.0)
    ap.add_argument("--max-nm", type=float, default=2500.0)
    args = ap.parse_args()
    with scratch_data_dir() as data:
        product = telluric_product(args.site, args.month)
        product = dataclasses.replace(
            product, params={**product.params, "min_nm": args.min_nm, "max_nm": args.max_nm}
        )
        stages: list[tuple[float, str]] = []
        t0, c0 = time.perf_counter(), time.process_time()

        def progress(pid: str, frac: float, msg: str) -> None:
            if not stages or stages[-1][1].split(":")[0] != msg.split(":")[0]:
                stages.append((time.perf_counter() - t0, msg))

        build_products([product], data, progress=progress)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        size = data.product(product.relpath).stat().st_size
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"site-month {args.site}/{args.month:02d}, {args.min_nm:.0f}-{args.max_nm:.0f} nm")
    for t, msg in stages:
        print(f"  {t:7.1f} s  {msg}")
    print(f"wall {wall:.1f} s, cpu {cpu:.1f} s, file {size / 1e6:.1f} MB, peak RSS {peak_mb:.0f} MB")
    print(f"24 site-months, serial: ~{24 * wall / 60:.1f} min")


if __name__ == "__main__":
    main()
