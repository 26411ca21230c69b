"""Observing sites: geodetic position and altitude.

The true site of the studies is Kitt Peak; the mismatched ("K-profile") site is
Maunakea; Paranal is kept for validation against TAPAS spectra computed there.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SITES", "Site", "get_site"]


@dataclass(frozen=True)
class Site:
    """An observing site.

    Parameters
    ----------
    id : str
        Short identifier (``kitt_peak``).
    name : str
        Human-readable name.
    latitude_deg, longitude_deg : float
        Geodetic latitude (north positive) and longitude (east positive), degrees.
    altitude_m : float
        Altitude above mean sea level, metres.
    profile : str
        Standard MIPAS climatology scaled to the site: ``"std"`` (mid-latitude) or
        ``"tro"`` (tropical).
    """

    id: str
    name: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    profile: str = "std"


SITES: dict[str, Site] = {
    s.id: s
    for s in (
        Site("kitt_peak", "Kitt Peak, Arizona", 31.96, -111.60, 2096.0, "std"),
        Site("maunakea", "Maunakea, Hawaii", 19.82, -155.47, 4205.0, "tro"),
        Site("paranal", "Cerro Paranal, Chile", -24.625, -70.403, 2635.0, "std"),
    )
}


def get_site(site_id: str) -> Site:
    """Look up a site; the error lists the known ids."""
    try:
        return SITES[site_id]
    except KeyError:
        raise KeyError(f"unknown site {site_id!r}; known sites: {', '.join(sorted(SITES))}") from None
