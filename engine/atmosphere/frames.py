"""Wavelength frames: air to vacuum and barycentric corrections.

Air to vacuum uses the refractive index of standard dry air of Ciddor (1996) in the
form fitted for the inverse (air -> vacuum) direction by N. Piskunov for VALD:

.. math::

    n = 1 + 8.336624212083\\times10^{-5}
          + \\frac{2.408926869968\\times10^{-2}}{130.1065924522 - s^2}
          + \\frac{1.599740894897\\times10^{-4}}{38.92568793293 - s^2},
    \\qquad s = 10^4 / \\lambda_{air}[\\AA], \\qquad \\lambda_{vac} = n\\,\\lambda_{air}.

A spectrum "barycentric corrected" by velocity v had its wavelengths multiplied by
(1 + v/c); :func:`undo_barycentric` divides it out.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.constants import C_KM_S

__all__ = ["air_to_vacuum_nm", "undo_barycentric"]


def air_to_vacuum_nm(wavelength_air_nm: ArrayLike) -> NDArray[np.float64]:
    """Vacuum wavelength (nm) of an air wavelength (nm), standard air (15 C, 1013.25 hPa, dry)."""
    lam = np.asarray(wavelength_air_nm, dtype=np.float64)
    s2 = (1e4 / (lam * 10.0)) ** 2
    n = (
        1.0
        + 8.336624212083e-5
        + 2.408926869968e-2 / (130.1065924522 - s2)
        + 1.599740894897e-4 / (38.92568793293 - s2)
    )
    return lam * n


def undo_barycentric(wavelength_nm: ArrayLike, velocity_km_s: float) -> NDArray[np.float64]:
    """Topocentric wavelengths of a spectrum shifted to the barycentre by ``velocity_km_s``."""
    return np.asarray(wavelength_nm, dtype=np.float64) / (1.0 + velocity_km_s / C_KM_S)
