"""Request and response models of ``POST /v1/budgets``."""

from __future__ import annotations

import datetime
import itertools
from typing import Annotated, Any, Literal, Self

from pydantic import (
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from api_schemas._base import Method, RangePresetId, SiteId, StarId, StarSource, StrictModel
from api_schemas.analysis import UncertaintyOut, UncertaintyRequest
from api_schemas.presets import CustomSite, site_field_errors
from api_schemas.trade import ExposureSpec

__all__ = [
    "UNION_TAGS",
    "BudgetRequest",
    "BudgetResponse",
    "Coverage",
    "MethodBudgetOut",
    "NightsModel",
    "PrecisionOut",
    "Provenance",
    "RangeBudgetOut",
    "RangeSpec",
    "StarParameters",
    "StarSpec",
    "StarUpload",
    "TargetSpec",
]

#: bounds of the schema, equal to the service's default limits (``service.config.Limits``);
#: a deployment may configure tighter ones
MAX_NIGHTS = 1000
MAX_ORDERS = 500
MAX_RANGES = 64
MIN_NM = 300.0
MAX_NM = 5000.0
#: the lowest SNR per pixel anywhere (budgets, sweeps, query parameters): the photon-limited
#: precision scales as 1/SNR, so a tinier one overflows to inf (a bound below 1 is no real exposure)
MIN_SNR = 0.1


class RangeSpec(StrictModel):
    """One wavelength range of the budget: a preset (instrument or band) or explicit edges.

    Give either ``preset`` or both ``min_nm`` and ``max_nm`` (vacuum nm); ``name``
    labels the row (defaults to the preset id or ``"<min>-<max>"``).
    """

    model_config = ConfigDict(
        json_schema_extra={
            # "a preset, or both edges, not both" in the schema itself (the validator below
            # enforces it, and min_nm < max_nm, which JSON Schema cannot express)
            "oneOf": [
                {
                    "required": ["preset"],
                    "properties": {
                        "preset": {"not": {"type": "null"}},
                        "min_nm": {"type": "null"},
                        "max_nm": {"type": "null"},
                    },
                },
                {
                    "required": ["min_nm", "max_nm"],
                    "properties": {
                        "preset": {"type": "null"},
                        "min_nm": {"type": "number"},
                        "max_nm": {"type": "number"},
                    },
                },
            ],
            "examples": [
                {"preset": "NEID"},
                {"preset": "J"},
                {"min_nm": 1100.0, "max_nm": 1300.0, "name": "my_arm"},
            ]
        }
    )

    preset: RangePresetId | None = Field(
        default=None, description="instrument or band preset id (GET /v1/instruments, /v1/bands)"
    )
    min_nm: float | None = Field(
        strict=True, default=None, ge=MIN_NM, le=MAX_NM, description="lower edge, vacuum nm"
    )
    max_nm: float | None = Field(
        strict=True, default=None, ge=MIN_NM, le=MAX_NM, description="upper edge, vacuum nm"
    )
    name: str | None = Field(
        default=None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.+\-]+$", description="row label"
    )

    @model_validator(mode="after")
    def _one_kind(self) -> Self:
        if self.preset is not None:
            if self.min_nm is not None or self.max_nm is not None:
                raise ValueError("give either preset or min_nm/max_nm, not both")
            return self
        if self.min_nm is None or self.max_nm is None:
            raise ValueError("give a preset, or both min_nm and max_nm")
        if not self.min_nm < self.max_nm:
            raise ValueError(f"min_nm ({self.min_nm}) must be smaller than max_nm ({self.max_nm})")
        return self

    @property
    def spec(self) -> str:
        """The engine's range spec string: the preset id or ``"min-max"``."""
        if self.preset is not None:
            return str(self.preset.value)
        return f"{self.min_nm:g}-{self.max_nm:g}"

    @property
    def label(self) -> str:
        return self.name or self.spec


class TargetSpec(StrictModel):
    """A real target (ICRS): observed each night at its best hour of astronomical night."""

    ra_deg: float = Field(strict=True, ge=0.0, lt=360.0, description="right ascension (ICRS), deg")
    dec_deg: float = Field(strict=True, ge=-90.0, le=90.0, description="declination (ICRS), deg")


class NightsModel(StrictModel):
    """How the year of nights is drawn (docs/study.md, "Nights"; docs/api.md, "A real target").

    Without ``target`` the analytic model: airmass near transit with a seasonal drift and
    jitter, BC a sine of amplitude ``bc_amplitude_km_s``.  With ``target`` each night the
    target is observed at its highest altitude while the Sun is below -18 deg (astropy),
    at airmass at most ``max_airmass``, with its real barycentric correction; the nights
    it cannot be observed are skipped (``nights_skipped`` in the response).  ``start`` moves
    the campaign's first night (only the month and day count); with a target and no
    ``start`` the nights are placed in the target's season (``nights_start`` in the response).
    """

    n_nights: int = Field(
        strict=True, default=365, ge=3, le=MAX_NIGHTS, description="number of nightly observations"
    )
    bc_amplitude_km_s: float = Field(
        strict=True,
        default=10.7,
        ge=0.0,
        le=35.0,
        description="barycentric-correction amplitude A of BC(d) = A sin(2 pi d / 365.25 - pi/2); "
        "10.7 km/s is the studies' fiducial, 30 km/s their printed equation",
    )
    seed: int | None = Field(
        strict=True,
        default=None,
        ge=0,
        le=2**63 - 1,
        description="seed of the airmass/PWV draws (engine default when omitted)",
    )
    target: TargetSpec | None = Field(
        default=None,
        description="a real target: each night at its best dark hour (Sun below -18 deg), airmass "
        "<= max_airmass, real BC (astropy); nights it cannot be observed are skipped; 422 naming "
        "nights.target when it never rises above max_airmass at the site",
    )
    max_airmass: float = Field(
        strict=True, default=2.0, gt=1.0, le=5.0,
        description="highest airmass observed (the analytic model clips its hour angle there)",
    )
    start: str | None = Field(
        default=None, pattern=r"^\d{4}-\d{2}-\d{2}$",
        description="the campaign's first night, an ISO date YYYY-MM-DD: only its month and day are used "
        "(the nights follow one non-leap calendar year, continuing into the next); omitted: 1 January, "
        "or with a target the start that places the nights in its season (the response's nights_start); "
        "422 naming nights.start when the target is observable on fewer than 3 of the nights",
        json_schema_extra={"format": "date"}, examples=["2023-07-23"],
    )

    @field_validator("start")
    @classmethod
    def _calendar_day(cls, start: str | None) -> str | None:
        if start is None:
            return None
        try:
            day = datetime.date.fromisoformat(start)
        except ValueError as exc:
            raise ValueError(f"{start!r} is not a calendar date (YYYY-MM-DD): {exc}") from None
        if (day.month, day.day) == (2, 29):
            raise ValueError("the nights follow a non-leap calendar, which has no 29 February; give "
                             "02-28 or 03-01")
        return start

    @property
    def start_day(self) -> int | None:
        """``start`` as a day of the year (0 = 1 January, non-leap calendar), or None."""
        if self.start is None:
            return None
        d = datetime.date.fromisoformat(self.start)
        return datetime.date(2023, d.month, d.day).timetuple().tm_yday - 1


class Coverage(StrictModel):
    """The simulated wavelength coverage, cut into orders of constant d(lambda)/lambda."""

    min_nm: float = Field(
        strict=True, default=350.0, ge=MIN_NM, le=MAX_NM, description="lower edge, vacuum nm"
    )
    max_nm: float = Field(
        strict=True, default=2500.0, ge=MIN_NM, le=MAX_NM, description="upper edge, vacuum nm"
    )
    n_orders: int = Field(strict=True, default=230, ge=1, le=MAX_ORDERS, description="number of orders")
    order_edges_nm: list[Annotated[float, Field(strict=True)]] | None = Field(
        default=None, min_length=2, max_length=MAX_ORDERS + 1,
        description="custom order table: increasing edges (vacuum nm); sets min_nm, max_nm and n_orders",
    )

    @model_validator(mode="before")
    @classmethod
    def _from_edges(cls, data: Any) -> Any:
        e = data.get("order_edges_nm") if isinstance(data, dict) else None
        if isinstance(e, list) and len(e) >= 2:  # anything else is left to the field's own validation
            data = {"min_nm": e[0], "max_nm": e[-1], "n_orders": len(e) - 1, **data}
        return data

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        e = self.order_edges_nm
        if e is not None:
            if any(b <= a for a, b in itertools.pairwise(e)):
                raise ValueError("order_edges_nm must increase")
            if (e[0], e[-1], len(e) - 1) != (self.min_nm, self.max_nm, self.n_orders):
                raise ValueError("order_edges_nm must run from min_nm to max_nm with n_orders + 1 edges")
        if not self.min_nm < self.max_nm:
            raise ValueError(f"min_nm ({self.min_nm}) must be smaller than max_nm ({self.max_nm})")
        return self


class StarParameters(StrictModel):
    """A star given by its physics, synthesised on first use (SME + MARCS, docs/stars.md).

    The valid ranges (the pinned MARCS grid's dwarf models) are checked by the service:
    a value outside is a 422 naming ``star.teff_k``, ``star.logg``, ``star.m_h`` or
    ``star.vsini_km_s`` with the range.  The parameters of a preset give that preset.
    """

    teff_k: float = Field(description="effective temperature, K")
    logg: float = Field(description="log10 surface gravity, cgs")
    m_h: float = Field(description="metallicity [M/H], dex")
    vsini_km_s: float = Field(default=2.0, description="projected rotation velocity, km/s (applied after "
                              "synthesis: another value costs no synthesis)")
    name: str | None = Field(default=None, min_length=1, max_length=64,
                             description="a label for the star (not part of the simulation key)")


class StarUpload(StrictModel):
    """A spectrum uploaded with ``POST /v1/stars``, by the id it answered (docs/stars.md).

    Used as given unless ``vsini_km_s`` > 0 (then the presets' rotation kernel, limb
    darkening 0.6).  An unknown id, a spectrum not covering the budget's coverage (plus
    the velocity margin and v sin i) or sampled coarser than two samples per resolution
    element at ``resolving_power`` is a 422 naming ``star.upload``.  An ``exposure`` needs
    ``teff_k`` (the upload is continuum-normalised: its flux says nothing of the SED), a
    422 naming ``star.teff_k`` without it.
    """

    upload: str = Field(pattern=r"^upload-[0-9a-f]{12}$", description="the id POST /v1/stars answered "
                        "(upload-<12 hex digits>)", examples=["upload-3f1c0a9b2e7d"])
    vsini_km_s: float = Field(default=0.0, ge=0.0, le=60.0, description="rotation applied to the uploaded "
                              "spectrum, km/s (Gray 2005 kernel, limb darkening 0.6); 0: used as given")
    teff_k: float | None = Field(default=None, ge=2000.0, le=50000.0, description="effective temperature, "
                                 "K, of the blackbody that shapes the star's SED in an exposure's photon "
                                 "counts (from the magnitude's band to each order); needed with exposure, "
                                 "not used otherwise", examples=[3500.0])


def _star_kind(value: Any) -> str:
    if isinstance(value, StarUpload) or (isinstance(value, dict) and "upload" in value):
        return "star-upload"
    return "star-parameters" if isinstance(value, dict | StarParameters) else "star-id"


#: a preset id, a star by parameters or an uploaded spectrum; the one member a value can be is
#: the only one tried
StarSpec = Annotated[
    Annotated[StarId, Tag("star-id")] | Annotated[StarParameters, Tag("star-parameters")]
    | Annotated[StarUpload, Tag("star-upload")],
    Discriminator(_star_kind),
]
#: the tags the star union adds to an error's location (left out of the field names of a 422)
UNION_TAGS = frozenset({"star-id", "star-parameters", "star-upload"})


class BudgetRequest(StrictModel):
    """A telluric RV error budget: one simulated year, reduced over wavelength ranges.

    SNR values are **per detector pixel** (continuum); per resolution element is
    ``sqrt(sampling_px_per_resel)`` times larger.
    """

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "star": "M2V",
                    "site": "kitt_peak",
                    "mismatch_site": "maunakea",
                    "resolving_power": 120000,
                    "ranges": [{"preset": "NEID"}, {"preset": "J"}],
                },
                {
                    "star": "G2V",
                    "nights": {"n_nights": 100, "bc_amplitude_km_s": 30.0},
                    "coverage": {"min_nm": 1000, "max_nm": 1400, "n_orders": 20},
                    "ranges": [{"min_nm": 1100, "max_nm": 1300}],
                    "methods": ["ccf_division", "forward_model"],
                },
            ]
        }
    )

    @model_validator(mode="wrap")
    @classmethod
    def _site_locations(cls, data: Any, handler: Any) -> Any:
        """Errors of a custom site name its field (``site.latitude_deg``), not pydantic's union member."""
        try:
            return handler(data)
        except ValidationError as exc:
            raise site_field_errors(exc, data, ("site", "mismatch_site")) from None

    star: StarSpec = Field(
        default=StarId.M2V,
        description="a stellar preset id (GET /v1/stars), or {teff_k, logg, m_h, vsini_km_s?, name?}: a star "
        "by its parameters, synthesised on first use over the segments the request needs, or "
        "{upload: id}: a spectrum uploaded with POST /v1/stars",
    )
    star_source: StarSource = Field(
        default=StarSource.synthesis,
        description="the star's spectrum: 'synthesis' (the built SME presets) or 'phoenix' (PHOENIX-ACES "
        "HiRes at the preset's Teff, log g, [M/H], fetched once by the server; 503 naming star_source "
        "when the PHOENIX server cannot be reached)",
    )
    site: SiteId | CustomSite = Field(
        default=SiteId.kitt_peak,
        description="true atmosphere's site: an id of GET /v1/sites or a custom site "
        "{latitude_deg, longitude_deg, altitude_m, pwv_median_mm: [12], profile}",
    )
    mismatch_site: SiteId | CustomSite = Field(
        default=SiteId.maunakea,
        description="site of the mismatched ('K-profile') telluric templates (as site)",
    )
    mismatch_pwv: Literal["auto", "same_night", "own"] = Field(
        default="auto",
        description="PWV of the mismatched templates each night: 'same_night' (the true night's), 'own' "
        "(drawn from the mismatched site's own climatology), 'auto' (same_night for maunakea, else own)",
    )
    resolving_power: float = Field(
        strict=True,
        default=120_000.0,
        ge=1_000.0,
        le=300_000.0,
        description="R = lambda / FWHM of the Gaussian LSF",
    )
    sampling_px_per_resel: float = Field(
        strict=True, default=3.0, ge=1.0, le=10.0, description="detector pixels per resolution element (FWHM)"
    )
    nights: NightsModel = Field(default_factory=NightsModel)
    coverage: Coverage = Field(default_factory=Coverage)
    snr_photon: float = Field(
        strict=True,
        default=100.0,
        ge=MIN_SNR,
        le=1e6,
        description="SNR per pixel of the reported photon-limited precision",
    )
    snr_weights: float = Field(
        strict=True,
        default=400.0,
        ge=MIN_SNR,
        le=1e6,
        description="SNR per pixel of the photon term in the order weights",
    )
    methods: list[Method] | None = Field(
        default=None, min_length=1, max_length=len(Method), description="methods to run (all when omitted)",
        json_schema_extra={"uniqueItems": True},  # the rule of _unique_methods, stated in the schema
    )
    fit_microtellurics: bool = Field(
        strict=True, default=False, description="fit species shallower than microtelluric_depth too"
    )
    microtelluric_depth: float = Field(
        strict=True, default=0.01, gt=0.0, le=0.5, description="depth below which a species is micro-telluric"
    )
    injected_rv_m_s: float = Field(
        strict=True, default=0.0, gt=-1e5, lt=1e5, description="injected stellar RV, m/s"
    )
    uncertainty: UncertaintyRequest | None = Field(
        default=None,
        description="opt-in: 68 % and 95 % block-bootstrap intervals of every RMS (rms_ci68_m_s, "
        "rms_ci95_m_s); not part of the simulation key",
    )
    exposure: ExposureSpec | None = Field(
        default=None, description="ETC exposure: the photon limit uses the per-order SNR it implies"
    )
    target_precision_m_s: float | None = Field(
        default=None, strict=True, gt=0.0, le=1e4,
        description="the inverse ETC question: per range and method, the SNR (and, with exposure, the "
        "exposure time) at which photon (+) telluric in quadrature reaches this RV precision, m/s",
    )
    instrument: str | None = Field(
        default=None, min_length=1, max_length=48, pattern=r"^[A-Za-z0-9_.\-]+$",
        description="instrument arm id (GET /v1/instruments): sets R, sampling and coverage",
    )
    ranges: list[RangeSpec] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_RANGES,
        description="wavelength ranges to report (default: every instrument and band preset inside "
        "the coverage, else the whole coverage)",
    )

    @field_validator("methods")
    @classmethod
    def _unique_methods(cls, methods: list[Method] | None) -> list[Method] | None:
        if methods is not None and len(set(methods)) != len(methods):
            raise ValueError("methods must not repeat")
        return methods

    @field_validator("ranges")
    @classmethod
    def _ranges_inside_coverage(cls, ranges: list[RangeSpec] | None, info: ValidationInfo) -> Any:
        coverage = info.data.get("coverage")
        if ranges is None or coverage is None:
            return ranges
        lo, hi = coverage.min_nm, coverage.max_nm
        for i, r in enumerate(ranges):
            if r.min_nm is not None and r.max_nm is not None and (r.min_nm < lo or r.max_nm > hi):
                raise ValueError(
                    f"ranges[{i}] ({r.min_nm:g}-{r.max_nm:g} nm) lies outside the simulated coverage "
                    f"{lo:g}-{hi:g} nm"
                )
        labels = [r.label for r in ranges]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            raise ValueError(f"range names must be unique; repeated: {dup} (set name)")
        return ranges

    def method_ids(self) -> tuple[str, ...]:
        """Requested methods in canonical order."""
        chosen = set(self.methods) if self.methods is not None else set(Method)
        return tuple(m.value for m in Method if m in chosen)


class PrecisionOut(StrictModel):
    """Where one method's budget over a range reaches ``target_precision_m_s`` (docs/trade_studies.md).

    ``sigma^2 = sigma_ph(t)^2 + sigma_tel^2``: the telluric term is the simulation's RMS (noiseless
    nights, independent of the SNR); the photon term is the range's photon limit, ``sigma_1 / SNR``.
    """

    target_m_s: float = Field(description="the requested precision, m/s")
    reachable: bool = Field(description="false when the telluric term alone exceeds the target")
    telluric_m_s: float | None = Field(description="the method's telluric RMS over the range, m/s")
    photon_m_s: float | None = Field(description="the photon term that reaches the target, m/s")
    snr: float | None = Field(
        description="SNR per pixel, the same in every order, at which the photon term is photon_m_s"
    )
    exposure_s: float | None = Field(
        default=None, description="with exposure: the integration time at which the ETC's per-order "
        "SNRs give photon_m_s (read noise and dark included), s",
    )
    telluric_floor_m_s: float | None = Field(
        default=None, description="when not reachable: the telluric floor, the best precision any "
        "exposure reaches, m/s",
    )
    note: str | None = Field(default=None, description="why the target is not reachable")


class MethodBudgetOut(StrictModel):
    """One method's budget over a range; ``null`` where the value is not finite."""

    rms_m_s: float | None = Field(description="RMS over nights of the range's weighted nightly RV, m/s")
    p95_range_m_s: float | None = Field(description="95th-percentile range of the nightly values, m/s")
    rms_ci68_m_s: list[float | None] | None = Field(
        default=None, exclude_if=lambda v: v is None, min_length=2, max_length=2,
        description="68 % interval of rms_m_s (only with the request's uncertainty)",
    )
    rms_ci95_m_s: list[float | None] | None = Field(
        default=None, exclude_if=lambda v: v is None, min_length=2, max_length=2,
        description="95 % interval of rms_m_s (only with the request's uncertainty)",
    )
    rms_block_length_nights: int | None = Field(
        default=None, exclude_if=lambda v: v is None, description="bootstrap block length used"
    )
    for_target: PrecisionOut | None = Field(
        default=None, exclude_if=lambda v: v is None,
        description="only with the request's target_precision_m_s: what reaches it",
    )


class RangeBudgetOut(StrictModel):
    name: str
    min_nm: float
    max_nm: float
    n_orders: int = Field(description="orders inside the range")
    photon_limited_m_s: float | None = Field(description="photon-limited precision at snr_photon, m/s")
    methods: dict[str, MethodBudgetOut]


class Provenance(StrictModel):
    model_config = ConfigDict(extra="allow")

    engine_version: str
    data: dict[str, Any] = Field(default_factory=dict, description="checksums of the data products used")


class BudgetResponse(StrictModel):
    """The budget object (docs/contract.md); also what ``telluric-rv simulate --json`` prints."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "simulation_id": "3c9f0a6d2b1e4f5a6b7c8d9e",
                    "provenance": {"engine_version": "0.2.4", "data": {"stars/M2V": "9f2c..."}},
                    "ranges": [
                        {
                            "name": "J",
                            "min_nm": 1100.0,
                            "max_nm": 1300.0,
                            "n_orders": 12,
                            "photon_limited_m_s": 1.9,
                            "methods": {
                                "ccf_division": {"rms_m_s": 0.41, "p95_range_m_s": 1.6},
                                "forward_model": {"rms_m_s": 0.0002, "p95_range_m_s": 0.0008},
                            },
                        }
                    ],
                    "warnings": [],
                }
            ]
        }
    )

    simulation_id: str
    provenance: Provenance
    ranges: list[RangeBudgetOut]
    warnings: list[str] = Field(default_factory=list)
    uncertainty: UncertaintyOut | None = Field(
        default=None, exclude_if=lambda v: v is None, description="present when the request asked for it"
    )
    nights_skipped: int | None = Field(
        default=None, exclude_if=lambda v: v is None,
        description="with nights.target: the nights of n_nights the target could not be observed",
    )
    nights_start: str | None = Field(
        default=None, exclude_if=lambda v: v is None,
        description="with nights.target, or a nights.start other than 1 January: the first night's date "
        "in the nights' calendar "
        "(2023-MM-DD), the season's start when nights.start was omitted; give it as nights.start to "
        "get the same simulation",
    )
