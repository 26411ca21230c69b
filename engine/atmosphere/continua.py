"""Continuum absorption from the LBLRTM v12.11 CONTNM tables (``lblrtm_continua`` source).

All terms are per layer and summed; ``R(nu, T) = nu tanh(c2 nu / 2T)`` is the
radiation term of CONTNM (Clough et al. 1989, 2005), ``n_L`` = 2.68675e19 cm-3 the
Loschmidt number LBLRTM uses, ``rho = (P/1013 hPa)(296 K/T)`` and
``A = (P/1013 hPa)(273 K/T)`` (amagat) the density factors.

- **H2O (MT_CKD 2.5 via LBLRTM 12.11)**, self and foreign:

  .. math:: \\tau = N_{H_2O}\\,\\rho\\,10^{-20} R(\\nu,T)
            \\left[ C_s(\\nu,T)\\, q + C_f(\\nu)\\,(1-q) \\right],
            \\quad C_s = C_s^{296} (C_s^{260}/C_s^{296})^{(T-296)/(260-296)}

  (q the water mixing ratio; the foreign far-infrared correction factor only acts
  below 600 cm-1 and is not applied).  It complements the pedestal-subtracted
  25 cm-1 water lines of :mod:`engine.atmosphere.lbl`.
- **O2 collision-induced** (attributed to species ``o2``): the 1.27 um band (Mate
  et al. 1999; collision partners O2, N2 with efficiency 0.3, H2O) ``tau = (N_O2/n_L)
  A (q_O2/0.446 + 0.3 q_N2/0.446 + q_H2O) C(nu)/nu R``; the 1.06 um band (Mlawer et
  al. 1998 analytic form); the A band (Mlawer et al. 1998) ``tau = (N_O2/n_L) A
  C(nu)/nu R``; the visible O2-O2 bands (Greenblatt et al. 1990) ``tau = N_O2 1e-20 A
  q_O2 C(nu)/(nu n_L 1e-20 (55*273/296)^2 89.5) R``.
- **O3 Chappuis** (8920-24665 cm-1) and **Huggins** (27370-40800 cm-1) cross
  sections with their quadratic temperature dependence in ``T - 273.15`` K,
  ``tau = N_O3 sigma(nu, T) R / nu``.

Tables are evaluated on their own wavenumber grids (5-10 cm-1) and interpolated
linearly onto the output grid (the bands are hundreds of cm-1 wide).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from engine.atmosphere.profiles import Layers
from engine.constants import C2_CM_K

__all__ = ["ContinuumTables", "continuum_optical_depth", "load_continua", "radiation_term"]

LOSCHMIDT_LBLRTM = 2.68675e19  # cm-3, value used by CONTNM
P0_HPA = 1013.0  # hPa, CONTNM reference pressure
N2_VMR = 0.7808  # mol/mol, dry air


def radiation_term(nu: NDArray[np.float64], t_k: float) -> NDArray[np.float64]:
    """CONTNM radiation term ``nu tanh(c2 nu / (2 T))``, cm-1."""
    return nu * np.tanh(C2_CM_K * nu / (2.0 * t_k))


@dataclass(frozen=True)
class ContinuumTables:
    """The CONTNM tables needed here (read-only arrays, wavenumbers in cm-1)."""

    h2o: dict[str, NDArray[np.float64]]
    o2: dict[str, NDArray[np.float64]]
    o3: dict[str, NDArray[np.float64]]


@lru_cache(maxsize=2)
def _load(folder: str) -> ContinuumTables:
    base = Path(folder) / "pymolfit" / "data"

    def read(name: str) -> dict[str, NDArray[np.float64]]:
        with np.load(base / name) as z:
            return {k: np.asarray(z[k], dtype=np.float64) for k in z.files if z[k].dtype.kind in "fi"}

    return ContinuumTables(
        read("lblrtm_v12_11_h2o_continuum.npz"),
        read("lblrtm_v12_11_o2_continuum.npz"),
        read("lblrtm_v12_11_o3_continuum.npz"),
    )


def load_continua(lblrtm_dir: Path) -> ContinuumTables:
    """Read the LBLRTM continuum tables from the extracted ``lblrtm_continua`` source."""
    return _load(str(Path(lblrtm_dir)))


def _on(
    nu_out: NDArray[np.float64], nu_tab: NDArray[np.float64], val: NDArray[np.float64]
) -> NDArray[np.float64]:
    return np.interp(nu_out, nu_tab, val, left=0.0, right=0.0)


def _h2o_layer(
    tab: ContinuumTables, nu: NDArray[np.float64], p_hpa: float, t: float, q: float, n_h2o: float
) -> NDArray[np.float64]:
    h = tab.h2o
    grid = h["wavenumber_cm"]
    s296, s260 = h["self_296"], h["self_260"]
    tfac = (t - 296.0) / (260.0 - 296.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cs = np.where(s296 > 0, s296 * (s260 / s296) ** tfac, 0.0)
    rho = (p_hpa / P0_HPA) * (296.0 / t)
    coef = (cs * q + h["foreign_296"] * (1.0 - q)) * rho * 1e-20 * radiation_term(grid, t)
    return n_h2o * _on(nu, grid, coef)


def _o2_layer(
    tab: ContinuumTables,
    nu: NDArray[np.float64],
    p_hpa: float,
    t: float,
    q_o2: float,
    q_h2o: float,
    n_o2: float,
) -> NDArray[np.float64]:
    o = tab.o2
    amagat = (p_hpa / P0_HPA) * (273.0 / t)
    out = np.zeros_like(nu)
    g = o["inf1_wavenumber_cm"]
    partner = q_o2 / 0.446 + 0.3 * N2_VMR / 0.446 + q_h2o
    out += (
        (n_o2 / LOSCHMIDT_LBLRTM)
        * amagat
        * partner
        * _on(nu, g, o["inf1_coefficient"] / g * radiation_term(g, t))
    )
    g2 = np.arange(9100.0, 11002.0, 2.0)
    d1, d2 = g2 - 9375.0, g2 - 9439.0
    damp1 = np.where(d1 < 0, np.exp(d1 / 176.1), 1.0)
    damp2 = np.where(d2 < 0, np.exp(d2 / 176.1), 1.0)
    inf2 = (
        (1.0 / np.pi)
        * (
            (1.166e-4 * damp1 / 58.96) / (1 + (d1 / 58.96) ** 2)
            + (3.086e-5 * damp2 / 45.04) / (1 + (d2 / 45.04) ** 2)
        )
        * 1.054
    )
    src2 = inf2 / g2 * radiation_term(g2, t)
    src2[[0, -1]] = 0.0
    rho = (p_hpa / P0_HPA) * (296.0 / t)
    out += n_o2 * 1e-20 * rho * (q_o2 / 0.209) * _on(nu, g2, src2)
    g = o["aband_wavenumber_cm"]
    out += (n_o2 / LOSCHMIDT_LBLRTM) * amagat * _on(nu, g, o["aband_coefficient"] / g * radiation_term(g, t))
    g = o["visible_wavenumber_cm"]
    vfac = 1.0 / (LOSCHMIDT_LBLRTM * 1e-20 * (55.0 * 273.0 / 296.0) ** 2 * 89.5)
    out += (
        n_o2 * 1e-20 * amagat * q_o2 * _on(nu, g, vfac * o["visible_coefficient"] / g * radiation_term(g, t))
    )
    return out


def _o3_layer(tab: ContinuumTables, nu: NDArray[np.float64], t: float, n_o3: float) -> NDArray[np.float64]:
    z = tab.o3
    dt = t - 273.15
    g = z["chappuis_wavenumber_cm"]
    c0, c1, c2 = z["chappuis_coefficient"]
    chap = np.maximum(c0 + dt * (c1 + dt * c2), 0.0) / g * radiation_term(g, t)
    out = np.where((nu >= 8920.0) & (nu <= 24665.0), _on(nu, g, chap), 0.0)
    g = z["huggins_wavenumber_cm"]
    t1, t2 = z["huggins_temperature_coefficient"]
    hug = np.maximum(z["huggins_coefficient"] * (1 + dt * (t1 + dt * t2)), 0.0) / g * radiation_term(g, t)
    out += np.where((nu >= 27370.0) & (nu < 40800.0), _on(nu, g, hug), 0.0)
    return n_o3 * out


def continuum_optical_depth(
    tables: ContinuumTables, layers: Layers, wavelength_nm: NDArray[np.float64]
) -> dict[str, NDArray[np.float64]]:
    """Zenith continuum optical depth per species (``h2o``, ``o2``, ``o3``) at vacuum wavelengths."""
    nu = 1e7 / np.asarray(wavelength_nm, dtype=np.float64)
    out = {s: np.zeros_like(nu) for s in ("h2o", "o2", "o3")}
    q_h2o, q_o2 = layers.vmr("h2o"), layers.vmr("o2")
    for k in range(layers.n):
        p_hpa, t = float(layers.p_atm[k] * 1013.25), float(layers.t_k[k])
        out["h2o"] += _h2o_layer(tables, nu, p_hpa, t, float(q_h2o[k]), float(layers.columns_cm2["h2o"][k]))
        out["o2"] += _o2_layer(
            tables, nu, p_hpa, t, float(q_o2[k]), float(q_h2o[k]), float(layers.columns_cm2["o2"][k])
        )
        out["o3"] += _o3_layer(tables, nu, t, float(layers.columns_cm2["o3"][k]))
    return out
