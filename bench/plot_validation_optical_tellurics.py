"""Optical telluric validation against molecfit (docs/validation_tellurics.md, section 5).

Usage: ``python bench/plot_validation_optical_tellurics.py --reference DIR [--out docs/figures]``

Runs :func:`engine.atmosphere.validation_optical.molecfit_optical` (Kitt Peak January,
few-nm syntheses of each band; about 30 s) against the molecfit H2O and O2
transmissions (``DIR/molecfit_std_H2O_382-927nm.fits`` and ``..._O2_...``, the
reference spectra of the validation tests) and writes
``tellurics_molecfit_o2.png``, ``tellurics_molecfit_h2o.png`` (overlays and residuals)
and ``tellurics_molecfit_widths.png`` (fitted line widths against depth, line
offsets); prints the numbers of the documentation as Markdown rows.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bench._data import scratch_data_dir
from engine.atmosphere.validation_optical import OPTICAL_BANDS, molecfit_optical

ZOOM_NM = {"O2 gamma": (627.6, 629.2), "O2 B": (687.6, 689.6), "O2 A": (763.2, 765.6),
           "H2O 720": (718.0, 719.5), "H2O 820": (822.0, 823.5), "H2O 900": (906.0, 907.5)}


def _overlays(res: dict[str, Any], names: list[str], path: Path, cia: dict[str, Any] | None = None) -> None:
    fig, axes = plt.subplots(2, len(names), figsize=(4.0 * len(names), 4.2),
                             gridspec_kw={"height_ratios": [2, 1]}, sharex="col")
    for k, name in enumerate(names):
        b = res[name]
        wl = b["wavelength_nm"]
        lo, hi = ZOOM_NM[name]
        m = (wl > lo) & (wl < hi)
        top, bot = axes[0, k], axes[1, k]
        top.plot(wl[m], b["reference"][m], lw=0.8, color="k", label="molecfit")
        top.plot(wl[m], b["model"][m], lw=0.8, color="C3", alpha=0.8, label="this engine")
        top.set_title(f"{name}: rms {100 * b['rms']:.2f} % (whole band)", fontsize=8)
        bot.plot(wl[m], (b["reference"] - b["model"])[m], lw=0.6, color="C0", label="lines only")
        if cia is not None and name in cia:
            c = cia[name]
            bot.plot(wl[m], (c["reference"] - c["model"])[m], lw=0.6, color="C1", label="with O2-O2 CIA")
            bot.legend(fontsize=6)
        bot.set_xlabel("vacuum wavelength (nm)", fontsize=8)
        if k == 0:
            top.set_ylabel("transmission")
            bot.set_ylabel("ref - model")
            top.legend(fontsize=7, loc="lower left")
        for ax in (top, bot):
            ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _widths(res: dict[str, Any], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, b in enumerate(OPTICAL_BANDS):
        p = res[b.name]["profiles"]
        axes[0].scatter(p.depth_ref, p.fwhm_ref_km_s, s=8, marker="o", color=f"C{k}",
                        label=f"{b.name} molecfit")
        axes[0].scatter(p.depth_model, p.fwhm_model_km_s, s=10, marker="x", color=f"C{k}", alpha=0.7)
        off = res[b.name]["offsets_km_s"]
        axes[1].hist(off, bins=np.linspace(-0.3, 0.3, 41), histtype="step", color=f"C{k}",
                     label=f"{b.name}: median {np.median(off):+.3f}")
    axes[0].set_xlim(0.0, 1.0)
    axes[0].set_xlabel("fitted line depth")
    axes[0].set_ylabel("fitted Gaussian FWHM (km/s)")
    axes[0].set_title("line widths against depth (o molecfit, x this engine), one R", fontsize=9)
    axes[0].legend(fontsize=6, ncol=2)
    axes[1].set_xlabel("line offset molecfit - engine (km/s)")
    axes[1].set_title("isolated-line positions (parabola vertices)", fontsize=9)
    axes[1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, required=True,
                    help="folder holding molecfit_std_H2O_382-927nm.fits and molecfit_std_O2_382-927nm.fits")
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with scratch_data_dir() as data:
        r = molecfit_optical(data, args.reference / "molecfit_std_H2O_382-927nm.fits",
                             args.reference / "molecfit_std_O2_382-927nm.fits")
    print(f"reference resolving power (fitted in O2 B, held for every band): {r['resolving_power']:.0f}")
    print("| band | nm | scale | R free | residual RMS | r | lines | median offset km/s (sd) | "
          "width ratio ref/engine | depth ratio | unmatched ref lines > 5 % |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for b in OPTICAL_BANDS:
        x = r["bands"][b.name]
        p, off = x["profiles"], x["offsets_km_s"]
        print(f"| {b.name} | {b.min_nm:g}-{b.max_nm:g} | {x['scale']:.3f} | "
              f"{x['resolving_power_free']:.0f} | "
              f"{100 * x['rms']:.2f} % | {x['correlation']:.4f} | {off.size} / {p.centre_nm.size} | "
              f"{np.median(off):+.3f} ({np.std(off):.3f}) | {np.median(p.width_ratio):.3f} | "
              f"{np.median(p.depth_ref / p.depth_model):.3f} | {x['unmatched_nm'].size} |")
    print("\nO2 with the O2-O2 continua (CIA) in the synthesis:")
    for name, x in r["o2_with_cia"].items():
        print(f"| {name} | scale {x['scale']:.3f} | rms {100 * x['rms']:.2f} % | "
              f"EW ref {x['ew_ref_nm']:.4f} nm, engine {x['ew_model_nm']:.4f} nm |")
    print("\nO2 band depths at the A band's airmass:")
    print("| band | EW molecfit (nm) | EW engine at A's scale (nm) | ratio | own scale / A's |")
    print("|---|---|---|---|---|")
    for name, x in r["o2_matched"].items():
        print(f"| {name} | {x['ew_ref_nm']:.4f} | {x['ew_model_nm']:.4f} | {x['ew_ratio']:.3f} | "
              f"{x['scale_over_a']:.3f} |")
    a = r["bands"]["O2 A"]["unmatched_nm"]
    print(f"\nO2 A: {a.size} reference features the engine lacks, e.g. {np.round(a[:8], 3).tolist()} nm")
    for b in OPTICAL_BANDS:
        p = r["bands"][b.name]["profiles"]
        if b.species != "h2o":
            continue
        q = np.quantile(p.depth_model, [0.0, 1 / 3, 2 / 3, 1.0])
        rows = []
        for lo, hi in itertools.pairwise(q):
            s = (p.depth_model >= lo) & (p.depth_model <= hi)
            rows.append(f"depth {lo:.2f}-{hi:.2f}: width {np.median(p.width_ratio[s]):.3f}, "
                        f"depth {np.median(p.depth_ref[s] / p.depth_model[s]):.3f}")
        print(f"{b.name} ratios by depth tercile: " + "; ".join(rows))
    print("\nDepth ratio ref/engine against the lower-state energy E'' (unsaturated isolated lines):")
    print("| band | lines | E'' (cm-1) | slope of ln ratio (1e-4 per cm-1) | r | "
          "1/T_ref - 1/T_engine (1e-5/K) |")
    print("|---|---|---|---|---|---|")
    for b in OPTICAL_BANDS:
        t = r["bands"][b.name]["temperature"]
        print(f"| {b.name} | {t['n_lines']} | {t['elower_min']:.0f}-{t['elower_max']:.0f} | "
              f"{1e4 * t['slope_per_cm1']:+.2f} | {t['correlation']:.2f} | {1e5 * t['delta_inv_t']:+.1f} |")
    _overlays(r["bands"], ["O2 gamma", "O2 B", "O2 A"], args.out / "tellurics_molecfit_o2.png",
              r["o2_with_cia"])
    _overlays(r["bands"], ["H2O 720", "H2O 820", "H2O 900"], args.out / "tellurics_molecfit_h2o.png")
    _widths(r["bands"], args.out / "tellurics_molecfit_widths.png")


if __name__ == "__main__":
    main()
