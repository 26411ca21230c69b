"""Uniform grids in ln(wavelength): the common native grid of the engine.

Every native-resolution spectrum in the engine (telluric optical depths, stellar
fluxes, simulated observations before the LSF) lives on a :class:`LogGrid`: samples
uniform in :math:`x = \\ln(\\lambda / 1\\,\\mathrm{nm})`, vacuum wavelengths.  A constant
step :math:`\\Delta x` is a constant velocity step :math:`\\Delta v = c\\,\\Delta x`, so a
Doppler shift is a translation, and a constant-R Gaussian LSF is a fixed kernel.

Grids are *anchored*: sample ``i`` sits at ``x = i * step`` for integer ``i``, so two
grids with the same step share samples exactly and slicing is index arithmetic, never
interpolation.  The fiducial step is :data:`NATIVE_STEP` = 1e-6 (0.3 km/s,
R_sampling = 1e6): it resolves the Doppler cores of telluric lines (H2O HWHM is about
0.42 km/s at 270 K), and samples an R = 120,000 Gaussian LSF (sigma = 1.06 km/s) by
3.5 points per sigma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from engine.constants import C_KM_S

NATIVE_STEP: float = 1e-6  # ln(lambda) per sample; 0.2998 km/s

__all__ = ["NATIVE_STEP", "GridError", "LogGrid"]


class GridError(ValueError):
    """A grid request that cannot be satisfied; carries the offending values."""

    def __init__(self, message: str, **values: float) -> None:
        super().__init__(message)
        self.message = message
        self.values = values

    def __reduce__(self) -> tuple[object, ...]:  # picklable across worker processes
        return (_rebuild_grid_error, (self.message, self.values))


def _rebuild_grid_error(message: str, values: dict[str, float]) -> GridError:
    return GridError(message, **values)


@dataclass(frozen=True)
class LogGrid:
    """Samples ``x_i = (start + i) * step``, ``i = 0..n-1``, with ``x = ln(lambda/nm)``.

    Parameters
    ----------
    start : int
        Integer index of the first sample on the anchored lattice.
    n : int
        Number of samples.
    step : float
        Step in ln(lambda) (dimensionless); velocity step is ``c * step``.
    """

    start: int
    n: int
    step: float = NATIVE_STEP

    def __post_init__(self) -> None:
        if self.n < 1:
            raise GridError("a grid needs at least one sample", n=self.n)
        if not (0.0 < self.step < 1e-2):
            raise GridError("step must be in (0, 1e-2) in ln(lambda)", step=self.step)

    @classmethod
    def covering(cls, min_nm: float, max_nm: float, step: float = NATIVE_STEP) -> LogGrid:
        """The smallest anchored grid containing ``[min_nm, max_nm]``."""
        if not (0.0 < min_nm < max_nm):
            raise GridError("need 0 < min_nm < max_nm", min_nm=min_nm, max_nm=max_nm)
        i0 = math.floor(math.log(min_nm) / step)
        i1 = math.ceil(math.log(max_nm) / step)
        return cls(start=i0, n=i1 - i0 + 1, step=step)

    @property
    def stop(self) -> int:
        """Lattice index one past the last sample."""
        return self.start + self.n

    @property
    def velocity_step_km_s(self) -> float:
        """Velocity per sample, km/s."""
        return C_KM_S * self.step

    @property
    def min_nm(self) -> float:
        return math.exp(self.start * self.step)

    @property
    def max_nm(self) -> float:
        return math.exp((self.stop - 1) * self.step)

    def ln_wavelength(self) -> NDArray[np.float64]:
        """``x_i = ln(lambda_i / nm)``."""
        return (self.start + np.arange(self.n, dtype=np.float64)) * self.step

    def wavelength_nm(self) -> NDArray[np.float64]:
        """Vacuum wavelengths in nm."""
        return np.exp(self.ln_wavelength())

    def sub(self, min_nm: float, max_nm: float) -> LogGrid:
        """The part of this grid covering ``[min_nm, max_nm]`` (clipped to this grid)."""
        other = LogGrid.covering(min_nm, max_nm, self.step)
        start = max(self.start, other.start)
        stop = min(self.stop, other.stop)
        if stop <= start:
            raise GridError(
                "requested range lies outside the grid",
                min_nm=min_nm, max_nm=max_nm, grid_min_nm=self.min_nm, grid_max_nm=self.max_nm,
            )
        return LogGrid(start=start, n=stop - start, step=self.step)

    def slice_of(self, inner: LogGrid) -> slice:
        """Index slice of ``inner`` within this grid's sample arrays."""
        if inner.step != self.step or inner.start < self.start or inner.stop > self.stop:
            raise GridError(
                "inner grid is not contained in this grid",
                inner_min_nm=inner.min_nm, inner_max_nm=inner.max_nm,
                min_nm=self.min_nm, max_nm=self.max_nm,
            )
        return slice(inner.start - self.start, inner.stop - self.start)

    def contains(self, min_nm: float, max_nm: float) -> bool:
        """Whether ``[min_nm, max_nm]`` lies within the grid."""
        return self.min_nm <= min_nm and max_nm <= self.max_nm
