"""K-band N2O of the products (PSG route) against molecfit's N2O (docs/validation_tellurics.md, section 7).

Usage: ``python bench/validation_n2o.py --reference DIR``

Runs :func:`engine.atmosphere.validation_dry.molecfit_n2o` (Kitt Peak January, the
products' synthesis of N2O over each band; a few seconds) against
``DIR/molecfit_std_N2O_994-2483nm.fits`` (the reference spectra of the validation
tests) and prints the documentation's table as Markdown rows.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench._data import scratch_data_dir
from engine.atmosphere.validation_dry import N2O_BANDS, molecfit_n2o


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, required=True,
                    help="folder holding molecfit_std_N2O_994-2483nm.fits")
    args = ap.parse_args()
    with scratch_data_dir() as data:
        r = molecfit_n2o(data, args.reference / "molecfit_std_N2O_994-2483nm.fits")
    obs = r["observation"]
    print(f"reference: airmass {obs['airmass']:.3f}, surface pressure {obs['pressure_hpa']:.1f} hPa; "
          f"engine Kitt Peak January {r['surface_pressure_hpa']:.1f} hPa; "
          f"expected scale X P_ref / P_site = {r['expected_scale']:.3f}")
    print("| band | nm | r | lines | median offset km/s (sd) | FWHM ratio ref/engine | R free | "
          "fitted scale / expected | W ref (nm) | W engine at expected scale (nm) | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for b in N2O_BANDS:
        x = r["bands"][b.name]
        print(f"| {b.name} | {b.min_nm:g}-{b.max_nm:g} | {x['correlation']:.4f} | {x['n_lines']} | "
              f"{x['offset_km_s']:+.3f} ({x['offset_sd_km_s']:.3f}) | {x['fwhm_ratio']:.3f} | "
              f"{x['resolving_power']:.0f} | {x['scale_over_expected']:.3f} | {x['ew_ref_nm']:.4f} | "
              f"{x['ew_matched_nm']:.4f} | {x['ew_ratio_matched']:.3f} |")


if __name__ == "__main__":
    main()
