"""The frozen configuration of one simulation and its content-addressed key.

A :class:`SimulationConfig` holds the *physics* of one simulated year (star, sites,
instrument, nights model, methods) with a default for every field; the studies'
fiducial is the default.  :meth:`SimulationConfig.key` hashes a canonical JSON of
the physics, rounded to physical tolerance, together with the data checksums and
the engine version: the same physics always maps to the same cached result, and an
execution knob (number of workers, progress callback) never enters the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypedDict, Unpack, cast

from engine._version import __version__
from engine.atmosphere.sites import CUSTOM_PREFIX, SITES, get_site
from engine.jsontypes import JSONObject

__all__ = [
    "AIRMASS_MODELS",
    "COVERAGE_FIELDS",
    "DAYS_PER_CALENDAR_YEAR",
    "METHODS",
    "POSTPROCESS_FIELDS",
    "PWV_MODELS",
    "STAR_SOURCES",
    "ConfigError",
    "ConfigFields",
    "SimulationConfig",
]

#: The five RV extraction methods of docs/study.md, in the studies' order.
METHODS: tuple[str, ...] = (
    "ccf_no_correction",
    "ccf_division",
    "ccf_division_mismatch",
    "forward_model",
    "forward_model_mismatch",
)

#: Nights models: ``"transit_spread"`` (seeded, analytic, any site), ``"astropy"`` (real
#: airmass and barycentric correction of the target at upper transit every night) or
#: ``"astropy_night"`` (the target at its best hour of astronomical night, nights it cannot
#: be observed at ``max_airmass`` skipped; :mod:`engine.sim.setup.nights`).
AIRMASS_MODELS: tuple[str, ...] = ("transit_spread", "astropy", "astropy_night")

#: Where the stellar spectrum comes from: ``"synthesis"`` (the built SME presets, the
#: default) or ``"phoenix"`` (PHOENIX-ACES HiRes, fetched once: docs/stars.md).
STAR_SOURCES: tuple[str, ...] = ("synthesis", "phoenix")

TELLURIC_WEIGHTINGS: tuple[str, ...] = ("none", "T", "T2")
RMS_ABOUT: tuple[str, ...] = ("mean", "zero")
#: Fields that say which orders a simulation holds, not how any order is computed.
COVERAGE_FIELDS: tuple[str, ...] = ("min_nm", "max_nm", "n_orders", "order_edges_nm")
#: Fields that only change how a result's orders are read (the statistic over nights, which
#: stored photon limit is quoted), never an order's or the nights' content: every order
#: stores all three photon weightings, and the RMS is taken at budget time.  The order and
#: nights keys hold them at their defaults, so all their values share the same orders (and
#: the defaults' keys are the ones they always were).
POSTPROCESS_FIELDS: dict[str, Any] = {"rms_about": "mean", "photon_telluric_weighting": "none"}
#: Nights PWV models: ``"nightly"`` (a draw from the night's month of measured PWV) or
#: ``"monthly_median"`` (every night of a month at that month's median measured PWV).
PWV_MODELS: tuple[str, ...] = ("nightly", "monthly_median")
#: Fields added after caches existed: left out of the canonical physics (every key) while
#: they hold these defaults, so configurations that do not use them keep their keys.
_KEY_OMIT_AT_DEFAULT: dict[str, Any] = {"pwv_model": "nightly", "star_source": "synthesis",
                                         "mismatch_pwv": "auto", "first_night_day": 0}
#: Days of the nights model's calendar year (a non-leap year; ``first_night_day`` < this).
DAYS_PER_CALENDAR_YEAR = 365
#: PWV of the mismatched templates each night: ``"same_night"`` (the true night's PWV, mm),
#: ``"own"`` (a draw from the mismatched site's own climatology of the month, its own stream),
#: ``"auto"`` (the default: ``same_night`` for Maunakea, the studies' mismatched site, ``own``
#: for every other; :func:`engine.sim.inputs.pwv.mismatch_pwv_mode`).
MISMATCH_PWV: tuple[str, ...] = ("auto", "same_night", "own")


def _known_site(site_id: object) -> bool:
    """Whether a site id names a row of the site table or a valid custom site."""
    if not isinstance(site_id, str):
        return False
    try:
        get_site(site_id)
    except (KeyError, ValueError):
        return False
    return True


class ConfigError(ValueError):
    """An invalid configuration field; ``field`` names it, ``value`` is what was given."""

    def __init__(self, field: str, value: object, message: str) -> None:
        super().__init__(f"{field}={value!r}: {message}")
        self.field = field
        self.value = value


def _round_sig(x: float, digits: int = 9) -> float:
    """Round to ``digits`` significant digits (physical tolerance of the key)."""
    if x == 0.0 or not math.isfinite(x):
        return x
    return round(x, digits - 1 - math.floor(math.log10(abs(x))))


class ConfigFields(TypedDict, total=False):
    """The fields of :class:`SimulationConfig` by name, any subset (keyword arguments).

    Types :meth:`SimulationConfig.replace` and :meth:`SimulationConfig.from_physics`;
    a test checks that it names every field with the dataclass's type.
    """

    star: str
    site: str
    mismatch_site: str
    mismatch_pwv: str
    resolving_power: float
    sampling_px_per_resel: float
    n_nights: int
    first_night_day: int
    bc_amplitude_km_s: float
    seed: int
    min_nm: float
    max_nm: float
    n_orders: int
    methods: tuple[str, ...]
    fit_microtellurics: bool
    microtelluric_depth: float
    injected_rv_m_s: float
    airmass_model: str
    target_ra_deg: float
    target_dec_deg: float
    hour_angle_season_h: float
    hour_angle_jitter_h: float
    max_airmass: float
    lsf_truncation_sigma: float
    shift_spline_order: int
    photon_telluric_weighting: str
    photon_noise_snr: float
    include_tellurics: bool
    fm_max_iter: int
    ccf_window_km_s: float
    rms_about: str
    species: tuple[str, ...]
    order_edges_nm: tuple[float, ...] | None
    star_source: str
    pwv_model: str


@dataclass(frozen=True)
class SimulationConfig:
    """One simulated year of nightly observations (the physics only).

    Parameters
    ----------
    star : str
        Stellar preset id (``engine.stars.presets.STARS``), e.g. ``"M2V"``, ``"G2V"``.
    site, mismatch_site : str
        Site ids of the true atmosphere and of the mismatched ("K-profile") templates.
    resolving_power : float
        R = lambda / FWHM of the Gaussian LSF, constant over the range.
    sampling_px_per_resel : float
        Detector pixels per LSF FWHM.  Default 3: above Nyquist (2) so a Gaussian LSF
        is sampled without aliasing the stellar lines, and the value of modern
        stabilised spectrographs (ESPRESSO, NEID, EXPRES sample the FWHM by 3-4 px).
    n_nights : int
        Nights simulated, one per calendar day from ``first_night_day`` on.
    first_night_day : int
        The campaign's start: night ``d`` is calendar day ``first_night_day + d`` (0 = 1
        January of a non-leap year; nights beyond day 364 continue into the next year).  Every
        nights model reads the calendar day: the astropy geometry (the Sun, the target and the
        BC at that date), the analytic model's seasonal hour-angle drift and BC sine, and the
        month of the PWV draws.  Absent from :meth:`physics` at 0, so configurations from
        1 January keep the keys they had before the field.  The service places a target's
        campaign in its season (:func:`engine.sim.setup.nights.target_season`) when no start
        is given.
    bc_amplitude_km_s : float
        Semi-amplitude A of the barycentric correction BC(d) = A sin(2 pi d/365.25 - pi/2).
        Fiducial 10.7 km/s (the studies); 30 km/s is the printed equation's value.
    seed : int
        Seed of the nights model (airmass, PWV draws, photon noise); recorded in
        provenance.
    min_nm, max_nm : float
        Range cut into ``n_orders`` orders of constant d(lambda)/lambda.
    n_orders : int
        Number of orders (edges in geometric progression).
    order_edges_nm : tuple of float, optional
        A custom order table: ``n_orders + 1`` increasing edges, the first ``min_nm`` and
        the last ``max_nm``; when given it replaces the geometric progression
        (:func:`engine.sim.setup.orders.order_edges_nm`).  Coverage, like the three above: an
        order's result depends only on its own edges (``order_key``).
    methods : tuple of str
        Subset of :data:`METHODS` to run.
    fit_microtellurics : bool
        Fit also the species whose maximum depth in an order is below
        ``microtelluric_depth`` (fiducial: frozen at their nominal strength).
    microtelluric_depth : float
        Depth threshold (1 - T) of a species in an order below which it is frozen.
    injected_rv_m_s : float
        Stellar RV injected on every night (the error is measured minus injected).
    airmass_model : str
        ``"transit_spread"``: the target is observed near transit with a seasonal
        hour-angle drift plus scheduling jitter (see :mod:`engine.sim.setup.nights`);
        ``"astropy"``: real airmass and barycentric correction of the target
        (``target_ra_deg``, ``target_dec_deg``) at transit each night; ``"astropy_night"``:
        the target at its highest altitude during astronomical night (Sun below -18 deg),
        airmass at most ``max_airmass``, real barycentric correction; nights it cannot be
        observed are skipped (the result holds the observed nights only).
    target_ra_deg, target_dec_deg : float
        Target coordinates (ICRS).  The default declination, 0 deg, puts the
        transit airmass at Kitt Peak at 1.18 (mode of the distribution 1.1-1.3).
    hour_angle_season_h, hour_angle_jitter_h : float
        Seasonal hour-angle drift amplitude and Gaussian scheduling jitter (hours).
    max_airmass : float
        Nights are observed no lower than this airmass (clipped hour angle; with
        ``"astropy_night"``, nights without a dark time below it are skipped).
    lsf_truncation_sigma : float
        Half-width of the discrete Gaussian LSF kernel, in sigma (5 sigma leaves
        5.7e-7 of the kernel's weight out; kernels are renormalised to unit sum).
    shift_spline_order : int
        Order of the B-spline that shifts the stellar spectrum on the native grid
        (3 or 5).  Quintic interpolates a 3 km/s wide line sampled at 0.3 km/s to
        ~1e-6 and is C4-smooth in velocity, so Newton/golden-section peak finders
        see a smooth function.
    photon_telluric_weighting : str
        ``"none"`` (the studies: stellar information only), ``"T"`` (Poisson noise
        after dividing by the telluric: W T) or ``"T2"`` (W T^2, as some tools do);
        applies to ``photon_sigma_snr1_m_s``.
    photon_noise_snr : float
        0 (fiducial): noiseless observations.  > 0: Poisson-like Gaussian noise of
        continuum SNR per pixel, drawn from the seeded generator (Monte-Carlo checks).
    include_tellurics : bool
        False turns the atmosphere off (control runs).
    fm_max_iter : int
        Gauss-Newton iterations of the forward model at most; nights stop on
        convergence (typically 2-4), so the cap only costs on hard, saturated orders.
    ccf_window_km_s : float
        Half-width of the velocity search window around the barycentric shift.
    rms_about : str
        ``"mean"``: RMS about the nightly mean (a constant offset is degenerate with the
        systemic velocity, so it is not an RV error); ``"zero"``: about the injected RV.
        Post-processing (:data:`POSTPROCESS_FIELDS`): not part of the order keys.
    star_source : str
        One of :data:`STAR_SOURCES`: the stellar spectrum of ``star`` from the SME
        synthesis (``"synthesis"``, the default) or from PHOENIX-ACES HiRes interpolated
        at the preset's parameters (``"phoenix"``).  Absent from :meth:`physics` at its
        default, so the keys of synthesis configurations are those of before the field.
    pwv_model : str
        ``"nightly"`` (fiducial): each night's PWV is a draw, with replacement, from the
        measured PWV of its calendar month, so the water column varies night to night as
        at a real site.  ``"monthly_median"``: every night of a month at that month's
        median measured PWV (the water of the studies' one state per month); it keeps the
        seasonal cycle and removes the night-to-night scatter that division and the
        mismatched templates must follow.  Left out of the keys at its default.
    mismatch_pwv : str
        One of :data:`MISMATCH_PWV`: the PWV the mismatched templates are scaled to each
        night.  ``"auto"`` (default) keeps the studies' convention for Maunakea (the true
        night's PWV) and lets any other mismatched site draw its own.  Left out of the keys
        at its default (the mismatch site, in every key, decides what ``auto`` means).
    """

    star: str = "M2V"
    site: str = "kitt_peak"
    mismatch_site: str = "maunakea"
    resolving_power: float = 120_000.0
    sampling_px_per_resel: float = 3.0
    n_nights: int = 365
    first_night_day: int = 0
    bc_amplitude_km_s: float = 10.7
    seed: int = 20220101
    min_nm: float = 350.0
    max_nm: float = 2500.0
    n_orders: int = 230
    methods: tuple[str, ...] = METHODS
    fit_microtellurics: bool = False
    microtelluric_depth: float = 0.01
    injected_rv_m_s: float = 0.0
    airmass_model: str = "transit_spread"
    target_ra_deg: float = 165.0
    target_dec_deg: float = 0.0
    hour_angle_season_h: float = 1.5
    hour_angle_jitter_h: float = 1.0
    max_airmass: float = 2.0
    lsf_truncation_sigma: float = 5.0
    shift_spline_order: int = 5
    photon_telluric_weighting: str = "none"
    photon_noise_snr: float = 0.0
    include_tellurics: bool = True
    fm_max_iter: int = 30
    ccf_window_km_s: float = 3.0
    rms_about: str = "mean"
    species: tuple[str, ...] = field(default=("h2o", "ch4", "co2", "n2o", "o2", "o3"))
    order_edges_nm: tuple[float, ...] | None = None
    star_source: str = "synthesis"
    pwv_model: str = "nightly"
    mismatch_pwv: str = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "species", tuple(self.species))
        if self.order_edges_nm is not None:
            object.__setattr__(self, "order_edges_nm", tuple(float(e) for e in self.order_edges_nm))
        self._check()

    def _check(self) -> None:
        def need(cond: bool, name: str, msg: str) -> None:
            if not cond:
                raise ConfigError(name, getattr(self, name), msg)

        need(self.resolving_power >= 1000.0, "resolving_power", "must be >= 1000")
        need(self.resolving_power <= 300_000.0, "resolving_power",
             "must be <= 300000 (the native grid samples the LSF by >= 3 points per sigma)")
        need(1.0 <= self.sampling_px_per_resel <= 10.0, "sampling_px_per_resel", "must be in [1, 10]")
        need(isinstance(self.n_nights, int) and 3 <= self.n_nights <= 3660, "n_nights",
             "must be an integer in [3, 3660]")
        start, last = self.first_night_day, DAYS_PER_CALENDAR_YEAR - 1
        need(isinstance(start, int) and not isinstance(start, bool) and 0 <= start <= last,
             "first_night_day", f"must be an integer day of the year in [0, {last}] "
             "(0 = 1 January, a non-leap calendar)")
        need(0.0 <= self.bc_amplitude_km_s <= 35.0, "bc_amplitude_km_s", "must be in [0, 35] km/s")
        need(0.0 < self.min_nm < self.max_nm, "min_nm", "need 0 < min_nm < max_nm")
        need(isinstance(self.n_orders, int) and self.n_orders >= 1, "n_orders", "must be an integer >= 1")
        need(len(self.methods) > 0 and all(m in METHODS for m in self.methods), "methods",
             f"choose a non-empty subset of {list(METHODS)}")
        need(len(set(self.methods)) == len(self.methods), "methods", "methods are listed twice")
        need(0.0 < self.microtelluric_depth < 1.0, "microtelluric_depth", "must be in (0, 1)")
        need(abs(self.injected_rv_m_s) < 1e5, "injected_rv_m_s", "must be below 100 km/s")
        need(self.airmass_model in AIRMASS_MODELS, "airmass_model", f"choose one of {list(AIRMASS_MODELS)}")
        need(-90.0 <= self.target_dec_deg <= 90.0, "target_dec_deg", "must be in [-90, 90]")
        need(1.0 < self.max_airmass <= 5.0, "max_airmass", "must be in (1, 5]")
        need(self.hour_angle_season_h >= 0.0, "hour_angle_season_h", "must be >= 0")
        need(self.hour_angle_jitter_h >= 0.0, "hour_angle_jitter_h", "must be >= 0")
        need(3.0 <= self.lsf_truncation_sigma <= 10.0, "lsf_truncation_sigma", "must be in [3, 10]")
        need(self.shift_spline_order in (3, 5), "shift_spline_order", "must be 3 or 5")
        need(self.photon_telluric_weighting in TELLURIC_WEIGHTINGS, "photon_telluric_weighting",
             f"choose one of {list(TELLURIC_WEIGHTINGS)}")
        need(self.photon_noise_snr >= 0.0, "photon_noise_snr", "must be >= 0 (0 = noiseless)")
        need(1 <= self.fm_max_iter <= 100, "fm_max_iter", "must be in [1, 100]")
        need(0.3 <= self.ccf_window_km_s <= 50.0, "ccf_window_km_s", "must be in [0.3, 50] km/s")
        need(self.rms_about in RMS_ABOUT, "rms_about", f"choose one of {list(RMS_ABOUT)}")
        need(len(self.species) > 0, "species", "name at least one species")
        need(self.star_source in STAR_SOURCES, "star_source", f"choose one of {list(STAR_SOURCES)}")
        need(self.pwv_model in PWV_MODELS, "pwv_model", f"choose one of {list(PWV_MODELS)}")
        need(self.mismatch_pwv in MISMATCH_PWV, "mismatch_pwv", f"choose one of {list(MISMATCH_PWV)}")
        for name in ("site", "mismatch_site"):
            need(_known_site(getattr(self, name)), name,
                 f"choose one of {sorted(SITES)} or a custom site ({CUSTOM_PREFIX}{{...}}, "
                 "engine.atmosphere.sites.custom_site)")
        if self.order_edges_nm is not None:
            e = self.order_edges_nm
            need(len(e) == self.n_orders + 1, "order_edges_nm", "give n_orders + 1 edges")
            need(all(b > a for a, b in itertools.pairwise(e)), "order_edges_nm", "edges must increase")
            ends = math.isclose(e[0], self.min_nm, rel_tol=1e-12) and \
                math.isclose(e[-1], self.max_nm, rel_tol=1e-12)
            need(ends, "order_edges_nm", "the first edge must be min_nm and the last max_nm")
        need(self.order_width_px >= 50.0, "n_orders",
             f"orders would be {self.order_width_px:.0f} px wide (< 50); use fewer orders or a wider range")

    @property
    def order_width_px(self) -> float:
        """Approximate pixels per order (of the narrowest order with a custom table)."""
        if self.order_edges_nm is not None:
            e = self.order_edges_nm
            width = min(math.log(b / a) for a, b in itertools.pairwise(e))
            return width * self.resolving_power * self.sampling_px_per_resel
        return math.log(self.max_nm / self.min_nm) / self.n_orders * self.resolving_power * \
            self.sampling_px_per_resel

    def physics(self) -> JSONObject:
        """The canonical description of the physics: every field, floats rounded."""
        out: JSONObject = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in _KEY_OMIT_AT_DEFAULT and v == _KEY_OMIT_AT_DEFAULT[f.name]:
                continue  # absent at its default: keys written before the field existed stay valid
            if f.name == "order_edges_nm":
                if v is None:  # absent when unset: keys of geometric-order configurations are unchanged
                    continue
                v = [_round_sig(x) for x in v]
            elif isinstance(v, float):
                v = _round_sig(v)
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    def key(self, data_checksums: Mapping[str, str] | None = None) -> str:
        """Content address: sha256 of the canonical physics, data checksums, engine version.

        Returns the first 24 hex digits (96 bits).
        """
        blob = json.dumps(
            {
                "physics": self.physics(),
                "data": dict(sorted((data_checksums or {}).items())),
                "engine_version": __version__,
            },
            sort_keys=True,
            separators=(",", ":"),
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    @staticmethod
    def round_nm(x: float) -> float:
        """A wavelength at the key's physical tolerance (9 significant digits)."""
        return _round_sig(float(x))

    def order_key(self, min_nm: float, max_nm: float, data_checksums: Mapping[str, str] | None = None) -> str:
        """Content address of one order's result: exactly what determines it.

        The physics without the coverage (:data:`COVERAGE_FIELDS`: the range and the
        number of orders elsewhere do not change an order) and with the post-processing
        fields at their defaults (:data:`POSTPROCESS_FIELDS`: an order stores what all their
        values read), the order's own edges, the data checksums and the engine version.
        Two configurations that share an order (same edges, same physics) share its result.
        """
        return self._digest({"order_nm": [self.round_nm(min_nm), self.round_nm(max_nm)]}, data_checksums)

    def nights_key(self, data_checksums: Mapping[str, str] | None = None) -> str:
        """Content address of the nights (conditions) every order of this physics shares."""
        return self._digest({"nights": True}, data_checksums)

    def _digest(self, part: Mapping[str, object], data_checksums: Mapping[str, str] | None) -> str:
        physics = {k: v for k, v in self.physics().items() if k not in COVERAGE_FIELDS}
        physics.update(POSTPROCESS_FIELDS)  # read at budget time: never part of an order
        blob = json.dumps(
            {"physics": physics, **part, "data": dict(sorted((data_checksums or {}).items())),
             "engine_version": __version__},
            sort_keys=True, separators=(",", ":"),
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    @classmethod
    def from_physics(cls, physics: Mapping[str, object]) -> SimulationConfig:
        """The configuration that :meth:`physics` describes (e.g. read back from JSON).

        Lists become tuples again; names that are not fields are ignored, missing ones
        take the defaults; the values are validated as in the constructor.

        Raises
        ------
        ConfigError
            For an invalid value.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in physics.items() if k in names}
        # JSON values (Any) as physics() wrote them, under field names; __post_init__ validates them
        return cls(**cast(ConfigFields, kw))

    def replace(self, **changes: Unpack[ConfigFields]) -> SimulationConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)
