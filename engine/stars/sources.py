"""The stellar-spectrum source interface and its three implementations.

A source turns a :class:`~engine.stars.presets.StarPreset` and a wavelength range into
a :class:`~engine.stars.spectrum.StellarSpectrum` (native log grid, vacuum,
continuum-normalised, rotationally broadened): every implementation ends in
:func:`engine.stars.spectrum.finalise`, so normalisation and broadening are the same
whatever the origin.

* :class:`SynthesisSource`: SME + MARCS + linemake, offline, cached segments.
* :class:`PhoenixSource`: PHOENIX-ACES HiRes from the official server (online).
* :class:`UserFileSource`: a FITS/CSV/ECSV file with stated unit and frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from engine.data.layout import DataDir
from engine.grid import NATIVE_STEP, LogGrid
from engine.stars.normalize import ContinuumOptions
from engine.stars.phoenix import PHOENIX_URL, PhoenixError, PhoenixGrid
from engine.stars.presets import StarPreset
from engine.stars.spectrum import StellarSpectrum, finalise
from engine.stars.synthesis import SynthesisSettings
from engine.stars.userfile import read_spectrum_file

__all__ = ["PhoenixSource", "StellarSource", "SynthesisSource", "UserFileSource"]

Progress = Callable[[float, str], None]
_PAD = 2e-4  # ln(lambda) fetched beyond each end, so the rotation kernel sees real data


@runtime_checkable
class StellarSource(Protocol):
    """Anything that can produce a stellar spectrum for a preset and a range."""

    name: str

    def spectrum(self, preset: StarPreset, min_nm: float, max_nm: float, *,
                 progress: Progress | None = None) -> StellarSpectrum: ...


@dataclass(frozen=True)
class SynthesisSource:
    """SME synthesis (see :mod:`engine.stars.synthesis`); segments cached in ``data``."""

    data: DataDir
    workers: int = 2
    settings: SynthesisSettings = field(default_factory=SynthesisSettings)
    normalisation: str = "blackbody_powerlaw"
    name: str = "synthesis"

    def spectrum(self, preset: StarPreset, min_nm: float, max_nm: float, *,
                 progress: Progress | None = None) -> StellarSpectrum:
        from engine.stars.products import synthesize_star

        spec, _ = synthesize_star(self.data, preset, min_nm, max_nm, workers=self.workers,
                                  settings=self.settings, normalisation=self.normalisation,
                                  progress=progress)
        return spec


@dataclass(frozen=True)
class PhoenixSource:
    """PHOENIX-ACES HiRes, interpolated in (Teff, log g, [M/H]) (see :mod:`engine.stars.phoenix`).

    The output covers ``[min_nm, max_nm]`` cut to the grid's wavelengths less a margin
    (``_PAD`` in ln lambda, 60 km/s) on each side, so the rotation kernel sees real data
    at the edges.  ``continuum_options`` tune :func:`engine.stars.normalize.fit_continuum`
    exactly as for the synthesised presets.

    Raises
    ------
    PhoenixError
        A file could not be downloaded (offline, wrong mirror), failed its checksum
        (:class:`~engine.stars.phoenix.PhoenixChecksumError`), or the range lies outside
        the grid.
    """

    cache_dir: Path
    base_url: str = PHOENIX_URL
    normalisation: str = "blackbody_powerlaw"
    step: float = 2e-6
    name: str = "phoenix"
    continuum_options: ContinuumOptions | None = None
    timeout_s: float = 60.0

    def spectrum(self, preset: StarPreset, min_nm: float, max_nm: float, *,
                 progress: Progress | None = None) -> StellarSpectrum:
        grid = PhoenixGrid(self.cache_dir, self.base_url, timeout_s=self.timeout_s)
        wave = grid.wavelength_nm()
        out_lo, out_hi = max(min_nm, wave[0] * np.exp(_PAD)), min(max_nm, wave[-1] * np.exp(-_PAD))
        if not out_lo < out_hi:
            raise PhoenixError(f"{min_nm}-{max_nm} nm lies outside the PHOENIX wavelengths "
                               f"{wave[0]:.1f}-{wave[-1]:.1f} nm (less {_PAD:g} in ln lambda per side)")
        lo, hi = max(out_lo * np.exp(-_PAD), wave[0]), min(out_hi * np.exp(_PAD), wave[-1])
        g, flux = grid.spectrum(preset.teff_k, preset.logg, preset.mh, lo, hi, step=self.step)
        return finalise(g, flux, preset, normalisation=self.normalisation, out_min_nm=out_lo,
                        out_max_nm=out_hi, continuum_options=self.continuum_options,
                        meta={"source": "phoenix", "base_url": self.base_url})


@dataclass(frozen=True)
class UserFileSource:
    """A user's spectrum file; ``normalised=True`` skips the continuum fit.

    The file's own sampling is interpolated (linearly: no overshoot at unresolved
    features) onto the anchored native grid; ``preset.vsini_km_s`` is then applied,
    so pass ``vsini_km_s=0`` for spectra that are already broadened.
    """

    path: Path
    wavelength_unit: str
    frame: str
    normalised: bool = False
    wavelength_column: str | None = None
    flux_column: str | None = None
    name: str = "user_file"

    def spectrum(self, preset: StarPreset, min_nm: float, max_nm: float, *,
                 progress: Progress | None = None) -> StellarSpectrum:
        wave, flux = read_spectrum_file(self.path, wavelength_unit=self.wavelength_unit, frame=self.frame,
                                        wavelength_column=self.wavelength_column,
                                        flux_column=self.flux_column)
        lo, hi = max(min_nm * np.exp(-_PAD), wave[0]), min(max_nm * np.exp(_PAD), wave[-1])
        if hi <= lo:
            raise ValueError(f"{self.path} covers {wave[0]:.3f}-{wave[-1]:.3f} nm (vacuum), "
                             f"not {min_nm}-{max_nm} nm")
        grid = LogGrid.covering(lo, hi, NATIVE_STEP)
        grid = LogGrid(start=grid.start + 1, n=grid.n - 2, step=NATIVE_STEP)
        values = np.interp(grid.wavelength_nm(), wave, flux)
        norm = "none" if self.normalised else "blackbody_powerlaw"
        return finalise(grid, values, preset, normalisation=norm,
                        out_min_nm=min_nm, out_max_nm=max_nm,
                        meta={"source": "user_file", "path": str(self.path), "frame": self.frame,
                              "wavelength_unit": self.wavelength_unit})
