"""HITRAN 160-character line records and TIPS partition functions.

The HITRAN line-by-line format (Rothman et al. 1998, HITRAN2004 onward) stores per
transition: molecule and isotopologue number, vacuum wavenumber nu (cm-1), intensity
S_ref at T_ref = 296 K (cm-1 / (molecule cm-2), already weighted by natural isotopic
abundance), Einstein A, air- and self-broadened Lorentz HWHM at 1 atm and 296 K
(cm-1/atm), lower-state energy E'' (cm-1), the temperature exponent n_air of the
air width and the air pressure shift delta_air (cm-1/atm).

Intensity at temperature T (HITRAN definitions, e.g. Simeckova et al. 2006):

.. math::

    S(T) = S_{ref} \\frac{Q(T_{ref})}{Q(T)}
           \\frac{\\exp(-c_2 E''/T)}{\\exp(-c_2 E''/T_{ref})}
           \\frac{1 - \\exp(-c_2 \\nu / T)}{1 - \\exp(-c_2 \\nu / T_{ref})}

with :math:`c_2 = hc/k_B` = 1.4388 cm K and Q the total internal partition sum (TIPS,
Gamache et al. 2017), here the LBLRTM v12.11 TIPS table of the ``lblrtm_continua``
source, linearly interpolated in T (1 K steps on 60-3010 K).

Lorentz half width at pressure P (atm), partial pressure P_self:

.. math::

    \\gamma_L(P, T) = (T_{ref}/T)^{n_{air}}
        \\left[\\gamma_{air}(P - P_{self}) + \\gamma_{self} P_{self}\\right],
    \\qquad \\nu^* = \\nu + \\delta_{air} P .
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from engine.constants import C2_CM_K

__all__ = [
    "HITRAN_MOLECULE_IDS",
    "T_REF_K",
    "HitranFormatError",
    "LineList",
    "PartitionFunction",
    "isotopologue_mass_amu",
    "load_partition_function",
    "parse_hitran",
]

T_REF_K: float = 296.0  # K, HITRAN reference temperature
RECORD_LENGTH = 160

HITRAN_MOLECULE_IDS: dict[str, int] = {"h2o": 1, "co2": 2, "o3": 3, "n2o": 4, "co": 5, "ch4": 6, "o2": 7}

# Isotopologue masses (amu), HITRAN isotopologue numbering (HITRANonline "isotopologues").
_MASS_AMU: dict[tuple[int, int], float] = {
    (1, 1): 18.010565,
    (1, 2): 20.014811,
    (1, 3): 19.014780,
    (1, 4): 19.016740,
    (1, 5): 21.020985,
    (1, 6): 20.020956,
    (1, 7): 20.022915,
    (2, 1): 43.989830,
    (2, 2): 44.993185,
    (2, 3): 45.994076,
    (2, 4): 44.994045,
    (2, 5): 46.997431,
    (2, 6): 45.997400,
    (2, 7): 47.998322,
    (2, 8): 46.998291,
    (2, 9): 45.998262,
    (2, 10): 49.001675,
    (2, 11): 48.001646,
    (2, 12): 47.001618,
    (4, 1): 44.001062,
    (4, 2): 44.998096,
    (4, 3): 44.998096,
    (4, 4): 46.005308,
    (4, 5): 45.005278,
    (5, 1): 27.994915,
    (6, 1): 16.031300,
    (6, 2): 17.034655,
    (6, 3): 17.037475,
    (6, 4): 18.040830,
    (7, 1): 31.989830,
    (7, 2): 33.994076,
    (7, 3): 32.994045,
}


def isotopologue_mass_amu(mol: NDArray[np.int64], iso: NDArray[np.int64]) -> NDArray[np.float64]:
    """Mass (amu) per line from HITRAN molecule/isotopologue ids; main isotopologue as fallback."""
    out = np.empty(mol.shape, dtype=np.float64)
    for m, i in set(zip(mol.tolist(), iso.tolist(), strict=True)):
        mass = _MASS_AMU.get((m, i), _MASS_AMU.get((m, 1)))
        if mass is None:
            raise KeyError(f"no mass for HITRAN molecule {m}; add it to _MASS_AMU")
        out[(mol == m) & (iso == i)] = mass
    return out


class HitranFormatError(ValueError):
    """A file is not in the HITRAN 160-character format."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(f"{path}: {message} (expected HITRAN 160-character records)")
        self.path = path


@dataclass(frozen=True)
class LineList:
    """Transitions of one or several isotopologues (all arrays shape (n,), float64/int64).

    Attributes
    ----------
    mol, iso : ndarray of int
        HITRAN molecule and isotopologue numbers.
    nu : ndarray
        Vacuum wavenumber, cm-1.
    sw : ndarray
        Intensity at 296 K, cm-1/(molecule cm-2).
    gamma_air, gamma_self : ndarray
        Lorentz HWHM at 1 atm, 296 K, cm-1/atm.
    elower : ndarray
        Lower-state energy, cm-1.
    n_air : ndarray
        Temperature exponent of ``gamma_air``.
    delta_air : ndarray
        Air pressure shift, cm-1/atm.
    """

    mol: NDArray[np.int64]
    iso: NDArray[np.int64]
    nu: NDArray[np.float64]
    sw: NDArray[np.float64]
    gamma_air: NDArray[np.float64]
    gamma_self: NDArray[np.float64]
    elower: NDArray[np.float64]
    n_air: NDArray[np.float64]
    delta_air: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.nu.size)

    def take(self, index: NDArray[np.bool_] | NDArray[np.intp]) -> LineList:
        """The lines at ``index`` (a boolean mask or integer positions) of every column."""
        return LineList(
            mol=self.mol[index], iso=self.iso[index], nu=self.nu[index], sw=self.sw[index],
            gamma_air=self.gamma_air[index], gamma_self=self.gamma_self[index],
            elower=self.elower[index], n_air=self.n_air[index], delta_air=self.delta_air[index],
        )

    def select(self, mask: NDArray[np.bool_]) -> LineList:
        """The lines where ``mask`` is true."""
        return self.take(mask)

    @staticmethod
    def concatenate(parts: list[LineList]) -> LineList:
        """Join line lists, sorted by wavenumber (stable: equal wavenumbers keep their order)."""
        joined = LineList(
            mol=np.concatenate([p.mol for p in parts]), iso=np.concatenate([p.iso for p in parts]),
            nu=np.concatenate([p.nu for p in parts]), sw=np.concatenate([p.sw for p in parts]),
            gamma_air=np.concatenate([p.gamma_air for p in parts]),
            gamma_self=np.concatenate([p.gamma_self for p in parts]),
            elower=np.concatenate([p.elower for p in parts]),
            n_air=np.concatenate([p.n_air for p in parts]),
            delta_air=np.concatenate([p.delta_air for p in parts]),
        )
        return joined.take(np.argsort(joined.nu, kind="stable"))


def _column(block: NDArray[np.bytes_], a: int, b: int) -> NDArray[np.bytes_]:
    return np.ascontiguousarray(block[:, a:b]).view(f"S{b - a}").ravel()


def _iso_number(codes: NDArray[np.bytes_]) -> NDArray[np.int64]:
    """HITRAN isotopologue digit: '1'..'9', '0' = 10, 'A' = 11, 'B' = 12."""
    lut = {b"0": 10, b"A": 11, b"B": 12}
    out = np.empty(codes.size, dtype=np.int64)
    for c in np.unique(codes):
        out[codes == c] = lut.get(bytes(c), None) or int(c)
    return out


@lru_cache(maxsize=32)
def _parse_cached(path: str, numin: float, numax: float) -> LineList:
    p = Path(path)
    raw = p.read_bytes().replace(b"\r\n", b"\n")
    lines = [ln for ln in raw.split(b"\n") if ln.strip()]
    if not lines:
        return LineList(*(np.empty(0, dtype=np.int64),) * 2, *(np.empty(0),) * 7)
    bad = [i for i, ln in enumerate(lines) if len(ln) < RECORD_LENGTH]
    if bad:
        raise HitranFormatError(
            p, f"{len(bad)} records shorter than 160 characters (first: line {bad[0] + 1})"
        )
    block = np.frombuffer(b"".join(ln[:RECORD_LENGTH] for ln in lines), dtype="S1").reshape(-1, RECORD_LENGTH)
    nu = _column(block, 3, 15).astype(np.float64)
    keep = (nu >= numin) & (nu < numax)
    block = block[keep]
    try:
        out = LineList(
            mol=_column(block, 0, 2).astype(np.int64),
            iso=_iso_number(_column(block, 2, 3)),
            nu=nu[keep],
            sw=_column(block, 15, 25).astype(np.float64),
            gamma_air=_column(block, 35, 40).astype(np.float64),
            gamma_self=_column(block, 40, 45).astype(np.float64),
            elower=_column(block, 45, 55).astype(np.float64),
            n_air=_column(block, 55, 59).astype(np.float64),
            delta_air=_column(block, 59, 67).astype(np.float64),
        )
    except ValueError as exc:
        raise HitranFormatError(p, f"unparsable field: {exc}") from exc
    for f in fields(out):
        getattr(out, f.name).setflags(write=False)
    return out


def parse_hitran(path: Path, numin: float = 0.0, numax: float = np.inf) -> LineList:
    """Read a HITRAN 160-character ``.par`` file, keeping ``numin <= nu < numax`` (cm-1).

    Parameters
    ----------
    path : Path
        The file.
    numin, numax : float
        Wavenumber window, cm-1.

    Returns
    -------
    LineList
        Read-only arrays, in file order.

    Raises
    ------
    HitranFormatError
        When a record is shorter than 160 characters or a field does not parse.
    """
    return _parse_cached(str(Path(path).resolve()), float(numin), float(numax))


@dataclass(frozen=True)
class PartitionFunction:
    """Tabulated TIPS total internal partition sums Q(T) per (molecule, isotopologue)."""

    table: dict[tuple[int, int], tuple[NDArray[np.float64], NDArray[np.float64]]]

    def __call__(self, mol: int, iso: int, temperature_k: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Q(T) by linear interpolation; raises when the isotopologue or T is not tabulated."""
        try:
            t, q = self.table[(mol, iso)]
        except KeyError:
            raise KeyError(f"no TIPS table for HITRAN molecule {mol} isotopologue {iso}") from None
        temp = np.asarray(temperature_k, dtype=np.float64)
        if np.any(temp < t[0]) or np.any(temp > t[-1]):
            raise ValueError(f"temperature outside the TIPS table {t[0]:.0f}-{t[-1]:.0f} K: {temp}")
        return np.interp(temp, t, q)

    def intensity(self, lines: LineList, temperature_k: float) -> NDArray[np.float64]:
        """S(T) for every line (equation in the module docstring), cm-1/(molecule cm-2)."""
        ratio = np.empty(len(lines), dtype=np.float64)
        for m, i in set(zip(lines.mol.tolist(), lines.iso.tolist(), strict=True)):
            sel = (lines.mol == m) & (lines.iso == i)
            ratio[sel] = float(self(m, i, T_REF_K)) / float(self(m, i, temperature_k))
        c2 = C2_CM_K
        boltz = np.exp(-c2 * lines.elower * (1.0 / temperature_k - 1.0 / T_REF_K))
        stim = -np.expm1(-c2 * lines.nu / temperature_k) / -np.expm1(-c2 * lines.nu / T_REF_K)
        return lines.sw * ratio * boltz * stim


@lru_cache(maxsize=4)
def _tips_cached(path: str) -> PartitionFunction:
    with np.load(path) as z:
        mol, iso = z["mol_id"].astype(np.int64), z["iso_id"].astype(np.int64)
        temp, q = z["temperature_k"].astype(np.float64), z["q"].astype(np.float64)
    table = {}
    for m, i in set(zip(mol.tolist(), iso.tolist(), strict=True)):
        sel = (mol == m) & (iso == i)
        order = np.argsort(temp[sel])
        table[(m, i)] = (temp[sel][order], q[sel][order])
    return PartitionFunction(table)


def load_partition_function(path: Path) -> PartitionFunction:
    """Load the LBLRTM v12.11 TIPS table (``lblrtm_v12_11_tips.npz``)."""
    return _tips_cached(str(Path(path).resolve()))
