"""linemake line lists (MOOG format) as arrays ready for SME.

The pinned ``moogpy`` archive ships the linemake lists (Placco et al. 2021, RNAAS 5,
92) in MOOG's format: wavelength (A, **air**), species code, excitation potential
(eV), log gf, [damping], [D0], source.  Species codes are ``Z.ion`` for atoms
(``26.1`` = Fe II) and ``AB[C].iiijj`` for molecules (``822.01646`` = 46Ti16O: the
integer part lists the elements two digits each, the decimal part their masses).

What this module does to them, and why
--------------------------------------
* **Air to vacuum** (Morton 2000, ApJS 130, 403, via :func:`engine.stars.airvac`):
  the engine works in vacuum throughout.
* **Isotopologues**: linemake's molecular gf values are *not* scaled by isotopic
  abundance (MOOG applies ratios at run time; equal mean log gf of the four CO
  isotopologues confirms it), while SME treats ``CO`` as one species.  We add
  ``log10`` of the natural isotopic fractions (IUPAC, Berglund & Wieser 2011,
  Pure Appl. Chem. 83, 397) of each atom to log gf.
* **48TiO is missing** from this copy of the Plez TiO list (only 46, 47, 49 and
  50TiO: 3.3 M lines).  With ``tio_mode="renormalise"`` (default) the four present
  isotopologues share the *total* Ti abundance in proportion to their natural
  fractions, so the TiO band opacity is right while individual line positions are
  those of the minor isotopologues (isotope shifts of a few 0.1 A); ``"natural"``
  keeps only their natural 26 %.  Band strengths matter more for the RV
  information content and telluric blending than line-by-line TiO positions, which
  no TiO list reproduces to better than ~0.1 A anyway.
* **Hydrogen** (species 1.0) is dropped: SME's hydrogen-line treatment needs its
  own profile tables, linemake's H lines come out saturated (see DATA_SOURCES).  The
  Balmer/Paschen/Brackett lines are therefore absent from the synthetic spectra.
* **H2** (quadrupole, negligible) is dropped.

Damping: linemake gives no radiative/Stark constants and only a few van der Waals
ones; SME computes approximate values when they are zero (Unsöld for van der Waals,
classical radiative, Cowley-type Stark; Valenti & Piskunov 1996).
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from engine.stars.airvac import air_to_vacuum_nm

__all__ = ["ELEMENTS", "LIST_FILES", "LineArrays", "read_linemake", "species_name"]

LIST_FILES: tuple[str, ...] = (
    "moogatom.gz", "moogtio.gz", "moogh2o.gz", "moogfeh.gz", "moogco.gz", "moogcn.gz",
    "mooghyd.gz", "moogsih.gz", "moogsio.gz", "moogc2.gz", "mooghcl.gz", "mooghf.gz",
)

ELEMENTS: tuple[str, ...] = (
    "H", "He", "Li", "Be", "B", "C", "N", "O", "F", "Ne", "Na", "Mg", "Al", "Si", "P", "S",
    "Cl", "Ar", "K", "Ca", "Sc", "Ti", "V", "Cr", "Mn", "Fe", "Co", "Ni", "Cu", "Zn", "Ga",
    "Ge", "As", "Se", "Br", "Kr", "Rb", "Sr", "Y", "Zr", "Nb", "Mo", "Tc", "Ru", "Rh", "Pd",
    "Ag", "Cd", "In", "Sn", "Sb", "Te", "I", "Xe", "Cs", "Ba", "La", "Ce", "Pr", "Nd", "Pm",
    "Sm", "Eu", "Gd", "Tb", "Dy", "Ho", "Er", "Tm", "Yb", "Lu", "Hf", "Ta", "W", "Re", "Os",
    "Ir", "Pt", "Au", "Hg", "Tl", "Pb", "Bi", "Po", "At", "Rn", "Fr", "Ra", "Ac", "Th", "Pa", "U",
)

#: MOOG molecule code -> SME species name (the molecules SME's equation of state knows)
MOLECULES: dict[int, str] = {
    822: "TiO", 10108: "H2O", 126: "FeH", 608: "CO", 607: "CN", 108: "OH", 106: "CH",
    107: "NH", 114: "SiH", 814: "SiO", 606: "C2", 117: "HCl", 109: "HF", 112: "MgH", 120: "CaH",
}

#: natural isotopic fractions (Berglund & Wieser 2011), by (Z, mass number)
_ISOTOPE_FRACTION: dict[tuple[int, int], float] = {
    (1, 1): 0.999885, (6, 12): 0.9893, (6, 13): 0.0107, (7, 14): 0.99636, (7, 15): 0.00364,
    (8, 16): 0.99757, (8, 17): 0.00038, (8, 18): 0.00205, (9, 19): 1.0,
    (14, 28): 0.92223, (14, 29): 0.04685, (14, 30): 0.03092, (17, 35): 0.7576, (17, 37): 0.2424,
    (22, 46): 0.0825, (22, 47): 0.0744, (22, 48): 0.7372, (22, 49): 0.0541, (22, 50): 0.0518,
}
_TIO_PRESENT = (46, 47, 49, 50)


@dataclass(frozen=True)
class LineArrays:
    """A line list as parallel arrays (vacuum wavelengths, nm).

    Attributes
    ----------
    wl_vac_nm : ndarray
        Vacuum wavelength, nm (sorted).
    species : ndarray of str
        SME species names, e.g. ``"Fe 1"``, ``"TiO 1"``.
    excit_ev, loggf : ndarray
        Lower-level excitation (eV) and log gf (isotope-scaled for molecules).
    gamvw : ndarray
        van der Waals damping as given (0 = SME's approximation).
    """

    wl_vac_nm: NDArray[np.float64]
    species: NDArray[np.str_]
    excit_ev: NDArray[np.float64]
    loggf: NDArray[np.float64]
    gamvw: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.wl_vac_nm.size)

    def select(self, min_nm: float, max_nm: float) -> LineArrays:
        """Lines with ``min_nm <= wl <= max_nm``."""
        i0, i1 = np.searchsorted(self.wl_vac_nm, [min_nm, max_nm])
        return LineArrays(*(getattr(self, f)[i0:i1] for f in
                            ("wl_vac_nm", "species", "excit_ev", "loggf", "gamvw")))


def species_name(code: float) -> tuple[str | None, float]:
    """SME species name and log10 isotope scaling of one MOOG species code.

    Returns ``(None, 0)`` for species that are dropped (hydrogen, H2, unknown).

    Examples
    --------
    >>> species_name(26.1)
    ('Fe 2', 0.0)
    """
    text = f"{code:.5f}"
    whole, frac = text.split(".")
    iw = int(whole)
    if iw < 100:  # atom
        z, ion = iw, round(float("0." + frac) * 10)
        if z == 1 or z > len(ELEMENTS):
            return None, 0.0
        return f"{ELEMENTS[z - 1]} {ion + 1}", 0.0
    name = MOLECULES.get(iw)
    if name is None:
        return None, 0.0
    if int(frac) == 0:
        return f"{name} 1", 0.0
    digits = whole if len(whole) % 2 == 0 else "0" + whole
    zs = [int(digits[k : k + 2]) for k in range(0, len(digits), 2)]
    masses = [int(frac[:3]), int(frac[3:])] if len(zs) == 2 else []
    scale = 0.0
    for z, a in zip(zs, masses, strict=False):
        f = _ISOTOPE_FRACTION.get((z, a))
        if f is None:
            return None, 0.0
        scale += math.log10(f)
    return f"{name} 1", scale


def _read_file(path: Path) -> tuple[NDArray[np.float64], ...]:
    with gzip.open(path, "rb") as fh:
        raw = fh.read()
    lines = raw.splitlines()
    # MOOG format: 10-character fields; the damping column (41-50) is often blank
    wl = np.array([s[0:10] for s in lines], dtype=np.float64)
    code = np.array([s[10:20] for s in lines], dtype=np.float64)
    ep = np.array([s[20:30] for s in lines], dtype=np.float64)
    gf = np.array([s[30:40] for s in lines], dtype=np.float64)
    damp_txt = [s[40:50].strip() for s in lines]
    damp = np.array([float(d) if d else 0.0 for d in damp_txt], dtype=np.float64)
    del raw
    return wl, code, ep, gf, damp


def read_linemake(
    data_dir: Path,
    files: Sequence[str] = LIST_FILES,
    *,
    tio_mode: str = "renormalise",
    min_nm: float | None = None,
    max_nm: float | None = None,
) -> LineArrays:
    """Read, convert and merge linemake lists (see the module notes).

    Parameters
    ----------
    data_dir : Path
        Folder with the ``moog*.gz`` files.
    files : sequence of str
        Which lists to read.
    tio_mode : {"renormalise", "natural"}
        How to weight the TiO isotopologues present (48TiO is missing).
    min_nm, max_nm : float, optional
        Keep only lines in this vacuum range.

    Raises
    ------
    ValueError
        For an unknown ``tio_mode`` or a missing file.
    """
    if tio_mode not in ("renormalise", "natural"):
        raise ValueError(f"tio_mode must be 'renormalise' or 'natural', got {tio_mode!r}")
    for name in files:
        if not (Path(data_dir) / name).exists():
            raise ValueError(
                f"line list {Path(data_dir) / name} not found; run `telluric-rv data build --only stars`"
            )
    full = _read_all(str(Path(data_dir).resolve()), tuple(files), tio_mode)
    lo = -np.inf if min_nm is None else min_nm
    hi = np.inf if max_nm is None else max_nm
    return full.select(lo, hi)


@lru_cache(maxsize=2)
def _read_all(data_dir: str, files: tuple[str, ...], tio_mode: str) -> LineArrays:
    """Parse and convert whole lists once per process (8 s for all of them)."""
    tio_boost = 0.0
    if tio_mode == "renormalise":
        present = sum(_ISOTOPE_FRACTION[(22, a)] for a in _TIO_PRESENT)
        tio_boost = -math.log10(present)
    parts: list[tuple[NDArray[np.float64], NDArray[np.str_], NDArray[np.float64], NDArray[np.float64],
                      NDArray[np.float64]]] = []
    for name in files:
        path = Path(data_dir) / name
        wl_a, code, ep, gf, damp = _read_file(path)
        wl = air_to_vacuum_nm(wl_a / 10.0)
        keep = np.isfinite(wl)
        ucode, inv = np.unique(code[keep], return_inverse=True)
        mapped = [species_name(float(c)) for c in ucode]
        names = np.array([m[0] or "" for m in mapped], dtype="U8")
        scale = np.array([m[1] + (tio_boost if (m[0] == "TiO 1") else 0.0) for m in mapped])
        sp = names[inv]
        ok = sp != ""
        parts.append((wl[keep][ok], sp[ok], ep[keep][ok], gf[keep][ok] + scale[inv][ok], damp[keep][ok]))
    wl = np.concatenate([p[0] for p in parts])
    order = np.argsort(wl, kind="stable")
    return LineArrays(
        wl_vac_nm=wl[order],
        species=np.concatenate([p[1] for p in parts])[order],
        excit_ev=np.concatenate([p[2] for p in parts])[order],
        loggf=np.concatenate([p[3] for p in parts])[order],
        gamvw=np.concatenate([p[4] for p in parts])[order],
    )
