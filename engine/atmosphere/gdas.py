"""Precipitable water vapour from the pinned NOAA GDAS profiles (``gdas_profiles``).

The source holds, per GDAS grid point (``C<lon><lat>``: ``C-70.4-24.6`` Paranal,
``C-70.7-29.3`` La Silla, ``C-2.5+37.2`` Calar Alto), a ``gdas_profiles_<point>.tar.gz``
of 3-hourly profiles 2004-2025, one file ``<point>D<YYYY-MM-DD>T<HH>.gdas`` each: rows
of pressure (hPa), geopotential height (m), temperature (K) and relative humidity (%)
on the GDAS pressure levels (1000 hPa up).

PWV above the site (the definition of precipitable water, American Meteorological
Society, *Glossary of Meteorology*, "precipitable water": the column of water vapour
per unit area divided by the density of liquid water, integrated in pressure):

.. math::

    \\mathrm{PWV} = \\frac{1}{\\rho_w\\, g} \\int_{p_{top}}^{p_{site}} q\\, dp, \\qquad
    q = \\frac{\\varepsilon\\, e}{p - (1 - \\varepsilon)\\, e}, \\qquad
    e = \\frac{RH}{100}\\, e_s(T),

with :math:`\\varepsilon = M_{H_2O}/M_{air} = 0.622`, ``rho_w = 1000 kg m-3``,
``g = 9.80665 m s-2`` and the saturation vapour pressure over water of the WMO
(WMO-No. 8, 2008, Annex 4.B, Magnus form of Sonntag 1990):
:math:`e_s = 6.112\\, \\exp(17.62\\, t / (243.12 + t))` hPa, ``t`` in deg C.  In SI
units ``(1/g) \\int q\\, dp`` is in kg m-2, which is PWV in mm.

The integral starts at the site: the profile is interpolated to the site altitude
(``ln p``, ``T`` and ``RH`` linear in height) and the levels below it are dropped;
the trapezoid rule runs over the levels above, up to the top GDAS level.  GDAS
relative humidity is taken over water at every level (the cold upper levels, where
NCEP reports it over ice, hold a negligible part of the column).  Night-time
profiles only: local mean solar time (UT + longitude/15 h) from 19 h to 5 h, like
the Kitt Peak record's night.
"""

from __future__ import annotations

import gzip
import re
from pathlib import Path
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "GDAS_DIR", "GdasError", "GdasPwvMeta", "night_mask", "pwv_from_profile", "pwv_from_profiles",
    "read_gdas_pwv", "saturation_vapour_hpa", "site_state",
]

GDAS_DIR = "ASTRA/resources/atmosphere_profiles"
EPSILON = 0.622  # M_H2O / M_air
G0 = 9.80665  # m s-2
_NAME = re.compile(r"D(\d{4})-(\d{2})-(\d{2})T(\d{2})\.gdas$")


class GdasPwvMeta(TypedDict):
    """What :func:`read_gdas_pwv` read of a GDAS point, and the site's monthly medians.

    Month keys are 1..12 (strings once stored as JSON); ``None``: a month without samples.
    """

    point: str
    n_profiles: int
    n_kept: int
    #: profiles that do not reach down to the site
    n_site_outside_profile: int
    night_only: bool
    #: first and last year of the profiles (empty without any)
    years: list[int]
    median_mm: dict[int, float | None]
    surface_pressure_hpa: dict[int, float | None]
    surface_temperature_k: dict[int, float | None]


class GdasError(ValueError):
    """GDAS profiles that cannot give a PWV (missing archive, site above the profile)."""

    def __init__(self, message: str, **values: object) -> None:
        super().__init__(message)
        self.values = values


def saturation_vapour_hpa(t_k: NDArray[np.float64]) -> NDArray[np.float64]:
    """Saturation vapour pressure over water, hPa (WMO 2008, Annex 4.B; module docstring)."""
    t = np.asarray(t_k, dtype=np.float64) - 273.15
    return np.asarray(6.112 * np.exp(17.62 * t / (243.12 + t)), dtype=np.float64)


def pwv_from_profile(p_hpa: NDArray[np.float64], z_m: NDArray[np.float64], t_k: NDArray[np.float64],
                     rh_pct: NDArray[np.float64], altitude_m: float) -> float:
    """PWV (mm) above ``altitude_m`` of one profile (module docstring).

    Raises
    ------
    GdasError
        When the site is above the top of the profile or below its lowest level.
    """
    order = np.argsort(z_m)
    z, p, t, rh = (np.asarray(a, dtype=np.float64)[order] for a in (z_m, p_hpa, t_k, rh_pct))
    if not z[0] <= altitude_m < z[-1]:
        raise GdasError("site altitude outside the GDAS profile", altitude_m=altitude_m,
                        z_min_m=float(z[0]), z_max_m=float(z[-1]))
    above = z > altitude_m
    z_s = np.concatenate([[altitude_m], z[above]])
    p_s = np.exp(np.interp(z_s, z, np.log(p)))
    t_s = np.interp(z_s, z, t)
    rh_s = np.clip(np.interp(z_s, z, rh), 0.0, 100.0)
    e = rh_s / 100.0 * saturation_vapour_hpa(t_s)
    q = EPSILON * e / (p_s - (1.0 - EPSILON) * e)
    dp_pa = -np.diff(p_s) * 100.0
    return float(np.sum(0.5 * (q[1:] + q[:-1]) * dp_pa) / G0)


def night_mask(hour_ut: NDArray[np.float64], longitude_deg: float) -> NDArray[np.bool_]:
    """Local mean solar time (UT + lon/15 h) in [19 h, 24 h) or [0 h, 5 h)."""
    lmst = (np.asarray(hour_ut, dtype=np.float64) + longitude_deg / 15.0) % 24.0
    return np.asarray((lmst >= 19.0) | (lmst < 5.0))


def pwv_from_profiles(p_hpa: NDArray[np.float64], z_m: NDArray[np.float64], t_k: NDArray[np.float64],
                      rh_pct: NDArray[np.float64], altitude_m: float) -> NDArray[np.float64]:
    """:func:`pwv_from_profile` of many profiles at once, shape ``(n_profiles, n_levels)``.

    Each row's heights must increase; rows whose site lies outside the profile give NaN.
    """
    return site_state(p_hpa, z_m, t_k, rh_pct, altitude_m)[0]


def site_state(p_hpa: NDArray[np.float64], z_m: NDArray[np.float64], t_k: NDArray[np.float64],
               rh_pct: NDArray[np.float64], altitude_m: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """PWV above the site (mm), and the pressure (hPa) and temperature (K) at the site, per profile.

    The site's ``ln p`` and ``T`` are interpolated linearly in height between the two GDAS
    levels around it, as for the integral (:func:`pwv_from_profiles`); NaN outside.
    """
    z = np.asarray(z_m, dtype=np.float64)
    n, levels = z.shape
    k = (z <= altitude_m).sum(axis=1)  # levels at or below the site: the integral starts between k-1 and k
    ok = (k >= 1) & (k < levels)
    kk = np.clip(k, 1, levels - 1)
    rows = np.arange(n)
    z0, z1 = z[rows, kk - 1], z[rows, kk]
    w = (altitude_m - z0) / (z1 - z0)

    def at_site(a: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(a[rows, kk - 1] + w * (a[rows, kk] - a[rows, kk - 1]), dtype=np.float64)

    lnp = np.log(np.asarray(p_hpa, dtype=np.float64))
    t, rh = np.asarray(t_k, dtype=np.float64), np.clip(np.asarray(rh_pct, dtype=np.float64), 0.0, 100.0)

    def q_of(p: NDArray[np.float64], tt: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
        e = r / 100.0 * saturation_vapour_hpa(tt)
        return np.asarray(EPSILON * e / (p - (1.0 - EPSILON) * e), dtype=np.float64)

    p = np.exp(lnp)
    q = q_of(p, t, rh)
    p_s = np.exp(at_site(lnp))
    q_s = q_of(p_s, at_site(t), np.clip(at_site(np.asarray(rh_pct, dtype=np.float64)), 0.0, 100.0))
    seg = 0.5 * (q[:, 1:] + q[:, :-1]) * (p[:, :-1] - p[:, 1:]) * 100.0  # level j to j+1
    above = np.arange(levels - 1)[None, :] >= kk[:, None]
    first = 0.5 * (q_s + q[rows, kk]) * (p_s - p[rows, kk]) * 100.0  # site to level k
    out = (first + np.where(above, seg, 0.0).sum(axis=1)) / G0
    nan = np.full(n, np.nan)
    return (np.where(ok, out, nan), np.where(ok, p_s, nan), np.where(ok, at_site(t), nan))


def _members(archive: Path) -> list[tuple[str, bytes]]:
    """``(name, content)`` of every regular file of a ``.tar.gz``, read in one pass.

    The archive is decompressed whole (about 180 MB for 60,000 profiles) and its ustar
    headers are read by offset (name: bytes 0-100, size: octal at 124-136, type at 156;
    a GNU long name, type ``L``, names the next member; pax headers are skipped):
    :mod:`tarfile` spends 130 us of Python per member, this 2 us.
    """
    buf = gzip.decompress(Path(archive).read_bytes())
    out: list[tuple[str, bytes]] = []
    off, long_name = 0, None
    while off + 512 <= len(buf):
        header = buf[off:off + 512]
        if header.count(0) == 512:  # the end-of-archive blocks
            break
        size = int(header[124:136].strip(b"\0 ") or b"0", 8)
        kind = header[156:157]
        data = buf[off + 512:off + 512 + size]
        off += 512 + (size + 511) // 512 * 512
        if kind == b"L":
            long_name = data.rstrip(b"\0").decode()
            continue
        name = long_name or header[:100].rstrip(b"\0").decode()
        long_name = None
        if kind in (b"0", b"\0"):
            out.append((name, data))
    return out


def _profiles(archive: Path) -> tuple[list[tuple[int, int, int, int]], list[NDArray[np.float64]]]:
    """Every profile of an archive: its (year, month, day, hour UT) and its rows (P, HGT, T, RH)."""
    dates: list[tuple[int, int, int, int]] = []
    bodies: list[bytes] = []
    for name, raw in _members(archive):
        m = _NAME.search(name)
        if m is None:
            continue
        bodies.append(raw.split(b"\n", 1)[1] if raw.startswith(b"#") else raw)  # the column header
        dates.append((int(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))))
    counts = [len(b.split()) for b in bodies]
    values = np.array(b" ".join(bodies).split(), dtype=np.float64)
    out, pos = [], 0
    for c in counts:
        out.append(values[pos:pos + c].reshape(-1, 4) if c and c % 4 == 0 else np.empty((0, 4)))
        pos += c
    return dates, out


def read_gdas_pwv(gdas_dir: Path, point: str, altitude_m: float, longitude_deg: float, *,
                  night_only: bool = True) -> tuple[dict[int, NDArray[np.float64]], GdasPwvMeta]:
    """Night-time PWV (mm) per calendar month of every profile of a GDAS point.

    Parameters
    ----------
    gdas_dir : Path
        The extracted ``gdas_profiles`` source.
    point : str
        GDAS grid point (``"C-70.4-24.6"``).
    altitude_m, longitude_deg : float
        The site's altitude (where the integral starts) and longitude (local night).

    Returns
    -------
    by_month : dict
        Month -> PWV values (mm), in time order.
    meta : dict
        Counts, years, the monthly median PWV and the monthly median night-time pressure
        and temperature at the site (``surface_pressure_hpa``, ``surface_temperature_k``).
    """
    archive = Path(gdas_dir) / GDAS_DIR / f"gdas_profiles_{point}.tar.gz"
    if not archive.exists():
        raise GdasError(f"no GDAS archive for point {point!r} at {archive.name}; "
                        "run `telluric-rv data build --only sites` to fetch gdas_profiles", point=point)
    all_dates, profiles = _profiles(archive)
    shapes: dict[int, list[int]] = {}
    for i, rows in enumerate(profiles):
        if rows.shape[0] >= 2 and np.all(np.diff(rows[:, 1]) > 0):
            shapes.setdefault(rows.shape[0], []).append(i)
    pwv, ps, ts = (np.full(len(profiles), np.nan) for _ in range(3))
    for idx in shapes.values():  # one vectorised pass per number of levels
        block = np.stack([profiles[i] for i in idx])
        pres, hgt, temp, rh = (block[:, :, c] for c in range(4))
        pwv[idx], ps[idx], ts[idx] = site_state(pres, hgt, temp, rh, altitude_m)
    good = np.isfinite(pwv)
    n_bad = int((~good).sum())
    dates = [d for d, g in zip(all_dates, good, strict=True) if g]
    pwv, ps, ts = pwv[good], ps[good], ts[good]
    d = np.array(dates, dtype=np.int64).reshape(-1, 4)
    v = np.asarray(pwv, dtype=np.float64)
    order = np.lexsort((d[:, 3], d[:, 2], d[:, 1], d[:, 0]))
    d, v, ps, ts = d[order], v[order], ps[order], ts[order]
    keep = np.isfinite(v) & (v > 0.0)
    if night_only:
        keep &= night_mask(d[:, 3].astype(np.float64), longitude_deg)
    by_month = {m: v[keep & (d[:, 1] == m)] for m in range(1, 13)}

    def site_medians(arr: NDArray[np.float64]) -> dict[int, float | None]:
        sel = {m: arr[keep & (d[:, 1] == m)] for m in range(1, 13)}
        return {m: round(float(np.median(x)), 3) if x.size else None for m, x in sel.items()}

    meta: GdasPwvMeta = {
        "point": point, "n_profiles": int(v.size), "n_kept": int(keep.sum()), "n_site_outside_profile": n_bad,
        "night_only": night_only, "years": [int(d[:, 0].min()), int(d[:, 0].max())] if d.size else [],
        "median_mm": {m: round(float(np.median(x)), 4) if x.size else None for m, x in by_month.items()},
        "surface_pressure_hpa": site_medians(ps),
        "surface_temperature_k": site_medians(ts),
    }
    return by_month, meta
