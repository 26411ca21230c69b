"""Trade-study routes: user instruments (POST /v1/instruments) and order selection."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from api_schemas import InstrumentIn, InstrumentOut, OrderSelectionOut
from api_schemas.budgets import MIN_SNR
from service.adapters.trade import instrument_out, run_selection
from service.deps import StateDep
from service.problems import ApiProblem, not_found
from service.routers._common import problem_responses

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["trade studies"])


@router.post(
    "/instruments",
    summary="Store a user instrument arm",
    status_code=201,
    response_model=InstrumentOut,
    responses={200: {"model": InstrumentOut, "description": "the identical arm was already stored"},
               **problem_responses(409, 413, 422)},
)
async def create_instrument(body: InstrumentIn, svc: StateDep) -> Response:
    """Validated and stored (immutable; at most ``max_user_instruments``).

    Budget requests then name it by ``instrument``.
    """
    from service.instruments import InstrumentConflict, InstrumentStore, open_store

    store: InstrumentStore = open_store(svc.data.root)
    try:
        arm, created = await run_in_threadpool(store.add, body)
    except InstrumentConflict as exc:
        extra: dict[str, Any] = {"limit": exc.limit} if exc.limit else {}
        raise ApiProblem(exc.status, "instrument-conflict" if exc.status == 409 else "limit-exceeded",
                         "Instrument not stored", str(exc), **extra) from exc
    return JSONResponse(instrument_out(arm).model_dump(mode="json"), status_code=201 if created else 200,
                        headers={"Location": f"/v1/instruments/{arm.id}"})


SnrQ = Annotated[
    float, Query(ge=MIN_SNR, le=1e6, description="continuum SNR per pixel (ignored with magnitude)")
]


def _selection(svc: StateDep, simulation_id: str, method: str, range_spec: str | None, snr: float,
               exposure: dict[str, Any] | None, teff_k: float | None = None) -> OrderSelectionOut:
    result = svc.result(simulation_id) if svc.has_result(simulation_id) else None
    if result is None:
        raise not_found("simulation", simulation_id, "simulation ids come from budgets and jobs")
    return run_selection(result, method, range_spec, snr, exposure, teff_k)


def _exposure(magnitude: float | None, band: str, aperture_m: float, throughput: float, exposure_s: float,
              read_noise_e: float) -> dict[str, Any] | None:
    if magnitude is None:
        return None
    return {"magnitude": magnitude, "band": band, "aperture_m": aperture_m, "throughput": throughput,
            "exposure_s": exposure_s, "read_noise_e": read_noise_e}


class _Q:
    method = Annotated[str, Query(description="RV method")]
    range = Annotated[str | None, Query(description="instrument, band or MIN-MAX (default: coverage)")]
    magnitude = Annotated[float | None, Query(ge=-5, le=30, description="Vega magnitude: SNR per order "
                                                                         "from the photon model instead")]
    band = Annotated[str, Query(description="band of the magnitude")]
    aperture = Annotated[float, Query(gt=0, le=100, description="telescope diameter, m")]
    throughput = Annotated[float, Query(gt=0, le=1, description="total efficiency")]
    exposure = Annotated[float, Query(gt=0, le=1e6, description="exposure time, s")]
    read_noise = Annotated[float, Query(ge=0, le=1000, description="read noise, e- per pixel")]
    teff = Annotated[float | None, Query(ge=2000, le=50000, description="an uploaded star's Teff, K: the "
                                                                          "blackbody SED of the photon model "
                                                                          "(needed with magnitude)")]


@router.get(
    "/simulations/{simulation_id}/order-selection",
    summary="Orders that minimise the combined nightly RV error",
    response_model=OrderSelectionOut,
    responses=problem_responses(404, 422),
)
async def order_selection(
    simulation_id: str, svc: StateDep, method: _Q.method, range: _Q.range = None, snr: SnrQ = 400.0,
    magnitude: _Q.magnitude = None, band: _Q.band = "V", aperture_m: _Q.aperture = 4.0,
    throughput: _Q.throughput = 0.1, exposure_s: _Q.exposure = 600.0, read_noise_e: _Q.read_noise = 0.0,
    teff_k: _Q.teff = None,
) -> Response:
    """Chosen and dropped orders, error before and after, each dropped order's cost.

    See docs/trade_studies.md for the objective and the optimiser.
    """
    exp = _exposure(magnitude, band, aperture_m, throughput, exposure_s, read_noise_e)
    out = await run_in_threadpool(_selection, svc, simulation_id, method, range, snr, exp, teff_k)
    return Response(out.model_dump_json(), media_type="application/json")


@router.get(
    "/simulations/{simulation_id}/order-selection.png",
    summary="Figure: per-order RMS with the dropped orders marked",
    responses={200: {"content": {"image/png": {}}}, **problem_responses(404, 422)},
)
async def order_selection_png(
    simulation_id: str, svc: StateDep, method: _Q.method, range: _Q.range = None, snr: SnrQ = 400.0,
    magnitude: _Q.magnitude = None, band: _Q.band = "V", aperture_m: _Q.aperture = 4.0,
    throughput: _Q.throughput = 0.1, exposure_s: _Q.exposure = 600.0, read_noise_e: _Q.read_noise = 0.0,
    teff_k: _Q.teff = None,
) -> Response:
    from service.figures.trade import order_selection_figure

    exp = _exposure(magnitude, band, aperture_m, throughput, exposure_s, read_noise_e)
    out = await run_in_threadpool(_selection, svc, simulation_id, method, range, snr, exp, teff_k)
    png = await run_in_threadpool(order_selection_figure, out.model_dump(mode="json"))
    return Response(png, media_type="image/png")
