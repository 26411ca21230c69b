"""Planning a budget with a target (no server): keys, the 422 fields; ECSV negotiation and tables."""

from __future__ import annotations

import math
from typing import Any

import astropy.units as u
import pytest
from astropy.table import Table

from api_schemas import (
    BudgetRequest,
    BudgetResponse,
    MethodBudgetOut,
    PrecisionOut,
    Provenance,
    RangeBudgetOut,
)
from engine.sim import SimulationConfig
from service.adapters.budget_table import budget_ecsv, budget_table, prefers_ecsv
from service.adapters.budgets import plan_budget
from service.adapters.plan import InvalidRequest
from tests.service.conftest import small


def _plan(body: dict[str, Any]) -> Any:
    return plan_budget(BudgetRequest.model_validate(body))


def test_no_target_keeps_the_analytic_model_and_its_keys() -> None:
    plan = _plan(small())
    cfg = plan.config
    assert cfg.airmass_model == "transit_spread" and cfg.max_airmass == 2.0
    # the configuration the adapter built before the target fields existed
    before = SimulationConfig(star="M2V", resolving_power=30_000.0, n_nights=20, min_nm=1000.0,
                              max_nm=1060.0, n_orders=3)
    assert cfg.key({"x": "y"}) == before.key({"x": "y"})
    assert cfg.nights_key() == before.nights_key()
    assert _plan(small(nights__max_airmass=2.0)).config.key() == cfg.key()
    assert _plan(small(nights__max_airmass=1.5)).config.key() != cfg.key()


def test_target_plans_the_astropy_night_model() -> None:
    cfg = _plan(small(site="paranal", nights__target={"ra_deg": 240.0, "dec_deg": -30.0})).config
    assert (cfg.airmass_model, cfg.target_ra_deg, cfg.target_dec_deg) == ("astropy_night", 240.0, -30.0)
    assert cfg.key() != _plan(small(site="paranal")).config.key()


@pytest.mark.parametrize(("site", "dec", "max_airmass"), [
    ("paranal", 80.0, 2.0),  # culminates below the northern horizon (latitude -24.6)
    ("paranal", 20.0, 1.3),  # culminates at airmass 1.405
    ("kitt_peak", -60.0, 2.0),
])
def test_target_that_never_rises_names_nights_target(site: str, dec: float, max_airmass: float) -> None:
    body = small(site=site, nights__target={"ra_deg": 10.0, "dec_deg": dec}, nights__max_airmass=max_airmass)
    with pytest.raises(InvalidRequest) as e:
        _plan(body)
    assert e.value.field == "nights.target" and "never rises" in e.value.message
    _plan(small(site="paranal", nights__target={"ra_deg": 10.0, "dec_deg": 20.0}, nights__max_airmass=1.5))


def test_target_and_bc_sine_together_are_refused() -> None:
    body = small(nights__target={"ra_deg": 10.0, "dec_deg": 20.0}, nights__bc_amplitude_km_s=30.0)
    with pytest.raises(InvalidRequest) as e:
        _plan(body)
    assert e.value.field == "nights.bc_amplitude_km_s"


def test_budget_key_holds_the_target_precision() -> None:
    a, b = _plan(small()), _plan(small(target_precision_m_s=1.0))
    assert a.config == b.config and a.budget_key != b.budget_key


@pytest.mark.parametrize(("accept", "fmt", "ecsv"), [
    ("", None, False), ("*/*", None, False), ("text/ecsv", None, True), ("application/json", None, False),
    ("text/ecsv;q=0.5, application/json", None, False), ("application/json;q=0.1, text/ecsv", None, True),
    ("text/ecsv", "json", False), ("", "ecsv", True), ("text/csv", None, False),
])
def test_ecsv_only_when_preferred(accept: str, fmt: str | None, ecsv: bool) -> None:
    assert prefers_ecsv(accept, fmt) is ecsv


def _response(with_target: bool) -> BudgetResponse:
    pt = PrecisionOut(target_m_s=1.0, reachable=False, telluric_m_s=1.3, photon_m_s=None, snr=None,
                      exposure_s=None, telluric_floor_m_s=1.3, note="floor") if with_target else None
    ok = PrecisionOut(target_m_s=1.0, reachable=True, telluric_m_s=0.5, photon_m_s=math.sqrt(0.75),
                      snr=230.94, exposure_s=1234.5) if with_target else None
    r = RangeBudgetOut(name="J", min_nm=1100.0, max_nm=1300.0, n_orders=12, photon_limited_m_s=1.9, methods={
        "ccf_no_correction": MethodBudgetOut(rms_m_s=1.3, p95_range_m_s=None, for_target=pt),
        "forward_model": MethodBudgetOut(rms_m_s=0.5, p95_range_m_s=1.6, for_target=ok)})
    return BudgetResponse(simulation_id="ab" * 12, provenance=Provenance(engine_version="x", data={"a": "b"}),
                          ranges=[r], warnings=["w"], nights_skipped=7 if with_target else None)


def test_ecsv_round_trip_with_units_and_request() -> None:
    request = {"star": "M2V", "nights": {"target": {"ra_deg": 1.0, "dec_deg": 2.0}},
               "target_precision_m_s": 1.0}
    t = Table.read(budget_ecsv(_response(True), request), format="ascii.ecsv")
    assert list(t["method"]) == ["ccf_no_correction", "forward_model"] and list(t["range"]) == ["J", "J"]
    assert t["min_wavelength"].unit == u.nm and t["rms"].unit == u.m / u.s and t["exposure_time"].unit == u.s
    assert t["snr"].unit is None
    assert t["rms"].quantity[1].to_value(u.cm / u.s) == pytest.approx(50.0)
    assert math.isnan(t["p95_range"][0]) and math.isnan(t["exposure_time"][0])  # JSON null -> NaN
    assert [bool(x) for x in t["reachable"]] == [False, True]
    assert t["telluric_floor"][0] == 1.3 and t["exposure_time"][1] == 1234.5
    assert t.meta["request"] == request and t.meta["nights_skipped"] == 7
    assert t.meta["provenance"]["data"] == {"a": "b"} and t.meta["simulation_id"] == "ab" * 12
    plain = budget_table(_response(False), {})
    assert "target_precision" not in plain.colnames and "nights_skipped" not in plain.meta


#: the issue's must-show target (RA 22 h 03 m): behind the Sun from January to March
RA22 = {"ra_deg": 330.84, "dec_deg": -56.79}


def test_a_targets_campaign_is_placed_in_its_season() -> None:
    cfg = _plan(small(site="paranal", nights__n_nights=60, nights__target=RA22)).config
    assert 181 <= cfg.first_night_day <= 243  # July-August
    # the start resolved once is the start of every repeat (a concrete day in the key)
    again = _plan(small(site="paranal", nights__n_nights=60, nights__target=RA22)).config
    assert again == cfg and again.key() == cfg.key()
    # giving that start explicitly is the same configuration
    from engine.sim.setup.nights import calendar_date

    start = calendar_date(cfg.first_night_day)
    explicit = _plan(small(site="paranal", nights__n_nights=60, nights__target=RA22, nights__start=start))
    assert explicit.config == cfg


def test_the_start_is_a_calendar_day_whatever_the_year() -> None:
    body = small(site="paranal", nights__n_nights=60, nights__target=RA22, nights__start="2031-08-01")
    assert _plan(body).config.first_night_day == 212
    assert _plan({**body, "nights": {**body["nights"], "start": "2023-08-01"}}).config.first_night_day == 212
    with pytest.raises(ValueError) as e:  # pydantic's ValidationError: a 422 naming nights.start
        BudgetRequest.model_validate({**body, "nights": {**body["nights"], "start": "2024-02-29"}})
    assert "nights" in str(e.value) and "start" in str(e.value) and "29 February" in str(e.value)
    with pytest.raises(ValueError):
        BudgetRequest.model_validate({**body, "nights": {**body["nights"], "start": "1 August"}})


def test_no_target_keeps_1_january_and_its_key() -> None:
    plain = _plan(small(site="paranal"))
    assert plain.config.first_night_day == 0 and "first_night_day" not in plain.config.physics()
    moved = _plan(small(site="paranal", nights__start="2023-03-01")).config
    assert moved.first_night_day == 59 and moved.key() != plain.config.key()


def test_an_off_season_start_is_refused_at_plan_time_naming_nights_start() -> None:
    body = small(site="paranal", nights__n_nights=60, nights__target=RA22, nights__start="2023-01-01")
    with pytest.raises(InvalidRequest) as e:
        _plan(body)
    assert e.value.field == "nights.start"
    msg = e.value.message
    assert "0 of the 60 nights" in msg and "from 2023-01-01" in msg and "season" in msg
    best = _plan(small(site="paranal", nights__n_nights=60, nights__target=RA22)).config.first_night_day
    from engine.sim.setup.nights import calendar_date

    assert calendar_date(best) in msg  # the season's best start, to copy into nights.start


def test_a_target_without_any_season_names_nights_target(monkeypatch: pytest.MonkeyPatch) -> None:
    """No n-night window holds 3 observable nights: the start is not the fault, the target is."""
    import engine.sim.setup.nights as nights

    def dark_everywhere(*args: Any) -> Any:
        n = args[5]
        import numpy as np

        return np.zeros(n, dtype=np.int64), np.full(n, np.inf)

    monkeypatch.setattr(nights, "_best_airmass", dark_everywhere)
    monkeypatch.setattr(nights, "target_season", nights.target_season.__wrapped__)
    with pytest.raises(InvalidRequest) as e:
        _plan(small(site="paranal", nights__n_nights=30, nights__target={"ra_deg": 12.0, "dec_deg": -40.0}))
    assert e.value.field == "nights.target" and "0 of the 30 nights" in e.value.message
