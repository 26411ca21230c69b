"""Layered site atmospheres: standard profiles scaled to a site and a month.

A :class:`LevelProfile` is a climatological profile on altitude levels (MIPAS
reference atmospheres of Remedios et al. 2007, shipped in the ``lblrtm_continua``
source: ``std`` mid-latitude, ``tro`` tropical), adjusted to the site:

- the profile is cut at the site altitude;
- pressure is rescaled so that the surface pressure equals the site's (measured
  monthly mean where available: the Kitt Peak SuomiNet surface meteorology);
- the temperature is offset to the measured surface temperature, the offset
  decaying linearly to zero over ``t_offset_decay_km`` (10 km, about the troposphere:
  the free atmosphere is constrained by the climatology, the boundary layer by the
  station);
- dry mixing ratios of CO2/CH4/N2O are rescaled to present-day surface values
  (parameters; the MIPAS 2001 climatology carries 330 ppmv CO2).

:func:`layer_atmosphere` then integrates it into homogeneous layers between
pressure edges (hydrostatic columns, Curtis-Godson air-weighted P and T):

.. math::

    N_{air} = \\int \\frac{dP}{m_{air}\\, g(z)}, \\qquad
    N_s = \\int q_s \\frac{dP}{m_{air}\\, g(z)}, \\qquad
    \\bar T = \\frac{\\int T\\, dN_{air}}{N_{air}}, \\quad \\bar P = \\frac{\\int P\\, dN_{air}}{N_{air}}

with :math:`g(z) = g_0 (R_E/(R_E+z))^2`.  Water is rescaled so that its total column
equals the requested precipitable water vapour (PWV):
:math:`\\mathrm{PWV} = N_{H_2O}\\, m_{H_2O} / \\rho_{liquid}`.

Choice: 30 layers by default, 22 equal in pressure from the surface to 100 hPa
(about 0.35 km thick near the ground, where the water and the pressure-broadened
line shapes are) and 8 equal in ln P from 100 to 0.01 hPa (the stratosphere holds
the narrow, Doppler-limited O2/CO2/CH4 line cores and the ozone).
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
from astropy.io import fits
from numpy.typing import NDArray

from engine.atmosphere.sites import Site
from engine.constants import AMU_KG

__all__ = [
    "PROFILE_SPECIES",
    "Layers",
    "LayersMeta",
    "LevelProfile",
    "ProfileError",
    "kitt_peak_surface_climatology",
    "layer_atmosphere",
    "mipas_profile",
    "site_profile",
]

PROFILE_SPECIES = ("h2o", "co2", "o3", "n2o", "co", "ch4", "o2")
M_AIR_AMU = 28.9644  # amu, dry air
M_H2O_AMU = 18.01528  # amu
G0 = 9.80665  # m s-2
R_EARTH_KM = 6371.0  # km
RHO_WATER_G_CM3 = 1.0  # g cm-3, liquid water (PWV definition)


class ProfileError(ValueError):
    """An atmospheric profile request that cannot be satisfied."""

    def __init__(self, message: str, **values: object) -> None:
        super().__init__(message)
        self.values = values


@dataclass(frozen=True)
class LevelProfile:
    """A profile on altitude levels (increasing altitude).

    Attributes
    ----------
    z_km : ndarray
        Altitude above sea level, km.
    p_hpa : ndarray
        Pressure, hPa.
    t_k : ndarray
        Temperature, K.
    vmr : Mapping[str, ndarray]
        Volume mixing ratios (mol/mol) per species of :data:`PROFILE_SPECIES`.
    """

    z_km: NDArray[np.float64]
    p_hpa: NDArray[np.float64]
    t_k: NDArray[np.float64]
    vmr: Mapping[str, NDArray[np.float64]]
    meta: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Layers:
    """Homogeneous layers (index 0 at the surface).

    Attributes
    ----------
    p_atm : ndarray
        Curtis-Godson pressure, atm.
    t_k : ndarray
        Curtis-Godson temperature, K.
    air_column_cm2 : ndarray
        Air column, molecules cm-2.
    columns_cm2 : Mapping[str, ndarray]
        Column per species, molecules cm-2.
    edges_hpa : ndarray
        Pressure edges, hPa (n_layers + 1).
    """

    p_atm: NDArray[np.float64]
    t_k: NDArray[np.float64]
    air_column_cm2: NDArray[np.float64]
    columns_cm2: Mapping[str, NDArray[np.float64]]
    edges_hpa: NDArray[np.float64]

    @property
    def n(self) -> int:
        return int(self.p_atm.size)

    def vmr(self, species: str) -> NDArray[np.float64]:
        """Layer-mean volume mixing ratio of a species."""
        return self.columns_cm2[species] / self.air_column_cm2

    def pwv_mm(self) -> float:
        """Precipitable water vapour of the water column, mm."""
        return pwv_from_column(float(self.columns_cm2["h2o"].sum()))

    def total_columns(self) -> dict[str, float]:
        """Total column per species, molecules cm-2."""
        return {k: float(v.sum()) for k, v in self.columns_cm2.items()}

    def to_meta(self) -> LayersMeta:
        """JSON-serialisable description (for product metadata)."""
        return {
            "p_atm": self.p_atm.tolist(),
            "t_k": self.t_k.tolist(),
            "edges_hpa": self.edges_hpa.tolist(),
            "air_column_cm2": self.air_column_cm2.tolist(),
            "columns_cm2": {k: v.tolist() for k, v in self.columns_cm2.items()},
            "vmr": {k: self.vmr(k).tolist() for k in self.columns_cm2},
            "pwv_mm": self.pwv_mm(),
        }


class LayersMeta(TypedDict):
    """:class:`Layers` as JSON (:meth:`Layers.to_meta`): per layer, and the PWV of the column."""

    p_atm: list[float]
    t_k: list[float]
    edges_hpa: list[float]
    air_column_cm2: list[float]
    columns_cm2: dict[str, list[float]]
    vmr: dict[str, list[float]]
    pwv_mm: float


def pwv_from_column(n_h2o_cm2: float) -> float:
    """PWV (mm) of a water column (molecules cm-2): N m_H2O / rho_liquid, 1 g cm-2 = 10 mm."""
    return n_h2o_cm2 * M_H2O_AMU * AMU_KG * 1e3 / RHO_WATER_G_CM3 * 10.0


@lru_cache(maxsize=8)
def _read_mipas(path: str) -> LevelProfile:
    table = fits.getdata(path, 1)
    cols = {name.upper(): np.asarray(table[name], dtype=np.float64) for name in table.columns.names}
    vmr = {s: cols[s.upper()] * 1e-6 for s in PROFILE_SPECIES}  # ppmv -> mol/mol
    return LevelProfile(cols["HGT"], cols["PRE"], cols["TEM"], vmr, {"source": Path(path).name})


def mipas_profile(lblrtm_dir: Path, name: str) -> LevelProfile:
    """A MIPAS reference atmosphere (``std``, ``tro``, ``equ``) from the ``lblrtm_continua`` source."""
    path = Path(lblrtm_dir) / "pymolfit" / "data" / "profiles" / "mipas" / f"{name}.fits"
    if not path.exists():
        raise ProfileError(
            f"MIPAS profile {name!r} not found at {path}; valid names: std, tro, equ", name=name
        )
    return _read_mipas(str(path))


def site_profile(
    base: LevelProfile,
    site: Site,
    *,
    surface_pressure_hpa: float | None = None,
    surface_temperature_k: float | None = None,
    t_offset_decay_km: float = 10.0,
    surface_vmr: Mapping[str, float] | None = None,
) -> LevelProfile:
    """Cut ``base`` at the site altitude and adjust it to the site's surface state.

    Parameters
    ----------
    base : LevelProfile
        Climatological profile from sea level.
    site : Site
        Gives the altitude.
    surface_pressure_hpa, surface_temperature_k : float, optional
        Measured surface state; default: the climatology interpolated at the altitude.
    t_offset_decay_km : float
        Height over which the surface temperature offset decays linearly to zero.
    surface_vmr : mapping, optional
        Surface dry mixing ratios (mol/mol), e.g. ``{"co2": 410e-6}``: the species'
        whole profile is scaled by the ratio to the climatology's surface value.
    """
    z0 = site.altitude_m / 1e3
    if not (base.z_km[0] <= z0 < base.z_km[-1]):
        raise ProfileError("site altitude outside the profile", altitude_km=z0)
    above = base.z_km > z0 + 1e-6
    z = np.concatenate([[z0], base.z_km[above]])
    lnp = np.interp(z, base.z_km, np.log(base.p_hpa))
    t = np.interp(z, base.z_km, base.t_k)
    vmr = {s: np.interp(z, base.z_km, v) for s, v in base.vmr.items()}
    p = np.exp(lnp)
    if surface_pressure_hpa is not None:
        p = p * (surface_pressure_hpa / p[0])
    if surface_temperature_k is not None:
        dt = surface_temperature_k - t[0]
        t = t + dt * np.clip(1.0 - (z - z0) / t_offset_decay_km, 0.0, 1.0)
    for s, value in (surface_vmr or {}).items():
        if vmr[s][0] <= 0:
            raise ProfileError(f"cannot rescale {s}: zero surface mixing ratio", species=s)
        vmr[s] = vmr[s] * (value / vmr[s][0])
    meta = {
        **dict(base.meta),
        "site": site.id,
        "surface_pressure_hpa": float(p[0]),
        "surface_temperature_k": float(t[0]),
    }
    return LevelProfile(z, p, t, vmr, meta)


def default_edges_hpa(surface_hpa: float, n_layers: int = 30, n_strat: int = 8) -> NDArray[np.float64]:
    """Layer edges: ``n_layers - n_strat`` equal in P to 100 hPa, then equal in ln P to 0.01 hPa."""
    if n_layers <= n_strat or surface_hpa <= 100.0:
        raise ProfileError(
            "need n_layers > n_strat and surface pressure > 100 hPa",
            n_layers=n_layers,
            surface_hpa=surface_hpa,
        )
    tropo = np.linspace(surface_hpa, 100.0, n_layers - n_strat + 1)
    strat = np.geomspace(100.0, 0.01, n_strat + 1)[1:]
    return np.concatenate([tropo, strat])


def layer_atmosphere(
    profile: LevelProfile,
    *,
    pwv_mm: float | None = None,
    n_layers: int = 30,
    edges_hpa: NDArray[np.float64] | None = None,
    sub_levels: int = 24,
) -> Layers:
    """Integrate a level profile into homogeneous layers (module docstring).

    Parameters
    ----------
    profile : LevelProfile
        From :func:`site_profile`.
    pwv_mm : float, optional
        Rescale water to this PWV (mm); default keeps the climatology's water.
    n_layers : int
        Number of layers (ignored when ``edges_hpa`` is given).
    edges_hpa : ndarray, optional
        Explicit decreasing pressure edges, hPa, starting at the surface.
    sub_levels : int
        Quadrature points per layer (trapezoid in ln P).
    """
    edges = (
        default_edges_hpa(float(profile.p_hpa[0]), n_layers) if edges_hpa is None else np.asarray(edges_hpa)
    )
    if np.any(np.diff(edges) >= 0):
        raise ProfileError("pressure edges must decrease", edges_hpa=edges.tolist())
    lnp_prof = np.log(profile.p_hpa)  # decreasing with z
    order = np.argsort(lnp_prof)
    n = edges.size - 1
    p_lay, t_lay, air = np.empty(n), np.empty(n), np.empty(n)
    cols = {s: np.empty(n) for s in profile.vmr}
    for k in range(n):
        lnp = np.linspace(np.log(edges[k]), np.log(edges[k + 1]), sub_levels + 1)
        p = np.exp(lnp)
        z = np.interp(lnp, lnp_prof[order], profile.z_km[order])
        t = np.interp(z, profile.z_km, profile.t_k)
        g = G0 * (R_EARTH_KM / (R_EARTH_KM + z)) ** 2
        dn_dp = 1.0 / (M_AIR_AMU * AMU_KG * g) * 1e-4  # molecules cm-2 per Pa
        w = dn_dp * p * 100.0  # per unit ln P (P in Pa)
        trap = np.abs(np.diff(lnp)).mean() * (np.r_[0.5, np.ones(sub_levels - 1), 0.5])
        dn = w * trap
        air[k] = dn.sum()
        p_lay[k] = (p * dn).sum() / air[k]
        t_lay[k] = (t * dn).sum() / air[k]
        for s, v in profile.vmr.items():
            cols[s][k] = (np.interp(z, profile.z_km, v) * dn).sum()
    if pwv_mm is not None:
        if pwv_mm <= 0:
            raise ProfileError("pwv_mm must be positive", pwv_mm=pwv_mm)
        cols["h2o"] = cols["h2o"] * (pwv_mm / pwv_from_column(float(cols["h2o"].sum())))
    return Layers(p_lay / 1013.25, t_lay, air, cols, edges)


@lru_cache(maxsize=2)
def _kitt_surface(suomi_dir: str) -> dict[int, tuple[float, float, int]]:
    pres: dict[int, list[float]] = {m: [] for m in range(1, 13)}
    temp: dict[int, list[float]] = {m: [] for m in range(1, 13)}
    for path in sorted(Path(suomi_dir).glob("KITThr_*.plt")):
        year = int(path.stem.split("_")[1])
        data = np.loadtxt(path, usecols=(0, 4, 5), ndmin=2)
        night = (data[:, 0] % 1.0 > 0.1) & (data[:, 0] % 1.0 < 0.5)  # 02:24-12:00 UT = 19:24-05:00 MST
        ok = (
            night
            & (data[:, 1] >= 775.0)
            & (data[:, 1] <= 1000.0)
            & (data[:, 2] > -50.0)
            & (data[:, 2] < 50.0)
        )
        start = _dt.date(year, 1, 1).toordinal()
        months = np.array([_dt.date.fromordinal(start + int(d) - 1).month for d in data[ok, 0]])
        for m in range(1, 13):
            sel = months == m
            pres[m].extend(data[ok, 1][sel].tolist())
            temp[m].extend(data[ok, 2][sel].tolist())
    out = {}
    for m in range(1, 13):
        if not pres[m]:
            raise ProfileError("no valid Kitt Peak surface meteorology for a month", month=m)
        out[m] = (float(np.median(pres[m])), float(np.median(temp[m])) + 273.15, len(pres[m]))
    return out


def kitt_peak_surface_climatology(kpno_dir: Path) -> dict[int, tuple[float, float, int]]:
    """Monthly median night-time surface pressure (hPa) and temperature (K) at Kitt Peak, and count.

    From the SuomiNet ``KITThr_<year>.plt`` station files (columns: day of year, PWV,
    PWV error, zenith delay, pressure hPa, temperature C, ...), keeping pressures in
    775-1000 hPa (the pwv_kpno data cut), temperatures in -50..50 C, and night-time
    samples only (02:24-12:00 UT, 19:24-05:00 local MST): the observations are at night.
    """
    return _kitt_surface(str(Path(kpno_dir) / "pwv_kpno" / "suomi_data"))
