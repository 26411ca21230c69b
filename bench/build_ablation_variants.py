"""Build the variant products of the ablation's product-level choices (docs/fidelity.md).

    python bench/build_ablation_variants.py OUT [--tio-window 585 731] [--line-cut-window 1090 1312]

writes ``OUT/tio_natural`` (the M dwarf with natural TiO abundances over the window) and
``OUT/line_cut`` (telluric states of both sites x 12 months with the line cut at 1e-8
over the window), then prints the build times.  Pass them to
``telluric-rv ablate --variant-data OUT/tio_natural --variant-data OUT/line_cut``.
The data directory in use (``TELLURIC_RV_DATA``) is only read.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from service.config import get_data_dir
from service.study.ablation_variants import build_line_cut_variant, build_tio_variant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--tio-window", type=float, nargs=2, default=(585.0, 731.0), metavar=("MIN_NM", "MAX_NM"))
    ap.add_argument("--line-cut-window", type=float, nargs=2, default=(1090.0, 1312.0),
                    metavar=("MIN_NM", "MAX_NM"))
    ap.add_argument("--tau-min", type=float, default=1e-8)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    data = get_data_dir()
    t = time.perf_counter()
    build_line_cut_variant(data, args.out / "line_cut", *args.line_cut_window, tau_min=args.tau_min)
    print(f"line cut {args.tau_min:g} over {args.line_cut_window[0]:g}-{args.line_cut_window[1]:g} nm, "
          f"2 sites x 12 months: {time.perf_counter() - t:.0f} s")
    t = time.perf_counter()
    build_tio_variant(data, args.out / "tio_natural", *args.tio_window, workers=args.workers)
    lo, hi = args.tio_window
    print(f"TiO natural over {lo:g}-{hi:g} nm: {time.perf_counter() - t:.0f} s")


if __name__ == "__main__":
    main()
