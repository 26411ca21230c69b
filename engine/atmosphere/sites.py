"""Observing sites: position, base profile and the source of their PWV (the site table).

The table is data: ``engine/atmosphere/sites.json`` holds, per site, its id, name,
geodetic position and altitude, the MIPAS climatology its profile starts from, where
its monthly PWV comes from (``pwv_source``) and the citations of both.  PWV sources:

- ``"suominet"``: the measured SuomiNet GPS record (Kitt Peak, :mod:`engine.atmosphere.climate`);
- ``"gdas"``: NOAA GDAS profiles of the pinned ``gdas_profiles`` source, their humidity
  integrated above the site altitude (:mod:`engine.atmosphere.gdas`);
- ``"published"``: published percentiles (``pwv_stats``), cited in ``pwv_citation``;
- ``"custom"``: a user's twelve monthly medians (:func:`custom_site`).

The true site of the studies is Kitt Peak; the mismatched ("K-profile") site is
Maunakea.  A custom site is named by a canonical id ``custom:{json}`` (its whole
description, so that a configuration holding it is self-contained and its key is
content-addressed); :func:`get_site` parses it back.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TypeAlias, TypedDict

__all__ = [
    "CUSTOM_PREFIX",
    "PROFILES",
    "SITES",
    "SITE_TABLE_PATH",
    "MonthlyMedianPwv",
    "PublishedPwv",
    "PwvStats",
    "Site",
    "SiteDescription",
    "SiteError",
    "custom_site",
    "get_site",
    "load_site_table",
]

SITE_TABLE_PATH = Path(__file__).with_name("sites.json")
CUSTOM_PREFIX = "custom:"
#: MIPAS reference atmospheres a profile may start from (the ``lblrtm_continua`` source)
PROFILES = ("std", "tro", "equ")
PWV_SOURCES = ("suominet", "gdas", "published", "custom")


class SiteError(ValueError):
    """An invalid site description; ``field`` names the offending value."""

    def __init__(self, field: str, value: object, message: str) -> None:
        super().__init__(f"site.{field} = {value!r}: {message}")
        self.field = field
        self.value = value


class PublishedPwv(TypedDict):
    """``pwv_stats`` of a ``published`` site: percentiles ``[lo, 50, hi]`` and their PWV, mm.

    ``mm`` holds one row (``annual``) or twelve, January first (``monthly``).
    """

    kind: Literal["annual", "monthly"]
    percentiles: list[float]
    mm: list[list[float]]


class MonthlyMedianPwv(TypedDict):
    """``pwv_stats`` of a ``custom`` site: its twelve monthly median PWV, mm, January first."""

    kind: Literal["monthly_median"]
    mm: list[float]


#: the ``pwv_stats`` of a ``published`` or ``custom`` site
PwvStats: TypeAlias = PublishedPwv | MonthlyMedianPwv


class SiteDescription(TypedDict):
    """The JSON description of a site (:meth:`Site.describe`, a row of ``GET /v1/sites``)."""

    id: str
    name: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    profile: str
    profile_source: str
    pwv_source: str
    pwv_citation: str
    position_citation: str


@dataclass(frozen=True)
class Site:
    """An observing site (one row of the site table).

    Parameters
    ----------
    id : str
        Short identifier (``kitt_peak``; ``custom:{...}`` for a custom site).
    name : str
        Human-readable name.
    latitude_deg, longitude_deg : float
        Geodetic latitude (north positive) and longitude (east positive), degrees.
    altitude_m : float
        Altitude above mean sea level, metres.
    profile : str
        MIPAS climatology the profile starts from: ``"std"`` (mid-latitude),
        ``"tro"`` (tropical) or ``"equ"`` (equatorial).
    profile_source, pwv_source, pwv_citation, position_citation : str
        Where the profile and the PWV come from, with their references.
    gdas_point : str
        GDAS grid point of the ``gdas_profiles`` source (``"C-70.4-24.6"``) for
        ``pwv_source == "gdas"``.
    pwv_stats : mapping
        Published percentiles for ``"published"`` (``kind`` ``"annual"`` or
        ``"monthly"``, ``percentiles``, ``mm``: one row, or 12); the twelve medians
        for ``"custom"`` (``kind`` ``"monthly_median"``): a :data:`PwvStats`; empty
        for the other sources.
    """

    id: str
    name: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    profile: str = "std"
    profile_source: str = ""
    pwv_source: str = ""
    pwv_citation: str = ""
    position_citation: str = ""
    gdas_point: str = ""
    pwv_stats: Mapping[str, object] = field(default_factory=dict, compare=False, hash=False)

    @property
    def is_custom(self) -> bool:
        return self.id.startswith(CUSTOM_PREFIX)

    @property
    def slug(self) -> str:
        """A file-name-safe id: the id itself, ``custom-<sha256[:12]>`` for a custom site."""
        if not self.is_custom:
            return self.id
        return "custom-" + hashlib.sha256(self.id.encode()).hexdigest()[:12]

    def describe(self) -> SiteDescription:
        """The JSON description of the site (the row of ``GET /v1/sites``)."""
        return {
            "id": self.id, "name": self.name, "latitude_deg": self.latitude_deg,
            "longitude_deg": self.longitude_deg, "altitude_m": self.altitude_m, "profile": self.profile,
            "profile_source": self.profile_source, "pwv_source": self.pwv_source,
            "pwv_citation": self.pwv_citation, "position_citation": self.position_citation,
        }


def _check_position(latitude_deg: float, longitude_deg: float, altitude_m: float, profile: str) -> None:
    for name, v, lo, hi in (("latitude_deg", latitude_deg, -90.0, 90.0),
                            ("longitude_deg", longitude_deg, -180.0, 360.0),
                            ("altitude_m", altitude_m, 0.0, 6000.0)):
        if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
            raise SiteError(name, v, f"must be a number in [{lo:g}, {hi:g}]"
                            + (" (the MIPAS profiles start at 0 m; 6000 m is above every observatory)"
                               if name == "altitude_m" else ""))
    if profile not in PROFILES:
        raise SiteError("profile", profile, f"choose one of {list(PROFILES)} (MIPAS std, tropical, equ.)")


def load_site_table(path: Path = SITE_TABLE_PATH) -> dict[str, Site]:
    """The site table (``sites.json``), validated: every row has a PWV source and citations."""
    rows = json.loads(Path(path).read_text())["sites"]
    out: dict[str, Site] = {}
    for row in rows:
        site = Site(**row)
        _check_position(site.latitude_deg, site.longitude_deg, site.altitude_m, site.profile)
        if site.pwv_source not in PWV_SOURCES[:3] or not site.pwv_citation or not site.position_citation:
            raise SiteError("pwv_source", site.pwv_source, f"site {site.id}: need a pwv_source of "
                            f"{list(PWV_SOURCES[:3])} and pwv_citation, position_citation")
        if site.pwv_source == "gdas" and not site.gdas_point:
            raise SiteError("gdas_point", site.gdas_point, f"site {site.id}: name the GDAS grid point")
        out[site.id] = site
    return out


SITES: dict[str, Site] = load_site_table()


def custom_site(latitude_deg: float, longitude_deg: float, altitude_m: float,
                pwv_median_mm: Sequence[float], profile: str = "std") -> Site:
    """A user's site: position, twelve monthly median PWV values (mm) and a MIPAS profile.

    Raises
    ------
    SiteError
        Naming the field out of range (``latitude_deg`` in [-90, 90], ``longitude_deg`` in
        [-180, 360], ``altitude_m`` in [0, 6000], ``pwv_median_mm``: 12 values in (0, 100] mm,
        ``profile`` one of :data:`PROFILES`).
    """
    _check_position(latitude_deg, longitude_deg, altitude_m, profile)
    pwv = list(pwv_median_mm)
    if len(pwv) != 12 or not all(isinstance(v, int | float) and math.isfinite(v) and 0.0 < v <= 100.0
                                 for v in pwv):
        raise SiteError("pwv_median_mm", pwv, "give 12 monthly medians (January first), each in (0, 100] mm")
    # canonical: 1e-6 deg (0.1 m), 1 cm, 1 um of water; east-positive longitudes beyond 180 folded
    lat, alt = round(float(latitude_deg), 6), round(float(altitude_m), 2)
    lon = round(float(longitude_deg) - 360.0 if longitude_deg > 180.0 else float(longitude_deg), 6)
    pwv = [round(float(v), 4) for v in pwv]
    desc = {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": alt, "profile": profile,
            "pwv_median_mm": pwv}
    site_id = CUSTOM_PREFIX + json.dumps(desc, sort_keys=True, separators=(",", ":"))
    return Site(
        id=site_id, name=f"custom site {lat:+.4f} {lon:+.4f} {alt:.0f} m",
        latitude_deg=lat, longitude_deg=lon, altitude_m=alt, profile=profile,
        profile_source=f"MIPAS {profile} climatology (Remedios et al. 2007) cut at the site altitude",
        pwv_source="custom", pwv_citation="the user's twelve monthly medians",
        position_citation="given by the user",
        pwv_stats={"kind": "monthly_median", "mm": pwv},
    )


def get_site(site_id: str) -> Site:
    """A site of the table, or the custom site a ``custom:{json}`` id describes.

    Raises
    ------
    KeyError
        For an unknown id (the message lists the known ones).
    SiteError
        For a custom id whose description is invalid.
    """
    if site_id.startswith(CUSTOM_PREFIX):
        try:
            desc = json.loads(site_id[len(CUSTOM_PREFIX):])
        except json.JSONDecodeError as e:
            raise SiteError("id", site_id, f"not a custom site description ({e})") from None
        keys = {"latitude_deg", "longitude_deg", "altitude_m", "pwv_median_mm", "profile"}
        if not isinstance(desc, dict) or set(desc) != keys:
            raise SiteError("id", site_id, f"a custom site gives exactly {sorted(keys)}")
        return custom_site(**desc)
    try:
        return SITES[site_id]
    except KeyError:
        raise KeyError(f"unknown site {site_id!r}; known sites: {', '.join(sorted(SITES))} "
                       "(or a custom site: GET /v1/sites)") from None
