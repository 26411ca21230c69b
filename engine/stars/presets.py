"""Stellar presets of the study: the M2 dwarf and the Sun.

Linear limb-darkening coefficients (rotation kernel, Gray 2005 eq. 18.14) are one
number per star, chosen at the wavelengths where each star carries most of its RV
information (red optical for the M dwarf, blue-green for the Sun):

* ``M2V``: epsilon = 0.6, Claret (2000, A&A 363, 1081) linear coefficients for
  Teff 3500 K, log g 5 are ~0.6-0.7 in R/I and ~0.3-0.4 in J-K; 0.6 follows the
  information-weighted optical value.
* ``G2V``: epsilon = 0.6, the classic solar value near 550 nm (Gray 2005, Fig. 17.6);
  it rises to ~0.8 at 400 nm and drops to ~0.3 in K.

At v sin i = 2 km/s the kernel is narrower than an R = 120,000 LSF (sigma 1.06 km/s),
so RV budgets are insensitive to epsilon at the 1e-3 level; it is a parameter anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["STARS", "StarPreset", "get_star"]


@dataclass(frozen=True)
class StarPreset:
    """Parameters of one star.

    Attributes
    ----------
    id : str
        Preset id (``M2V``, ``G2V``) or a generated id for custom stars.
    teff_k : float
        Effective temperature, K.
    logg : float
        log10 surface gravity, cgs.
    mh : float
        Metallicity [M/H], dex.
    vsini_km_s : float
        Projected rotation velocity, km/s.
    limb_darkening : float
        Linear limb-darkening coefficient epsilon of the rotation kernel.
    description : str
    """

    id: str
    teff_k: float
    logg: float
    mh: float
    vsini_km_s: float = 2.0
    limb_darkening: float = 0.6
    description: str = ""

    def __post_init__(self) -> None:
        if not 0.0 <= self.limb_darkening <= 1.0:
            raise ValueError(f"limb_darkening must be in [0, 1], got {self.limb_darkening}")
        if self.vsini_km_s < 0:
            raise ValueError(f"vsini_km_s must be >= 0, got {self.vsini_km_s}")
        if self.teff_k <= 0:
            raise ValueError(f"teff_k must be > 0, got {self.teff_k}")


STARS: dict[str, StarPreset] = {
    "M2V": StarPreset(
        id="M2V", teff_k=3563.0, logg=4.8, mh=-0.38, vsini_km_s=2.0, limb_darkening=0.6,
        description="M2 dwarf matched to the RV standard HD 95735 (the study's M dwarf)",
    ),
    "G2V": StarPreset(
        id="G2V", teff_k=5772.0, logg=4.44, mh=0.0, vsini_km_s=2.0, limb_darkening=0.6,
        description="the Sun (IAU 2015 nominal Teff)",
    ),
}


def get_star(star_id: str) -> StarPreset:
    """A preset by id, with the valid ids in the error."""
    try:
        return STARS[star_id]
    except KeyError:
        raise KeyError(f"unknown star preset {star_id!r}; choose from {', '.join(STARS)}") from None
