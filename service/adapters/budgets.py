"""Adapter between the API models and the engine (shared by the HTTP routes and the CLI).

``validate -> adapt -> engine -> adapt``: :func:`plan_budget` turns a
:class:`~api_schemas.BudgetRequest` into an engine ``SimulationConfig`` and the list of
wavelength ranges (checking what needs the engine's presets or the service limits);
:func:`budget_response` turns a ``SimulationResult`` back into the budget object that
``POST /v1/budgets`` answers and ``telluric-rv simulate --json`` prints.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from api_schemas import (
    BudgetRequest,
    BudgetResponse,
    MethodBudgetOut,
    Provenance,
    RangeBudgetOut,
    SimulationOut,
    StarUpload,
)
from api_schemas._base import SiteId
from api_schemas.presets import CustomSite
from engine import __version__ as ENGINE_VERSION
from engine.atmosphere.sites import custom_site
from engine.data.layout import DataDir
from engine.sim import SimulationConfig, SimulationResult
from engine.sim.budgets import finite_or_none
from engine.sim.setup.nights import MIN_OBSERVED_NIGHTS, NotObservable, calendar_date
from engine.sim.setup.orders import RangeHoldsNoOrder, orders_needed
from engine.sim.setup.ranges import WavelengthRange
from engine.stars.presets import StarParameterError, star_id
from engine.stars.uploads import upload_star_id
from service.adapters.plan import BudgetPlan, InvalidRequest
from service.adapters.precision import attach_precision, exposure_teff_k
from service.config import Limits

__all__ = [
    "ENGINE_FIELD", "budget_response", "check_upload_star", "config_document", "exposure_snr",
    "nightly_series", "nights_skipped", "nights_start", "order_extras", "plan_budget", "provenance_of",
    "query_range", "simulation_summary", "star_of_request", "with_instrument",
]


def _check_limit(field: str, name: str, value: float, limit: float) -> None:
    if value > limit:
        raise InvalidRequest(
            field,
            f"{value:g} exceeds the service limit {name} = {limit:g}",
            limit={"name": name, "value": value, "limit": limit},
        )


#: engine SimulationConfig field -> request field path
ENGINE_FIELD = {
    "n_nights": "nights.n_nights",
    "bc_amplitude_km_s": "nights.bc_amplitude_km_s",
    "seed": "nights.seed",
    "min_nm": "coverage.min_nm",
    "max_nm": "coverage.max_nm",
    "n_orders": "coverage.n_orders",
    "order_edges_nm": "coverage.order_edges_nm",
    "target_ra_deg": "nights.target",
    "target_dec_deg": "nights.target",
    "max_airmass": "nights.max_airmass",
    "first_night_day": "nights.start",
}


def star_of_request(star: Any, field: str = "star") -> str:
    """The engine star id of a request's ``star``: a preset id, the canonical id of
    ``{teff_k, logg, m_h, vsini_km_s}`` (the preset's when they are a preset's parameters),
    or an upload's id (``{upload: id}``).

    Raises
    ------
    InvalidRequest
        Naming ``star.teff_k`` (``star.logg``, ``star.m_h``, ``star.vsini_km_s``) with
        the valid range when a parameter lies outside what the synthesis chain computes.
    """
    if isinstance(star, str):  # a StarId (StrEnum) or a plain id
        return str(getattr(star, "value", star))
    if isinstance(star, StarUpload):  # checked against the stored uploads by check_upload_star
        return upload_star_id(star.upload, float(star.vsini_km_s))
    try:
        return star_id(float(star.teff_k), float(star.logg), float(star.m_h), float(star.vsini_km_s))
    except StarParameterError as exc:
        raise InvalidRequest(f"{field}.{exc.field}", str(exc)) from exc


def _site_id(site: SiteId | CustomSite) -> str:
    """The engine's id of a site: a table id, or ``custom:{...}`` for a custom site."""
    if isinstance(site, CustomSite):
        return custom_site(site.latitude_deg, site.longitude_deg, site.altitude_m, site.pwv_median_mm,
                           site.profile).id
    return site.value


def _config(request: BudgetRequest) -> SimulationConfig:
    from engine.sim.config import ConfigError, SimulationConfig

    kwargs: dict[str, Any] = dict(
        star=star_of_request(request.star),
        star_source=request.star_source.value,
        site=_site_id(request.site),
        mismatch_site=_site_id(request.mismatch_site),
        mismatch_pwv=request.mismatch_pwv,
        resolving_power=float(request.resolving_power),
        sampling_px_per_resel=float(request.sampling_px_per_resel),
        n_nights=int(request.nights.n_nights),
        bc_amplitude_km_s=float(request.nights.bc_amplitude_km_s),
        min_nm=float(request.coverage.min_nm),
        max_nm=float(request.coverage.max_nm),
        n_orders=int(request.coverage.n_orders),
        order_edges_nm=tuple(request.coverage.order_edges_nm) if request.coverage.order_edges_nm else None,
        methods=request.method_ids(),
        fit_microtellurics=bool(request.fit_microtellurics),
        microtelluric_depth=float(request.microtelluric_depth),
        injected_rv_m_s=float(request.injected_rv_m_s),
    )
    if request.nights.seed is not None:
        kwargs["seed"] = int(request.nights.seed)
    kwargs.update(_target_fields(request))
    try:
        config = SimulationConfig(**kwargs)
        if config.airmass_model == "astropy_night":
            config = _target_nights(config, request.nights.start is not None)
        return config
    except ConfigError as exc:  # the engine's cross-field checks (e.g. order width) name the parameter
        raise InvalidRequest(ENGINE_FIELD.get(exc.field, exc.field), str(exc)) from exc


def _target_nights(config: SimulationConfig, start_given: bool) -> SimulationConfig:
    """A target's nights, checked at plan time: it rises, and enough of its nights can be observed.

    Without ``nights.start`` the campaign is placed in the target's season
    (:func:`engine.sim.setup.nights.target_season`), a concrete day in the configuration, so
    the key is deterministic.  The season, the nights' observability and the simulation's own
    geometry share one cache per site position, target and nights (seconds once, then
    microseconds).

    Raises
    ------
    InvalidRequest
        Naming ``nights.target`` when the target never rises above ``max_airmass``, or when no
        window of ``n_nights`` holds 3 observable nights; naming ``nights.start`` when the given
        start's nights hold fewer than 3 (the detail gives the count and the season's start).
    """
    from engine.atmosphere.sites import get_site
    from engine.sim.setup.nights import check_observable, check_target_rises, target_season

    site = get_site(config.site)
    pos = (site.latitude_deg, site.longitude_deg, site.altitude_m)
    try:
        check_target_rises(config, site.latitude_deg)
    except ValueError as exc:
        raise InvalidRequest("nights.target", str(exc)) from exc
    if not start_given:
        season = target_season(*pos, config.target_ra_deg, config.target_dec_deg, config.max_airmass,
                               config.n_nights)
        config = config.replace(first_night_day=season.first_night_day)
    try:
        check_observable(config, *pos)
    except NotObservable as exc:
        raise _not_observable(exc, start_given) from exc
    return config


def _not_observable(exc: NotObservable, start_given: bool) -> InvalidRequest:
    """The 422 of a target observable on too few nights: the start's fault when the season has enough."""
    season, n = exc.season, exc.n_nights
    best = calendar_date(season.first_night_day)
    what = (f"the target is observable (airmass <= {exc.max_airmass:g} in astronomical night) on "
            f"{exc.n_observable} of the {n} nights from {calendar_date(exc.first_night_day)}")
    if start_given and season.n_observable >= MIN_OBSERVED_NIGHTS:
        return InvalidRequest("nights.start", f"{what}; the target's season starts the {n} nights on {best} "
                              f"({season.n_observable} observable): give nights.start \"{best}\", leave "
                              "nights.start out to have the season chosen, or simulate more nights")
    return InvalidRequest(
        "nights.target", f"{what}; no {n}-night window of the year holds {MIN_OBSERVED_NIGHTS} (the season's "
        f"best, from {best}, holds {season.n_observable}; the whole year {season.observable_days_of_year}): "
        "choose a target that culminates higher at night, raise nights.max_airmass or simulate more nights")


def _target_fields(request: BudgetRequest) -> dict[str, Any]:
    """The nights model's engine fields: the analytic default's as they always were, or the target's.

    ``max_airmass`` at its default 2.0 is the engine's default, so requests without it keep
    their keys.  A target replaces the BC sine by the real correction: giving both is an error.
    """
    nights = request.nights
    out: dict[str, Any] = {"max_airmass": float(nights.max_airmass)}
    if nights.start_day is not None:  # else 1 January, or a target's season (_target_nights)
        out["first_night_day"] = nights.start_day
    if nights.target is None:
        return out
    # by value, not by which fields were given: a stored request (every field written out) plans again
    if nights.bc_amplitude_km_s != type(nights).model_fields["bc_amplitude_km_s"].default:
        raise InvalidRequest("nights.bc_amplitude_km_s", "a target's barycentric correction is computed "
                             "(astropy); drop bc_amplitude_km_s or the target")
    out.update(airmass_model="astropy_night", target_ra_deg=float(nights.target.ra_deg),
               target_dec_deg=float(nights.target.dec_deg))
    return out


def _ranges(request: BudgetRequest) -> tuple[WavelengthRange, ...]:
    from engine.sim.setup.ranges import BANDS, INSTRUMENTS, WavelengthRange, resolve_range

    lo, hi = request.coverage.min_nm, request.coverage.max_nm
    if request.ranges is None:
        inside = [r for r in (*INSTRUMENTS.values(), *BANDS.values()) if r.min_nm >= lo and r.max_nm <= hi]
        return tuple(inside) or (WavelengthRange(id=f"{lo:g}-{hi:g}", min_nm=lo, max_nm=hi, kind="custom"),)
    out = []
    for i, spec in enumerate(request.ranges):
        if spec.preset is not None:
            wr = resolve_range(spec.spec)
            field = f"ranges.{i}.preset"
        else:
            assert spec.min_nm is not None and spec.max_nm is not None
            wr = WavelengthRange(
                id=spec.spec, min_nm=float(spec.min_nm), max_nm=float(spec.max_nm), kind="custom"
            )
            field = f"ranges.{i}"
        if wr.min_nm < lo or wr.max_nm > hi:
            raise InvalidRequest(
                field,
                f"{wr.id} ({wr.min_nm:g}-{wr.max_nm:g} nm) lies outside the simulated "
                f"coverage {lo:g}-{hi:g} nm; widen coverage or drop the range",
            )
        if spec.name:
            wr = dataclasses.replace(wr, id=spec.name)
        out.append(wr)
    return tuple(out)


def with_instrument(request: BudgetRequest) -> BudgetRequest:
    """The request with its instrument arm's R, sampling, coverage (and site) filled in.

    The arm is a built-in (``engine.sim.setup.instruments.ARMS``) or a stored user arm
    (:mod:`service.instruments`).  Giving ``instrument`` together with ``resolving_power``,
    ``sampling_px_per_resel`` or ``coverage`` is ambiguous and rejected.  Without
    ``ranges``, the budget reports the arm's whole range.
    """
    from service.instruments import lookup

    assert request.instrument is not None
    arm = lookup(request.instrument)
    if arm is None:
        raise InvalidRequest(
            "instrument", f"unknown instrument {request.instrument!r}; list them with GET /v1/instruments "
            "or POST /v1/instruments your own"
        )
    clash = sorted({"resolving_power", "sampling_px_per_resel", "coverage"} & request.model_fields_set)
    if clash:
        raise InvalidRequest(
            clash[0], f"the instrument {arm.id} sets {clash[0]}; give either instrument or {', '.join(clash)}"
        )
    body = request.model_dump(mode="json", exclude_unset=True)
    body.update(
        resolving_power=arm.resolving_power,
        sampling_px_per_resel=arm.sampling_px_per_resel,
        coverage={"min_nm": arm.min_nm, "max_nm": arm.max_nm, "n_orders": arm.orders,
                  **({"order_edges_nm": list(arm.order_edges_nm)} if arm.order_edges_nm else {})},
    )
    if arm.site is not None and "site" not in request.model_fields_set:
        body["site"] = arm.site
    if request.ranges is None:
        body["ranges"] = [{"min_nm": arm.min_nm, "max_nm": arm.max_nm, "name": arm.id}]
    try:
        return BudgetRequest.model_validate(body)
    except ValueError as exc:
        raise InvalidRequest("instrument", f"instrument {arm.id}: {exc}") from exc


def exposure_snr(result: SimulationResult, plan: BudgetPlan) -> NDArray[np.float64] | None:
    """SNR per pixel of each order under the request's exposure (``engine.trade.exposure``), or None.

    The star's spectral shape is a blackbody of its Teff (:func:`~service.adapters.precision.exposure_teff_k`:
    the preset's, the parameters', or the ``teff_k`` given with an uploaded star).
    """
    spec = plan.request.exposure
    if spec is None:
        return None
    from engine.trade.exposure import Exposure, snr_per_order

    cfg = result.config
    return snr_per_order(Exposure(**spec.model_dump()), result.order_center_nm, cfg.resolving_power,
                         cfg.sampling_px_per_resel, exposure_teff_k(plan))


def _check_upload_request(request: BudgetRequest) -> None:
    """An uploaded star is its own spectrum: no other ``star_source``."""
    if not isinstance(request.star, StarUpload):
        return
    if request.star_source.value != "synthesis":
        raise InvalidRequest("star_source", "an uploaded star is its own spectrum; leave star_source at "
                             "'synthesis' (its default)")


def check_upload_star(plan: BudgetPlan, data: DataDir) -> None:
    """A 422 unless the plan's uploaded star (if any) can be used as the request asks.

    Naming ``star.upload`` unless it exists in ``data``, covers the range the simulation
    reads and is sampled finely enough for its R; naming ``star.teff_k`` when the request
    has an ``exposure`` but no ``teff_k``: the photon counts scale the magnitude from its
    band to each order by a blackbody of the star's Teff, and an upload is stored
    continuum-normalised, so its flux carries no SED (the message gives the Teff of the
    continuum fitted at upload, a guide when the uploaded fluxes kept their SED).
    """
    from engine.sim.inputs.stars import check_upload_config
    from engine.stars.uploads import UploadUseError, get_upload

    try:
        check_upload_config(plan.config, data)
    except UploadUseError as exc:
        raise InvalidRequest("star.upload", str(exc)) from exc
    star = plan.request.star
    if isinstance(star, StarUpload) and plan.request.exposure is not None and star.teff_k is None:
        fitted = get_upload(data, star.upload).continuum_teff_k
        raise InvalidRequest(
            "star.teff_k",
            "an exposure's photon counts carry the magnitude from its band to each order along a blackbody "
            "of the star's Teff, and an uploaded spectrum is continuum-normalised (its SED is gone): give "
            f"the star's effective temperature, {{\"upload\": \"{star.upload}\", \"teff_k\": ...}} (K); "
            f"the continuum fitted at upload is a {fitted:.0f} K blackbody, a guide only if the uploaded "
            "fluxes kept their SED; or drop exposure and give snr_photon",
        )


def plan_budget(request: BudgetRequest, limits: Limits | None = None) -> BudgetPlan:
    """Validate ``request`` against the engine and ``limits``; build the engine objects.

    Raises
    ------
    InvalidRequest
        Naming the field (and the limit, when one is exceeded).
    """
    limits = limits or Limits()
    if request.instrument is not None:
        request = with_instrument(request)
    n_nights, n_orders = request.nights.n_nights, request.coverage.n_orders
    _check_limit("nights.n_nights", "max_nights", n_nights, limits.max_nights)
    _check_limit("coverage.n_orders", "max_orders", n_orders, limits.max_orders)
    _check_limit("nights.n_nights", "max_night_orders", n_nights * n_orders, limits.max_night_orders)
    if request.ranges is not None:
        _check_limit("ranges", "max_ranges", len(request.ranges), limits.max_ranges)
    if request.coverage.min_nm < limits.min_nm:
        raise InvalidRequest(
            "coverage.min_nm",
            f"{request.coverage.min_nm:g} nm is below the data "
            f"products' coverage (limit min_nm = {limits.min_nm:g} nm)",
            limit={"name": "min_nm", "value": request.coverage.min_nm, "limit": limits.min_nm},
        )
    if request.coverage.max_nm > limits.max_nm:
        raise InvalidRequest(
            "coverage.max_nm",
            f"{request.coverage.max_nm:g} nm is above the data "
            f"products' coverage (limit max_nm = {limits.max_nm:g} nm)",
            limit={"name": "max_nm", "value": request.coverage.max_nm, "limit": limits.max_nm},
        )
    _check_upload_request(request)
    config = _config(request)
    ranges = _ranges(request)
    orders = _check_orders(request, config, ranges)
    return BudgetPlan(request=request, config=config, ranges=ranges, methods=request.method_ids(),
                      orders=orders)


def _check_orders(
    request: BudgetRequest, config: SimulationConfig, ranges: tuple[WavelengthRange, ...]
) -> tuple[int, ...] | None:
    """The orders the explicit ranges hold (``None``: every order); each must hold one.

    The engine's plan (:func:`engine.sim.setup.orders.orders_needed`), the same for the
    CLI, sweeps and the service: a budget computes only these orders (the per-order cache).
    """
    try:
        return orders_needed(config, ranges if request.ranges is not None else None)
    except RangeHoldsNoOrder as exc:
        raise InvalidRequest(f"ranges.{exc.index}", str(exc)) from None


def provenance_of(result: SimulationResult) -> Provenance:
    """The budget's provenance: engine version and data checksums (+ the engine's extras)."""
    prov = dict(result.provenance or {})
    data = prov.pop("data", None)
    if data is None:
        data = prov.pop("data_checksums", {})
    version = str(prov.pop("engine_version", ENGINE_VERSION))
    extras = {k: v for k, v in prov.items() if isinstance(k, str)}
    return Provenance(engine_version=version, data=dict(data or {}), **_jsonable(extras))


def _jsonable(obj: Any) -> Any:
    """Plain JSON values from engine provenance (numpy scalars, tuples, paths)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, float):
        return finite_or_none(obj)
    if hasattr(obj, "item"):
        return _jsonable(obj.item())
    return str(obj)


def budget_response(result: SimulationResult, plan: BudgetPlan) -> BudgetResponse:
    """Reduce ``result`` over the plan's ranges (``engine.sim.budget``) into the budget object."""
    from engine.sim import budget

    rows = budget(
        result,
        list(plan.ranges),
        snr_photon=plan.request.snr_photon,
        snr_weights=plan.request.snr_weights,
        methods=list(plan.methods),
        snr_per_order=exposure_snr(result, plan),
    )
    unc = plan.request.uncertainty
    cis = [{} for _ in rows] if unc is None else _intervals(result, plan, unc)
    ranges = [
        RangeBudgetOut(
            name=row.name,
            min_nm=float(row.min_nm),
            max_nm=float(row.max_nm),
            n_orders=int(row.n_orders),
            photon_limited_m_s=float(row.photon_limited_m_s),
            methods={
                m: MethodBudgetOut(rms_m_s=float(mb.rms_m_s), p95_range_m_s=float(mb.p95_range_m_s),
                                   **cis[i].get(m, {}))
                for m, mb in row.methods.items()
            },
        )
        for i, row in enumerate(rows)
    ]
    from engine.sim.budgets import dry_species_warnings

    if plan.request.target_precision_m_s is not None:
        ranges = attach_precision(result, plan, ranges)
    caveats = dry_species_warnings(result.config, list(plan.ranges), methods=list(plan.methods),
                                   data_checksums=(result.provenance or {}).get("data", {}))
    return BudgetResponse(
        simulation_id=str(result.key),
        provenance=provenance_of(result),
        ranges=ranges,
        warnings=[*(str(w) for w in result.warnings), *caveats],
        uncertainty=None if unc is None else _uncertainty_out(unc),
        nights_skipped=nights_skipped(result),
        nights_start=nights_start(result.config),
    )


def nights_skipped(result: SimulationResult) -> int | None:
    """With a real target: the calendar nights of ``n_nights`` the target could not be observed."""
    if result.config.airmass_model != "astropy_night":
        return None
    return int(result.config.n_nights - result.n_nights)


def nights_start(config: SimulationConfig) -> str | None:
    """With a real target or a start other than 1 January: the first night's ISO date (2023-MM-DD)."""
    if config.airmass_model != "astropy_night" and config.first_night_day == 0:
        return None
    return calendar_date(config.first_night_day)


def _intervals(result: Any, plan: BudgetPlan, unc: Any) -> list[dict[str, dict[str, Any]]]:
    """Per range and method, the budget's RMS intervals (``engine.analysis.budget_uncertainty``)."""
    from engine.analysis.uncertainty import budget_uncertainty

    per_range = budget_uncertainty(result, list(plan.ranges), snr_weights=plan.request.snr_weights,
                                   methods=list(plan.methods), n_resamples=unc.n_resamples,
                                   block_length=unc.block_length_nights, seed=unc.seed)
    return [{m: {"rms_ci68_m_s": [finite_or_none(x) for x in ci.ci68_m_s],
                 "rms_ci95_m_s": [finite_or_none(x) for x in ci.ci95_m_s],
                 "rms_block_length_nights": int(ci.block_length)} for m, ci in row.items()}
            for row in per_range]


def _uncertainty_out(unc: Any) -> Any:
    from api_schemas import UncertaintyOut

    return UncertaintyOut(
        method=unc.method, n_resamples=unc.n_resamples, seed=unc.seed,
        block_length_rule=(f"{unc.block_length_nights} nights" if unc.block_length_nights else
                           "Politis & White (2004) automatic, per series (rms_block_length_nights)"),
        intervals="percentile intervals (16-84 %, 2.5-97.5 %) of the RMS over circular moving-block "
                  "resamples of the time-ordered nightly RVs, about the year's mean (docs/analysis.md)",
    )


def config_document(config: SimulationConfig) -> dict[str, Any]:
    """The engine configuration as JSON (for ``GET /v1/simulations/{id}``)."""
    return _jsonable(dataclasses.asdict(config))


# ----------------------------------------------------------------------------- simulations


def simulation_summary(result: SimulationResult, figures: Sequence[str]) -> SimulationOut:
    """``GET /v1/simulations/{id}``: configuration, provenance, a whole-coverage budget, links."""
    from engine.sim import budget
    from engine.sim.setup.ranges import WavelengthRange

    cfg = result.config
    sid = str(result.key)
    whole = WavelengthRange(id="coverage", min_nm=float(cfg.min_nm), max_nm=float(cfg.max_nm), kind="custom")
    (row,) = budget(result, [whole])
    coverage = RangeBudgetOut(
        name=row.name,
        min_nm=row.min_nm,
        max_nm=row.max_nm,
        n_orders=row.n_orders,
        photon_limited_m_s=row.photon_limited_m_s,
        methods={
            m: MethodBudgetOut(rms_m_s=b.rms_m_s, p95_range_m_s=b.p95_range_m_s)
            for m, b in row.methods.items()
        },
    )
    base = f"/v1/simulations/{sid}"
    return SimulationOut(
        simulation_id=sid,
        config=config_document(cfg),
        provenance=provenance_of(result),
        n_orders=len(result.order_center_nm),
        n_nights=len(result.night_day),
        methods=list(result.rv_m_s),
        coverage=coverage,
        median_order_rms_m_s={m: float(np.nanmedian(result.rms_m_s(m))) for m in result.rv_m_s},
        figures=[f"{base}/figures/{n}.png" for n in figures],
        links={"orders": f"{base}/orders", "nights": f"{base}/nights", "budget_ecsv": f"{base}/budget.ecsv"},
        warnings=list(result.warnings),
        nights_skipped=nights_skipped(result),
        nights_start=nights_start(cfg),
    )


def order_extras(result: SimulationResult) -> dict[str, NDArray[np.float64]]:
    """The per-order numeric extras of a result (one value per order), as float arrays."""
    n = len(result.order_center_nm)
    return {
        k: np.asarray(v, dtype=float)
        for k, v in result.extras.items()
        if np.ndim(v) == 1 and len(v) == n and np.issubdtype(np.asarray(v).dtype, np.number)
    }


def nightly_series(
    result: SimulationResult, range_spec: str | None, order: int | None
) -> tuple[str, float, float, dict[str, Any]]:
    """Nightly RVs per method of one order, or weighted over a range (the budget's weights).

    Returns (selection name, min_nm, max_nm, {method: rv per night}).
    """
    from engine.sim import budget

    n_orders = len(result.order_center_nm)
    if order is not None:
        if order >= n_orders:
            raise InvalidRequest(
                "order", f"order {order} does not exist; this simulation has orders 0..{n_orders - 1}"
            )
        rv = {m: np.asarray(v, dtype=float)[:, order] for m, v in result.rv_m_s.items()}
        return (f"order {order}", float(result.order_min_nm[order]), float(result.order_max_nm[order]), rv)
    wr = query_range(result, range_spec)
    (row,) = budget(result, [wr])
    if row.n_orders == 0:
        raise InvalidRequest("range", f"{wr.id} contains no order of this simulation; widen it")
    return (
        wr.id,
        float(wr.min_nm),
        float(wr.max_nm),
        {m: np.asarray(v, dtype=float) for m, v in row.nightly_rv_m_s.items()},
    )


def query_range(result: SimulationResult, spec: str | None) -> WavelengthRange:
    """The ``range`` query parameter of a simulation route: a preset or ``min-max``, inside the
    simulated coverage (default: the whole coverage).

    Raises
    ------
    InvalidRequest
        On field ``range``: unknown, or outside the coverage.
    """
    from engine.sim.setup.ranges import resolve_range

    cfg = result.config
    if spec is None:
        return WavelengthRange(id="coverage", min_nm=float(cfg.min_nm), max_nm=float(cfg.max_nm),
                               kind="custom")
    try:
        wr = resolve_range(spec)
    except ValueError as exc:
        raise InvalidRequest("range", str(exc)) from exc
    if wr.min_nm < cfg.min_nm or wr.max_nm > cfg.max_nm:
        raise InvalidRequest("range", f"{wr.id} lies outside the simulated coverage "
                                      f"{cfg.min_nm:g}-{cfg.max_nm:g} nm")
    return wr
