"""Air <-> vacuum wavelength conversion (Morton 2000, ApJS 130, 403; IAU standard).

The refractive index of standard dry air (15 C, 101 325 Pa, 450 ppm CO2) from
Morton (2000, eq. 8), which is Birch & Downs (1994) as adopted by the IAU and by
VALD.  With ``s = 10^4 / lambda`` (lambda in Angstrom, ``s`` in um^-1)::

    n(vac -> air) = 1 + 8.34254e-5 + 2.406147e-2 / (130 - s^2) + 1.5998e-4 / (38.9 - s^2)

and, for the inverse direction, the fit of N. Piskunov (VALD3 documentation) to the
same index, accurate to ~1e-9 in n::

    n(air -> vac) = 1 + 8.336624212083e-5 + 2.408926869968e-2 / (130.1065924522 - s^2)
                      + 1.599740894897e-4 / (38.92568793293 - s^2)

Conventionally, wavelengths below 200 nm are vacuum already and are left alone.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["AIR_VACUUM_LIMIT_NM", "air_to_vacuum_nm", "vacuum_to_air_nm"]

AIR_VACUUM_LIMIT_NM: float = 200.0  # nm; below it, wavelengths are vacuum by convention


def _s2(wl_nm: NDArray[np.float64]) -> NDArray[np.float64]:
    return (1e4 / (wl_nm * 10.0)) ** 2


def air_to_vacuum_nm(wl_air_nm: ArrayLike) -> NDArray[np.float64]:
    """Vacuum wavelength (nm) of air wavelengths (nm); see the module formula.

    Examples
    --------
    >>> round(float(air_to_vacuum_nm(656.279)), 2)  # H alpha
    656.46
    """
    wl = np.asarray(wl_air_nm, dtype=np.float64)
    s2 = _s2(wl)
    n = 1 + 8.336624212083e-5 + 2.408926869968e-2 / (130.1065924522 - s2) + 1.599740894897e-4 / (
        38.92568793293 - s2
    )
    return np.where(wl >= AIR_VACUUM_LIMIT_NM, wl * n, wl)


def vacuum_to_air_nm(wl_vac_nm: ArrayLike) -> NDArray[np.float64]:
    """Air wavelength (nm) of vacuum wavelengths (nm) (Morton 2000, eq. 8)."""
    wl = np.asarray(wl_vac_nm, dtype=np.float64)
    s2 = _s2(wl)
    n = 1 + 8.34254e-5 + 2.406147e-2 / (130.0 - s2) + 1.5998e-4 / (38.9 - s2)
    return np.where(wl >= AIR_VACUUM_LIMIT_NM, wl / n, wl)
