"""What the sync and async clients share: request building and response parsing."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel, TypeAdapter

from api_schemas import BudgetRequest, BudgetResponse, JobOut, Problem, StarUploadIn, StarUploadOut
from client._errors import ApiError, JobFailed

__all__ = ["DEFAULT_URL", "Progress", "analysis_params", "as_request", "as_sweep", "check", "parse",
           "parse_budget_or_job", "sweep_finished", "upload_request"]

DEFAULT_URL = "http://127.0.0.1:8000"

#: progress(stage, fraction 0..1, message), as the engine's callbacks
Progress = Callable[[str, float, str], None]

M = TypeVar("M")


def _star(value: Any) -> Any:
    """A star field: a stored upload (:class:`~api_schemas.StarUploadOut`) becomes ``{"upload": id}``."""
    return {"upload": value.id} if isinstance(value, StarUploadOut) else value


def as_request(request: BudgetRequest | Mapping[str, Any] | None, fields: Mapping[str, Any]) -> BudgetRequest:
    """A validated request from a model, a mapping and/or keyword fields (validated locally first).

    The star may be a preset id, ``{teff_k, logg, m_h, ...}``, ``{"upload": id, ...}`` (the id
    :meth:`~client.TelluricRVClient.upload_star` answered) or the :class:`~api_schemas.StarUploadOut`
    of an upload.
    """
    base: dict[str, Any] = {}
    if isinstance(request, BudgetRequest):
        base = request.model_dump(exclude_unset=True)
    elif request is not None:
        base = dict(request)
    body = {**base, **fields}
    if "star" in body:
        body["star"] = _star(body["star"])
    return BudgetRequest.model_validate(body)


def upload_request(
    path: str | os.PathLike[str] | None,
    wavelength: Sequence[float] | None,
    flux: Sequence[float] | None,
    *,
    wavelength_unit: str,
    frame: str,
    name: str | None,
) -> dict[str, Any]:
    """The httpx keyword arguments of ``POST /v1/stars``: a multipart file, or a JSON body of arrays.

    Parameters
    ----------
    path : str or path-like, optional
        A ``.fits`` (``.fit``, ``.fts``, ``.fits.gz``), ``.ecsv`` or ``.csv`` spectrum; the
        server reads its type from the name's ending.
    wavelength, flux : sequence of float, optional
        The spectrum as arrays (lists, tuples, numpy arrays), strictly increasing
        wavelengths, fluxes finite and > 0 (validated locally, :class:`~api_schemas.StarUploadIn`).
    wavelength_unit : str
        An astropy length unit (``nm``, ``Angstrom``, ``um``).
    frame : str
        ``vacuum`` or ``air`` (converted to vacuum by the server, Morton 2000).
    name : str, optional
        A label (default: the file name, or ``upload``).

    Raises
    ------
    TypeError
        Neither or both of ``path`` and the arrays given, or only one array.
    OSError
        The file cannot be read.
    pydantic.ValidationError
        Arrays, unit or frame that the API would refuse (a 422), found before sending.
    """
    arrays = (wavelength is not None, flux is not None)
    if path is not None and any(arrays):
        raise TypeError("give a spectrum file path or wavelength and flux arrays, not both")
    if path is None:
        if not all(arrays):
            raise TypeError("give a spectrum file path, or both wavelength and flux (a flux per wavelength)")
        assert wavelength is not None and flux is not None
        body = StarUploadIn.model_validate({
            "wavelength": [float(w) for w in wavelength], "flux": [float(f) for f in flux],
            "wavelength_unit": wavelength_unit, "frame": frame, "name": name,
        })
        return {"json": body.model_dump(mode="json", exclude_none=True)}
    file = Path(path)
    form = {"wavelength_unit": wavelength_unit, "frame": frame, **({"name": name} if name else {})}
    return {"files": {"file": (file.name, file.read_bytes())}, "data": form}


def check(response: httpx.Response) -> httpx.Response:
    """Raise :class:`ApiError` (with the problem details) for an error status."""
    if response.status_code < 400:
        return response
    try:
        problem = Problem.model_validate(response.json())
    except Exception:  # not problem+json (a proxy in between?): keep the text
        problem = Problem(
            title=response.reason_phrase or "HTTP error",
            status=response.status_code,
            detail=response.text[:500],
        )
    raise ApiError(response.status_code, problem)


def parse(response: httpx.Response, model: type[M] | Any) -> M:
    """Check ``response`` and validate its JSON as ``model`` (a model class or a type)."""
    check(response)
    if isinstance(model, type) and issubclass(model, BaseModel):
        return model.model_validate_json(response.content)  # type: ignore[return-value]
    return TypeAdapter(model).validate_json(response.content)  # type: ignore[no-any-return]


def parse_budget_or_job(response: httpx.Response) -> BudgetResponse | JobOut:
    """200 -> the budget; 202 -> the job computing it."""
    check(response)
    if response.status_code == 202:
        return JobOut.model_validate_json(response.content)
    return BudgetResponse.model_validate_json(response.content)


def analysis_params(range: str | None, method: str | Any | None, **extra: Any) -> dict[str, Any]:
    """Query parameters of the analysis resources (``range``, ``method``, extras), ``None`` dropped."""
    params: dict[str, Any] = {"range": range, "method": getattr(method, "value", method), **extra}
    return {k: v for k, v in params.items() if v is not None}


def finished(job: JobOut) -> bool:
    """True when the job is done; raises :class:`JobFailed` when it failed or was cancelled."""
    if job.state.value in ("failed", "cancelled"):
        raise JobFailed(job)
    return job.state.value == "done"


#: the server's longest long poll (``GET /v1/jobs/{id}?wait=``, seconds)
MAX_LONG_POLL_S = 10.0


def long_poll_s(long_poll: float, remaining_s: float, http: Any) -> float:
    """Seconds one long poll may wait: within the server's limit, the caller's deadline
    and half the HTTP client's read timeout (so the request itself never times out)."""
    read = getattr(getattr(http, "timeout", None), "read", None)
    cap = MAX_LONG_POLL_S if read is None else min(MAX_LONG_POLL_S, 0.5 * float(read))
    return max(0.0, min(float(long_poll), cap, remaining_s))


def next_interval(interval: float, cap: float) -> float:
    """Polling back-off: x1.5 up to ``cap``."""
    return min(cap, interval * 1.5)


def as_sweep(base: BudgetRequest | Mapping[str, Any] | None, axes: Mapping[str, Any]) -> dict[str, Any]:
    """The ``POST /v1/sweeps`` body (validated locally first)."""
    from api_schemas import SweepRequest

    if isinstance(base, BudgetRequest):
        b = base.model_dump(mode="json", exclude_unset=True)
    else:
        b = dict(base or {})
    if "star" in b:
        b["star"] = _star(b["star"])
    grid = dict(axes)
    if grid.get("star") is not None:
        grid["star"] = [_star(v) for v in grid["star"]]
    req = SweepRequest.model_validate({"base": b, "axes": grid})
    return req.model_dump(mode="json", exclude_unset=True)


def sweep_finished(sweep: Any) -> bool:
    """True when every point is done; raises :class:`ApiError` when a point failed."""
    if sweep.state == "failed":
        bad = next((p for p in sweep.points if p.state in ("failed", "cancelled")), None)
        raise ApiError(500, Problem(title="Sweep point failed", status=500,
                                    detail=str(bad.problem if bad is not None else "")))
    return bool(sweep.state == "done")
