"""Photon-limited RV information content of a spectrum (Butler et al. 1996, PASP 108, 500).

For a spectrum I_i (continuum-normalised) observed at continuum SNR ``S`` per pixel,
the photon noise of pixel i is eps_i = sqrt(I_i) / S (noise scaling as sqrt(flux)),
and the photon-limited RV uncertainty is (Butler et al. 1996, eq. 6; Bouchy et al.
2001, eq. 9)

    sigma_v = 1 / sqrt( sum_i ( (dI_i/dv) / eps_i )^2 )
            = 1 / ( S * sqrt( sum_i (dI_i/dv)^2 / I_i ) ).

The spectrum is first convolved with a Gaussian LSF of resolving power ``R``
(FWHM = lambda / R) and sampled with ``sampling`` pixels per FWHM, as an instrument
would see it; ``dI/dv`` is the centred finite difference on that pixel grid.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from engine.constants import C_M_S
from engine.grid import LogGrid

__all__ = ["information_per_chunk", "observe", "photon_sigma_m_s"]


def observe(grid: LogGrid, flux: NDArray[np.float64], resolving_power: float,
            sampling: float = 3.0) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """LSF-convolved spectrum on pixels: (wavelength_nm, flux, pixel velocity step m/s)."""
    if resolving_power <= 0 or sampling <= 0:
        raise ValueError(f"need resolving_power > 0 and sampling > 0, got {resolving_power}, {sampling}")
    sigma_ln = 1.0 / (resolving_power * 2.0 * math.sqrt(2.0 * math.log(2.0)))
    smooth = gaussian_filter1d(np.asarray(flux, dtype=np.float64), sigma_ln / grid.step, mode="nearest")
    pix_ln = 1.0 / (resolving_power * sampling)
    stride = max(1, round(pix_ln / grid.step))
    x = grid.ln_wavelength()[::stride]
    return np.exp(x), smooth[::stride], C_M_S * grid.step * stride


def photon_sigma_m_s(flux: NDArray[np.float64], dv_m_s: float, snr: float) -> float:
    """Butler (1996) sigma_v (m/s) of pixels ``flux`` spaced ``dv_m_s`` at continuum SNR ``snr``."""
    f = np.asarray(flux, dtype=np.float64)
    d = np.gradient(f, dv_m_s)
    q = np.sum(d**2 / np.clip(f, 1e-6, None))
    return math.inf if q <= 0 else 1.0 / (snr * math.sqrt(q))


def information_per_chunk(
    grid: LogGrid, flux: NDArray[np.float64], *, chunk_nm: float = 10.0, snr: float = 100.0,
    resolving_power: float = 120_000.0, sampling: float = 3.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Chunk centres (nm) and photon-limited sigma_v (m/s) per ``chunk_nm`` chunk."""
    wave, obs, dv = observe(grid, flux, resolving_power, sampling)
    edges = np.arange(wave[0], wave[-1] + chunk_nm, chunk_nm)
    idx = np.searchsorted(wave, edges)
    centres, sig = [], []
    for a, b in itertools.pairwise(idx):
        if b - a < 8:
            continue
        centres.append(0.5 * (wave[a] + wave[b - 1]))
        sig.append(photon_sigma_m_s(obs[a:b], dv, snr))
    return np.array(centres), np.array(sig)
