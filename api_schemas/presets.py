"""Preset listings: ``GET /v1/instruments|bands|stars|sites|methods``."""

from __future__ import annotations

from pydantic import Field

from api_schemas._base import StrictModel

__all__ = ["MethodOut", "SiteOut", "StarOut", "WavelengthRangeOut"]


class WavelengthRangeOut(StrictModel):
    id: str
    min_nm: float
    max_nm: float
    kind: str = Field(description="instrument | band | custom | comparison")


class StarOut(StrictModel):
    id: str
    teff_k: float
    logg: float
    mh: float
    vsini_km_s: float
    limb_darkening: float | list[float] | None = None


class SiteOut(StrictModel):
    id: str
    name: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float


class MethodOut(StrictModel):
    id: str
    title: str
    description: str
    uses_mismatch_site: bool
