"""The nights model: airmass, PWV and barycentric correction of each simulated night.

Night ``d = 0..n-1`` is calendar day ``first_night_day + d`` of a year starting on
1 January (a non-leap calendar, 2023 for the astropy models; nights beyond day 364
continue into the next year); ``first_night_day`` is 0 unless the campaign starts later
(the day numbers of :class:`Nights` are calendar days).  Every model reads the calendar
day: the analytic hour-angle drift and BC sine, the astropy times, and the month of the
PWV draws.  Random draws come from
``numpy.random.default_rng(SeedSequence([seed, stream]))`` with one stream per
quantity, so changing e.g. the PWV climatology never changes the airmass draws.

Airmass (``airmass_model="transit_spread"``): the target (declination
``target_dec_deg``) is observed near transit at hour angle

    H_d = A_H sin(2 pi d / 365.25) + sigma_H N(0, 1),

a seasonal drift of the transit out of the middle of the night (amplitude ``A_H``)
plus scheduling jitter, clipped where the airmass would exceed ``max_airmass``.
The zenith distance follows from spherical trigonometry,
``cos z = sin(phi) sin(dec) + cos(phi) cos(dec) cos(H)``, and the airmass is the
plane-parallel ``X = sec z`` (within 0.5% of Young (1994) for X < 2).  At Kitt Peak
(phi = 31.96 deg) with dec = 0 this gives X from 1.18 to 2.0 with a mode near 1.2.

``airmass_model="astropy"``: the target at (``target_ra_deg``, ``target_dec_deg``)
is observed at its upper transit every night (a circumpolar best case as in the
studies); airmass from :class:`astropy.coordinates.AltAz` ``secz`` and the
barycentric correction from :meth:`SkyCoord.radial_velocity_correction`.

``airmass_model="astropy_night"``: each night the target is observed at its best hour,
the time of its highest altitude during astronomical night (the Sun's altitude below
:data:`SUN_ALTITUDE_NIGHT_DEG` = -18 deg).  Sun and target altitudes come from
:func:`astropy.coordinates.get_sun` and :class:`astropy.coordinates.AltAz` on one grid of
times per night, local mean midnight (``t = 2023-01-01 00:00 UTC + day - lon/360 d`` of
calendar day ``day``) plus :data:`NIGHT_GRID_H` (-7 h to +7 h in 10 min steps: the whole astronomical night at
|latitude| < 60 deg), vectorised over all nights at once (the precession-nutation
matrix and the Earth's ephemeris interpolated over 60 min,
:class:`~astropy.coordinates.erfa_astrom.ErfaAstromInterpolator`: the best-hour
airmasses move by 5e-11 from the uninterpolated transform and the same nights are kept,
at about a quarter of its time).  The best hour is a grid time: where the target
culminates in the dark it is within 5 min of transit (1.25 deg of hour angle: the airmass
is above ``sec(phi - dec)`` by at most ``X^2 cos(phi) cos(dec) (1 - cos 1.25 deg)``, a
relative 5e-4 at X = 2); where the best is at the edge of the night, it is the first or last
dark grid time.  A night is skipped when no dark grid time has the
target at plane-parallel airmass ``sec z <= max_airmass``; the observed nights keep
their day numbers, so ``n_nights`` counts calendar nights and the result holds the
observed ones.  The BC is :meth:`SkyCoord.radial_velocity_correction` at the site and the
best hour; ``hour_angle_h`` is the target's apparent local hour angle then.  A target whose
upper-transit airmass ``sec(phi - dec)`` exceeds ``max_airmass`` never rises above the
limit (:func:`check_target_rises`).

A target's season (:func:`target_season`): where no start is given, the service places
``n_nights < 365`` nights at the start day ``s`` (0..364) whose window ``s .. s + n - 1``
holds the most nights observable in the year's :func:`best_hours` (counted circularly,
day ``d`` as day ``d mod 365``); among equal windows, the one whose centre ``s + (n - 1)/2``
is nearest (circularly) the target's opposition (:func:`opposition_day`, the target
culminating at local midnight), then the earliest.  A year or more keeps 1 January.

PWV (``pwv_model="nightly"``): one value per night drawn (with replacement) from that
calendar month's measured PWV samples; ``"monthly_median"``: that month's median for
every night of it (no night-to-night scatter).  BC (analytic model): ``BC(d) = A sin(2 pi d/365.25 - pi/2)``
(docs/study.md).
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.sim.config import DAYS_PER_CALENDAR_YEAR, ConfigError  # config imports nothing of the nights

if TYPE_CHECKING:
    from astropy.coordinates import EarthLocation
    from astropy.time import Time

    from engine.sim.config import SimulationConfig
    from engine.sim.inputs.types import SimulationInputs

__all__ = ["MIN_OBSERVED_NIGHTS", "NIGHT_GRID_H", "STREAMS", "SUN_ALTITUDE_NIGHT_DEG", "Nights",
           "NotObservable", "Season", "bc_sine", "best_hours", "calendar_date", "check_observable",
           "check_target_rises", "day_of_calendar", "make_nights", "month_of_day", "observable_days",
           "opposition_day", "target_season", "transit_airmass"]

FloatArray = NDArray[np.float64]

#: Random streams of one seed (SeedSequence spawn keys).
STREAMS: dict[str, int] = {"airmass": 1, "pwv": 2, "noise": 3}

_DAYS_PER_YEAR = 365.25
#: Astronomical night: the Sun's centre this far below the horizon (deg).
SUN_ALTITUDE_NIGHT_DEG = -18.0
#: Times of each night's grid, hours from local mean midnight (10 min steps).
NIGHT_GRID_H: NDArray[np.float64] = np.arange(-42, 43, dtype=np.float64) / 6.0
NIGHT_GRID_H.setflags(write=False)
#: Support spacing (min) of astropy's interpolated precession-nutation and Earth ephemeris.
_INTERPOLATE_MIN = 60.0
#: The fewest observed nights a simulation runs on (``airmass_model="astropy_night"``).
MIN_OBSERVED_NIGHTS = 3
#: The calendar of the astropy models: day 0 is 1 January of this (non-leap) year.
_YEAR0 = "2023-01-01"


@dataclass(frozen=True)
class Nights:
    """Per-night observing conditions of the observed nights (read-only arrays, one per night).

    ``n_nights`` of them, except with ``airmass_model="astropy_night"``, which skips the
    nights the target cannot be observed (``day`` says which were kept).
    """

    day: NDArray[np.int64]
    month: NDArray[np.int64]
    airmass: FloatArray
    pwv_mm: FloatArray
    bc_km_s: FloatArray
    hour_angle_h: FloatArray

    @property
    def n(self) -> int:
        return int(self.day.size)


def rng_for(seed: int, stream: str) -> np.random.Generator:
    """The seeded generator of one named stream (see :data:`STREAMS`)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS[stream]]))


def bc_sine(day: ArrayLike, amplitude_km_s: float) -> FloatArray:
    """BC(d) = A sin(2 pi d / 365.25 - pi/2), km/s (docs/study.md)."""
    return amplitude_km_s * np.sin(2.0 * math.pi * np.asarray(day, dtype=np.float64) / _DAYS_PER_YEAR
                                   - math.pi / 2.0)


def month_of_day(day: ArrayLike) -> NDArray[np.int64]:
    """Calendar month (1-12) of day ``d`` counted from 1 January of a non-leap year."""
    dates = np.datetime64(_YEAR0) + np.asarray(day, dtype="timedelta64[D]")
    months: NDArray[np.int64] = (dates.astype("datetime64[M]").astype(np.int64) % 12 + 1).astype(np.int64)
    return months


def calendar_date(day: int) -> str:
    """The ISO date of day ``d`` of the nights' calendar (``0`` -> ``"2023-01-01"``; 365 is 2024-01-01)."""
    return str(np.datetime64(_YEAR0) + np.timedelta64(int(day), "D"))


def day_of_calendar(month: int, day: int) -> int:
    """Day of the year (0 = 1 January) of a calendar day in the nights' non-leap calendar.

    Raises
    ------
    ValueError
        For a day that does not exist in a non-leap year (29 February), saying which to give.
    """
    import datetime

    if (month, day) == (2, 29):
        raise ValueError("the nights follow a non-leap calendar, which has no 29 February; "
                         "give 28 February or 1 March")
    return datetime.date(2023, month, day).timetuple().tm_yday - 1


def _airmass_transit_spread(config: SimulationConfig, latitude_deg: float, n: int
                            ) -> tuple[FloatArray, FloatArray]:
    rng = rng_for(config.seed, "airmass")
    day = np.arange(config.first_night_day, config.first_night_day + n, dtype=np.float64)
    h = config.hour_angle_season_h * np.sin(2.0 * math.pi * day / _DAYS_PER_YEAR) \
        + config.hour_angle_jitter_h * rng.standard_normal(n)
    phi, dec = math.radians(latitude_deg), math.radians(config.target_dec_deg)
    a, b = math.sin(phi) * math.sin(dec), math.cos(phi) * math.cos(dec)
    if a + b <= 1.0 / config.max_airmass:
        raise ValueError(
            f"target_dec_deg={config.target_dec_deg}: the target never rises above airmass "
            f"{config.max_airmass} at latitude {latitude_deg} deg; choose a declination closer to it"
        )
    cos_hmax = (1.0 / config.max_airmass - a) / b
    hmax_h = 12.0 if cos_hmax <= -1.0 else math.degrees(math.acos(min(cos_hmax, 1.0))) / 15.0
    h = np.clip(h, -hmax_h, hmax_h)
    cos_z = a + b * np.cos(np.radians(15.0 * h))
    return 1.0 / cos_z, h


def _astropy_nights(config: SimulationConfig, lat: float, lon: float, alt: float, n: int
                    ) -> tuple[FloatArray, FloatArray]:
    """Airmass and BC (km/s) of the target at upper transit each night (astropy)."""
    import astropy.units as u
    from astropy.coordinates import AltAz, EarthLocation, SkyCoord
    from astropy.time import Time
    from astropy.utils import iers

    loc = EarthLocation(lat=lat * u.deg, lon=lon * u.deg, height=alt * u.m)
    target = SkyCoord(ra=config.target_ra_deg * u.deg, dec=config.target_dec_deg * u.deg, frame="icrs")
    with iers.conf.set_temp("auto_download", False), iers.conf.set_temp("auto_max_age", None):
        # local midnight (mean solar) of each night, then the nearest upper transit
        days = np.arange(config.first_night_day, config.first_night_day + n)
        t0 = Time(f"{_YEAR0}T00:00:00", scale="utc") + (days * u.day) - (lon / 360.0) * u.day
        lst = t0.sidereal_time("mean", longitude=loc.lon).to_value(u.hourangle)
        dh = ((config.target_ra_deg / 15.0 - lst + 12.0) % 24.0) - 12.0  # sidereal hours to transit
        t = t0 + (dh / 1.0027379093) * u.hour
        altaz = target.transform_to(AltAz(obstime=t, location=loc))
        airmass = np.asarray(altaz.secz, dtype=np.float64)
        bc = target.radial_velocity_correction("barycentric", obstime=t, location=loc).to_value(u.km / u.s)
    return airmass, np.asarray(bc, dtype=np.float64)


def transit_airmass(latitude_deg: float, dec_deg: float) -> float:
    """Plane-parallel airmass at upper transit, ``sec(phi - dec)`` (inf when it never rises).

    The lowest airmass a target of declination ``dec`` reaches at latitude ``phi``:
    ``cos z = sin(phi) sin(dec) + cos(phi) cos(dec) cos(H)`` is largest at ``H = 0``.
    """
    cos_z = math.cos(math.radians(latitude_deg - dec_deg))
    return 1.0 / cos_z if cos_z > 0.0 else math.inf


def check_target_rises(config: SimulationConfig, latitude_deg: float) -> None:
    """Raise :class:`~engine.sim.config.ConfigError` when the target never reaches ``max_airmass``.

    Raises
    ------
    ConfigError
        On ``target_dec_deg``, with the transit airmass, when ``sec(phi - dec) > max_airmass``.
    """
    x = transit_airmass(latitude_deg, config.target_dec_deg)
    if x > config.max_airmass:
        raise ConfigError(
            "target_dec_deg", config.target_dec_deg,
            f"the target never rises above airmass {config.max_airmass:g} at latitude {latitude_deg:g} deg "
            f"(its upper-transit airmass is {x:.3g}); choose a target that culminates higher "
            f"(|latitude - dec| < {math.degrees(math.acos(1.0 / config.max_airmass)):.1f} deg) "
            "or raise max_airmass",
        )


def _offline_iers() -> contextlib.ExitStack:
    """IERS tables as installed (no download; old tables accepted): the engine stays offline."""
    from astropy.utils import iers  # heavy import, only for the astropy nights models

    stack = contextlib.ExitStack()
    stack.enter_context(iers.conf.set_temp("auto_download", False))
    stack.enter_context(iers.conf.set_temp("auto_max_age", None))
    return stack


@functools.lru_cache(maxsize=32)  # the year's (every season at the site) beside the windows simulated
def _dark_grid(lat: float, lon: float, alt: float, n: int, first_day: int = 0
               ) -> tuple[Time, EarthLocation, NDArray[np.bool_]]:
    """The nights' time grid (flat astropy Time), the site and where the Sun is below -18 deg.

    Nights of calendar days ``first_day .. first_day + n - 1``; shape of the mask
    ``(n, NIGHT_GRID_H.size)``; shared by every target at the site.
    """
    import astropy.units as u  # heavy imports, only for the astropy nights models
    from astropy.coordinates import AltAz, EarthLocation, get_sun
    from astropy.coordinates.erfa_astrom import ErfaAstromInterpolator, erfa_astrom
    from astropy.time import Time

    loc = EarthLocation(lat=lat * u.deg, lon=lon * u.deg, height=alt * u.m)
    days = np.arange(first_day, first_day + n, dtype=np.float64)
    offset_d = (days[:, None] - lon / 360.0 + NIGHT_GRID_H[None, :] / 24.0).ravel()
    t = Time(f"{_YEAR0}T00:00:00", scale="utc") + offset_d * u.day
    with _offline_iers(), erfa_astrom.set(ErfaAstromInterpolator(_INTERPOLATE_MIN * u.min)):
        sun = get_sun(t).transform_to(AltAz(obstime=t, location=loc))
    dark = (np.asarray(sun.alt.to_value(u.deg), dtype=np.float64) < SUN_ALTITUDE_NIGHT_DEG).reshape(n, -1)
    dark.setflags(write=False)
    return t, loc, dark


@functools.lru_cache(maxsize=64)
def _best_airmass(lat: float, lon: float, alt: float, ra_deg: float, dec_deg: float, n: int, first_day: int
                  ) -> tuple[NDArray[np.int64], FloatArray]:
    """Each night's best dark grid time (index into :data:`NIGHT_GRID_H`) and the airmass then.

    ``inf`` where the target is never above the horizon in astronomical night.  Cached per
    site, target and nights (the season, the plan's check and the simulation share it);
    read-only arrays.
    """
    import astropy.units as u  # heavy imports, only for the astropy nights models
    from astropy.coordinates import AltAz, SkyCoord
    from astropy.coordinates.erfa_astrom import ErfaAstromInterpolator, erfa_astrom

    t, loc, dark = _dark_grid(lat, lon, alt, n, first_day)
    target = SkyCoord(ra=ra_deg * u.deg, dec=dec_deg * u.deg, frame="icrs")
    flat = np.flatnonzero(dark.ravel())
    secz_flat = np.full(dark.size, np.inf)
    with _offline_iers(), erfa_astrom.set(ErfaAstromInterpolator(_INTERPOLATE_MIN * u.min)):
        aa = target.transform_to(AltAz(obstime=t[flat], location=loc))
        up = np.asarray(aa.alt.to_value(u.deg), dtype=np.float64) > 0.0
        secz_flat[flat[up]] = np.asarray(aa.secz, dtype=np.float64)[up]
    secz = secz_flat.reshape(dark.shape)
    best = np.argmin(secz, axis=1).astype(np.int64)
    airmass = np.asarray(secz[np.arange(n), best], dtype=np.float64)
    best.setflags(write=False)
    airmass.setflags(write=False)
    return best, airmass


def best_hours(config: SimulationConfig, lat: float, lon: float, alt: float, n: int
               ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
    """The observable nights of the target and their best hour (``airmass_model="astropy_night"``).

    The ``n`` nights from calendar day ``config.first_night_day``.

    Returns
    -------
    day : ndarray of int
        The nights observed (calendar days): some dark grid time has ``sec z <= max_airmass``.
    airmass, bc_km_s, hour_angle_h : ndarray
        At each observed night's best hour (lowest ``sec z`` of its dark grid times).
    """
    import astropy.units as u  # heavy imports, only for the astropy nights models
    from astropy.coordinates import SkyCoord

    first = config.first_night_day
    t, loc, dark = _dark_grid(lat, lon, alt, n, first)
    best, airmass = _best_airmass(lat, lon, alt, config.target_ra_deg, config.target_dec_deg, n, first)
    kept = np.flatnonzero(airmass <= config.max_airmass).astype(np.int64)
    t_best = t[kept * dark.shape[1] + best[kept]]
    target = SkyCoord(ra=config.target_ra_deg * u.deg, dec=config.target_dec_deg * u.deg, frame="icrs")
    with _offline_iers():
        rvc = target.radial_velocity_correction("barycentric", obstime=t_best, location=loc)
        bc = rvc.to_value(u.km / u.s)
        lst_h = t_best.sidereal_time("apparent", longitude=loc.lon).to_value(u.hourangle)
    hour = (np.asarray(lst_h, dtype=np.float64) - config.target_ra_deg / 15.0 + 12.0) % 24.0 - 12.0
    return first + kept, np.asarray(airmass[kept], dtype=np.float64), np.asarray(bc, dtype=np.float64), hour


def observable_days(config: SimulationConfig, lat: float, lon: float, alt: float) -> NDArray[np.int64]:
    """The calendar days of the configuration's nights on which its target can be observed.

    The days :func:`best_hours` keeps (a dark grid time at ``sec z <= max_airmass``), without
    the barycentric correction: the plan's check, cached with the simulation's own geometry.
    """
    first = config.first_night_day
    _, airmass = _best_airmass(lat, lon, alt, config.target_ra_deg, config.target_dec_deg,
                               config.n_nights, first)
    days: NDArray[np.int64] = first + np.flatnonzero(airmass <= config.max_airmass).astype(np.int64)
    return days


def opposition_day(ra_deg: float, longitude_deg: float = 0.0) -> int:
    """The day of the year (0-364) a target of right ascension ``ra_deg`` culminates at local midnight.

    Its opposition: the day the Sun's apparent right ascension at local mean midnight is
    nearest ``ra_deg + 180 deg``.  The Sun is the Astronomical Almanac's low-precision
    solar position (section C, "Low precision formulas for the Sun", 0.01 deg 1950-2050):
    with ``n = JD - 2451545.0``,

        L = 280.460 + 0.9856474 n,   g = 357.528 + 0.9856003 n          (deg)
        lambda = L + 1.915 sin g + 0.020 sin 2g,   eps = 23.439 - 4e-7 n
        alpha = atan2(cos eps sin lambda, cos lambda);

    the Sun's RA moves about 1 deg a day, so the day is exact to about one day.
    """
    day = np.arange(DAYS_PER_CALENDAR_YEAR, dtype=np.float64)
    n = 2459945.5 - 2451545.0 + day - longitude_deg / 360.0  # JD 2459945.5 = 2023-01-01 00:00 UT
    g = np.radians(357.528 + 0.9856003 * n)
    lam = np.radians(280.460 + 0.9856474 * n + 1.915 * np.sin(g) + 0.020 * np.sin(2.0 * g))
    eps = np.radians(23.439 - 4e-7 * n)
    alpha = np.degrees(np.arctan2(np.cos(eps) * np.sin(lam), np.cos(lam)))
    off = (alpha - ra_deg - 180.0 + 180.0) % 360.0 - 180.0
    return int(np.argmin(np.abs(off)))


@dataclass(frozen=True)
class Season:
    """Where ``n_nights`` nights of a target at a site are best placed (:func:`target_season`).

    Attributes
    ----------
    first_night_day : int
        The chosen start (calendar day 0-364; 0 for a year or more).
    n_nights : int
        The window's length.
    n_observable : int
        Observable nights in the window (the year's, counted circularly).
    opposition_day : int
        The target's opposition (:func:`opposition_day`), the tie-break.
    observable_days_of_year : int
        Observable nights in the whole year from 1 January.
    """

    first_night_day: int
    n_nights: int
    n_observable: int
    opposition_day: int
    observable_days_of_year: int


@functools.lru_cache(maxsize=256)
def target_season(lat: float, lon: float, alt: float, ra_deg: float, dec_deg: float, max_airmass: float,
                  n_nights: int) -> Season:
    """The start day that places ``n_nights`` nights in the target's season at the site.

    With ``m_d`` = 1 when day ``d`` of the year is observable (:func:`best_hours` over the
    365 nights from 1 January: a dark grid time at ``sec z <= max_airmass``), the window of
    start ``s`` holds ``N(s) = sum_{k < n} m_{(s + k) mod 365}`` observable nights.  The start
    maximises ``N(s)``; among the maxima, the window whose centre ``s + (n - 1)/2`` is
    circularly nearest the target's opposition (:func:`opposition_day`), then the earliest.
    ``n_nights >= 365`` keeps 0 (1 January): a year holds every season.  Cached per site
    position, target, ``max_airmass`` and ``n_nights`` (the year's geometry per site and
    target, :func:`_best_airmass`).
    """
    year = DAYS_PER_CALENDAR_YEAR
    _, airmass = _best_airmass(lat, lon, alt, ra_deg, dec_deg, year, 0)
    mask = (airmass <= max_airmass).astype(np.int64)
    opposition = opposition_day(ra_deg, lon)
    if n_nights >= year:
        return Season(0, n_nights, int(mask.sum()), opposition, int(mask.sum()))
    csum = np.concatenate([[0], np.cumsum(np.concatenate([mask, mask]))])
    starts = np.arange(year)
    counts = csum[starts + n_nights] - csum[starts]
    best = np.flatnonzero(counts == counts.max())
    offset = (best + (n_nights - 1) / 2.0 - opposition) % year
    distance = np.minimum(offset, year - offset)
    start = int(best[np.argmin(distance)])  # argmin: the earliest of equal distances
    return Season(start, n_nights, int(counts[start]), opposition, int(mask.sum()))


class NotObservable(ConfigError):
    """The target is observable on fewer than :data:`MIN_OBSERVED_NIGHTS` of the simulated nights.

    Attributes
    ----------
    n_observable, n_nights, first_night_day : int
        What the configuration's nights hold.
    season : Season
        The target's season for ``n_nights`` (:func:`target_season`): the start to give instead.
    """

    def __init__(self, n_observable: int, n_nights: int, first_night_day: int, max_airmass: float,
                 season: Season) -> None:
        if season.n_observable >= MIN_OBSERVED_NIGHTS:
            fix = (f"start the nights on {calendar_date(season.first_night_day)} instead (the target's "
                   f"season: {season.n_observable} of {n_nights} nights observable), or simulate more nights")
        else:
            fix = (f"no {n_nights}-night window holds {MIN_OBSERVED_NIGHTS} (the best, from "
                   f"{calendar_date(season.first_night_day)}, holds {season.n_observable}; the year "
                   f"{season.observable_days_of_year}): choose a target that culminates higher, raise "
                   "max_airmass or simulate more nights")
        super().__init__(
            "first_night_day", first_night_day,
            f"the target is observable (airmass <= {max_airmass:g} in astronomical night) on {n_observable} "
            f"of the {n_nights} nights from {calendar_date(first_night_day)}; {fix}",
        )
        self.n_observable = n_observable
        self.n_nights = n_nights
        self.first_night_day = first_night_day
        self.max_airmass = max_airmass
        self.season = season


def check_observable(config: SimulationConfig, lat: float, lon: float, alt: float) -> int:
    """The number of observable nights of the configuration (``airmass_model="astropy_night"``).

    Raises
    ------
    NotObservable
        When it is below :data:`MIN_OBSERVED_NIGHTS`, with the target's season for
        ``n_nights`` (:func:`target_season`) in the message and as data.
    """
    k = int(observable_days(config, lat, lon, alt).size)
    if k < MIN_OBSERVED_NIGHTS:
        season = target_season(lat, lon, alt, config.target_ra_deg, config.target_dec_deg, config.max_airmass,
                               config.n_nights)
        raise NotObservable(k, config.n_nights, config.first_night_day, config.max_airmass, season)
    return k


def _observed_nights(config: SimulationConfig, lat: float, lon: float, alt: float
                     ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
    """:func:`best_hours` after :func:`check_target_rises` and :func:`check_observable`."""
    check_target_rises(config, lat)
    check_observable(config, lat, lon, alt)
    return best_hours(config, lat, lon, alt, config.n_nights)


def make_nights(config: SimulationConfig, inputs: SimulationInputs) -> Nights:
    """The nights of a configuration (airmass, PWV, BC) for the true site of ``inputs``.

    Parameters
    ----------
    config : SimulationConfig
    inputs : SimulationInputs
        Its true site's position and monthly PWV samples are used.
    """
    n = config.n_nights
    site = inputs.true
    if config.airmass_model == "astropy_night":  # the observed nights only
        day, airmass, bc, hour = _observed_nights(config, site.latitude_deg, site.longitude_deg,
                                                  site.altitude_m)
    elif config.airmass_model == "astropy":
        day = np.arange(config.first_night_day, config.first_night_day + n, dtype=np.int64)
        airmass, bc = _astropy_nights(config, site.latitude_deg, site.longitude_deg, site.altitude_m, n)
        hour = np.zeros(n)
        if np.any(airmass < 1.0) or np.any(airmass > 10.0):
            raise ValueError(f"target_dec_deg={config.target_dec_deg}: transit airmass out of range")
    else:
        day = np.arange(config.first_night_day, config.first_night_day + n, dtype=np.int64)
        airmass, hour = _airmass_transit_spread(config, site.latitude_deg, n)
        bc = bc_sine(day, config.bc_amplitude_km_s)
    month = month_of_day(day)
    rng = rng_for(config.seed, "pwv")
    pwv = np.empty(day.size)
    for m in range(1, 13):
        sel = month == m
        if not np.any(sel):
            continue
        samples = np.asarray(inputs.pwv_samples_mm[m - 1])
        if config.pwv_model == "monthly_median":
            pwv[sel] = np.median(samples)
        else:
            pwv[sel] = rng.choice(samples, size=int(sel.sum()), replace=True)
    arrays = [day, month, airmass, pwv, bc, hour]
    for a in arrays:
        a.setflags(write=False)
    return Nights(day=day, month=month, airmass=airmass, pwv_mm=pwv, bc_km_s=bc, hour_angle_h=hour)
