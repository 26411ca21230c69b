"""Data products of the ``sites`` group: the measured Kitt Peak PWV climatology."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.atmosphere.climate import PWV_RELPATH, read_kitt_peak_pwv
from engine.data.products import BuildContext, Product
from engine.data.store import save_arrays

__all__ = ["build_pwv_climatology", "products"]


def build_pwv_climatology(ctx: BuildContext) -> dict[str, Any]:
    """Builder: clean the SuomiNet KITT record and store one array of PWV (mm) per month."""
    ctx.report(0.1, "reading SuomiNet PWV")
    p = dict(ctx.params)
    by_month, meta = read_kitt_peak_pwv(
        ctx.data.raw("kpno_pwv"),
        min_mm=p.get("min_mm", 0.1),
        max_mm=p.get("max_mm", 40.0),
        max_err_mm=p.get("max_err_mm", 3.0),
        night_only=p.get("night_only", True),
    )
    meta = {**meta, "site": "kitt_peak", "units": "mm"}
    save_arrays(
        ctx.output, {f"month_{m:02d}": np.asarray(v, dtype=np.float64) for m, v in by_month.items()}, meta
    )
    return meta


def products() -> list[Product]:
    """The products this group builds."""
    return [
        Product(
            id="sites/kitt_peak_pwv",
            group="sites",
            relpath=PWV_RELPATH,
            sources=("kpno_pwv",),
            builder=build_pwv_climatology,
            params={"min_mm": 0.1, "max_mm": 40.0, "max_err_mm": 3.0, "night_only": True},
            description="Kitt Peak measured PWV (SuomiNet GPS, KITT receiver, 2010-2019), per month, night",
            limitations="One GPS receiver; 30-min samples are correlated in time (drawn as if independent).",
        )
    ]
