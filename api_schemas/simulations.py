"""Per-simulation resources: ``/v1/simulations/{simulation_id}[/orders|/nights|/figures]``."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from api_schemas._base import StrictModel
from api_schemas.budgets import Provenance, RangeBudgetOut

__all__ = ["NightRow", "NightsOut", "OrderRow", "OrdersOut", "SimulationOut"]


class SimulationOut(StrictModel):
    simulation_id: str
    config: dict[str, Any] = Field(description="the engine's SimulationConfig, field by field")
    provenance: Provenance
    n_orders: int
    n_nights: int
    methods: list[str]
    coverage: RangeBudgetOut = Field(description="budget over the whole coverage at the default SNRs")
    median_order_rms_m_s: dict[str, float | None] = Field(description="median per-order RMS of each method")
    figures: list[str] = Field(description="URLs of the per-simulation figures")
    links: dict[str, str]
    warnings: list[str] = Field(default_factory=list)
    nights_skipped: int | None = Field(
        default=None, exclude_if=lambda v: v is None,
        description="with a real target (airmass_model astropy_night): the nights of config.n_nights "
        "the target could not be observed; n_nights counts the observed ones",
    )
    nights_start: str | None = Field(
        default=None, exclude_if=lambda v: v is None,
        description="with a target or a start other than 1 January: the first night's date "
        "(2023-MM-DD; config.first_night_day is its day of the year)",
    )


class OrderRow(StrictModel):
    """One order; ``null`` marks a value that is not finite (an order without stellar lines)."""

    index: int
    min_nm: float
    max_nm: float
    center_nm: float
    photon_sigma_snr1_m_s: float | None = Field(
        description="photon-limited sigma at SNR 1 per pixel (sigma/SNR)"
    )
    rv_information_s2_m2: float | None = Field(
        description="RV information content 1/sigma^2 at SNR 1, (s/m)^2"
    )
    photon_limited_m_s: float | None = Field(description="photon-limited sigma at the requested snr")
    rms_m_s: dict[str, float | None] = Field(description="telluric RV error (RMS over nights) per method")
    extras: dict[str, float | None] = Field(default_factory=dict, description="other per-order diagnostics")


class OrdersOut(StrictModel):
    simulation_id: str
    snr: float
    orders: list[OrderRow]


class NightRow(StrictModel):
    """One night; ``null`` marks a value that is not finite."""

    index: int
    day: float | None
    month: int
    airmass: float | None
    pwv_mm: float | None
    bc_km_s: float | None
    rv_m_s: dict[str, float | None] = Field(description="RV (measured minus injected) per method")


class NightsOut(StrictModel):
    simulation_id: str
    selection: str = Field(description="weighted mean over a range (name) or one order ('order <i>')")
    min_nm: float
    max_nm: float
    nights: list[NightRow]
