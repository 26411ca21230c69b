"""RFC 9457 problem details: the exceptions routes raise and the handlers that map them.

Every error response of the service is ``application/problem+json``
``{type, title, status, detail, instance}`` plus extensions: ``errors`` (a list of
``{field, message}``) for invalid input, ``limit`` for exceeded limits, ``retry_after_s``
when not ready.  Unexpected exceptions become a generic 500 whose detail (with the
traceback) goes only to the log, under a correlation id that the body repeats.
"""

from __future__ import annotations

import logging
import sqlite3
import uuid
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from api_schemas import PROBLEM_MEDIA_TYPE
from api_schemas.budgets import UNION_TAGS
from engine.data import ProductError
from engine.stars.phoenix import PhoenixChecksumError
from service.adapters.plan import InvalidRequest
from service.jobs.errors import JobFailure, JobTimedOut, QueueFull
from service.problem_base import (
    PROBLEM_BASE,
    ApiProblem,
    cancelled_problem,
    interrupted_problem,
    timed_out_problem,
)

__all__ = [
    "PROBLEM_BASE",
    "ApiProblem",
    "cancelled_problem",
    "data_missing_problem",
    "field_errors",
    "install_problem_handlers",
    "internal_problem",
    "interrupted_problem",
    "invalid_field",
    "invalid_request_problem",
    "not_found",
    "problem_for_exception",
    "problem_response",
    "queue_full_problem",
    "star_source_problem",
    "timed_out_problem",
]

log = logging.getLogger("telluric_rv.service")


def invalid_field(field: str, message: str, **extensions: Any) -> ApiProblem:
    """422 naming one failing field (for checks that need the engine or the service limits)."""
    return ApiProblem(
        422,
        "validation",
        "Invalid request",
        f"invalid field {field}: {message}",
        errors=[{"field": field, "message": message}],
        **extensions,
    )


def not_found(resource: str, ident: str, hint: str = "") -> ApiProblem:
    return ApiProblem(
        404, "not-found", f"Unknown {resource}", f"no {resource} {ident!r}" + (f"; {hint}" if hint else "")
    )


def internal_problem(
    incident: str,
    *,
    kind: str = "internal",
    title: str = "Internal server error",
    what: str = "an unexpected error occurred",
) -> ApiProblem:
    """The one 500 body: generic text and the ``incident`` id (the traceback is only in the log)."""
    detail = f"{what}; quote incident {incident} to the operators"
    return ApiProblem(500, kind, title, detail, incident=incident)


#: a longer request path is not echoed as the problem's ``instance``
MAX_INSTANCE_CHARS = 512


def star_source_problem(exc: Exception, *, star: str, base_url: str, retry_after_s: int = 60) -> ApiProblem:
    """The problem of a ``star_source="phoenix"`` request whose PHOENIX spectra cannot be had.

    503 (with ``Retry-After``) when the server or mirror cannot be reached or lacks a
    file, 502 when a file fails its recorded sha256, 422 when the PHOENIX grid does not
    cover the request.  Each names ``star_source`` and says how to fix it.
    """
    fix = ("fetch the PHOENIX spectra on a machine that is online (`telluric-rv data build --only phoenix`, "
           "into the same data directory), or point TELLURIC_RV_PHOENIX_URL at a mirror holding the "
           "server's HiResFITS/ layout (file:///path or http://host/...), or use star_source=synthesis")
    if isinstance(exc, PhoenixChecksumError):
        message = f"a PHOENIX file for {star} from {base_url} failed its sha256 check: {exc}"
        return ApiProblem(502, "star-source-checksum", "Star source file failed its checksum",
                          f"invalid field star_source: {message}", errors=[{"field": "star_source",
                                                                            "message": message}])
    if getattr(exc, "url", ""):
        message = f"the PHOENIX spectra of {star} could not be fetched from {base_url}: {exc}; {fix}"
        return ApiProblem(503, "star-source-unavailable", "Star source unavailable",
                          f"invalid field star_source: {message}",
                          headers={"Retry-After": str(retry_after_s)},
                          errors=[{"field": "star_source", "message": message}], retry_after_s=retry_after_s)
    return invalid_field("star_source", f"PHOENIX cannot provide {star} here: {exc}")


def data_missing_problem(products: Sequence[Mapping[str, str]], *, retry_after_s: int,
                         context: str = "this budget") -> ApiProblem:
    """503 ``data-missing``: data products a request reads that are not built and that no job builds.

    Parameters
    ----------
    products : sequence of mapping
        ``{id, group, state, build}`` per product (:meth:`service.readiness.ProductNeed.document`).
    retry_after_s : int
        The ``Retry-After`` (a product being built by ``data build`` appears meanwhile).
    context : str
        What reads them (``this budget``, ``grid point 3 {...}``).

    The detail names the products (the first six) and each group's build command; the
    ``missing`` extension lists ``id (state)``, ``products`` the entries themselves.
    """
    ids = [p["id"] for p in products]
    shown = ", ".join(ids[:6]) + (f" and {len(ids) - 6} more" if len(ids) > 6 else "")
    commands = " and ".join(f"`{c}`" for c in dict.fromkeys(p["build"] for p in products))
    return ApiProblem(
        503,
        "data-missing",
        "Data products missing",
        f"{context} reads data products that are not built and that no job builds on demand: {shown}; "
        f"run {commands} on the server",
        headers={"Retry-After": str(retry_after_s)},
        missing=[f"{p['id']} ({p['state']})" for p in products],
        products=[dict(p) for p in products],
        retry_after_s=retry_after_s,
    )


def problem_response(problem: ApiProblem, instance: str | None) -> JSONResponse:
    if instance is not None and len(instance) > MAX_INSTANCE_CHARS:
        instance = None
    return JSONResponse(
        problem.body(instance),
        status_code=problem.status,
        media_type=PROBLEM_MEDIA_TYPE,
        headers=problem.headers,
    )


def _loc_to_field(loc: Sequence[Any]) -> str:
    parts = [p for p in loc if p not in UNION_TAGS]  # the tags of tagged unions are not field names
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        where = parts.pop(0)
        if not parts:
            return "body" if where == "body" else where
    return ".".join(str(p) for p in parts)


def field_errors(errors: Iterable[Mapping[str, Any]]) -> list[dict[str, str]]:
    """``[{field, message}]`` from pydantic/FastAPI validation errors (dotted field paths)."""
    out: list[dict[str, str]] = []
    for err in errors:
        msg = str(err.get("msg", "invalid value"))
        loc = list(err.get("loc", ()))
        if err.get("type") == "json_invalid":
            ctx = err.get("ctx") or {}
            where = f" at character {loc[1]}" if len(loc) > 1 else ""
            out.append({"field": "body", "message": f"malformed JSON{where}: {ctx.get('error', msg)}"})
            continue
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        out.append({"field": _loc_to_field(loc), "message": msg})
    return out


def _unparsable_body(cause: BaseException | None) -> str:
    """Why ``json.loads`` rejected a body that is not a plain syntax error."""
    if isinstance(cause, RecursionError):
        return "malformed body: JSON nested too deeply (a budget request is at most 4 levels deep)"
    if isinstance(cause, UnicodeDecodeError):
        return "malformed body: not UTF-8 JSON"
    if isinstance(cause, ValueError) and "digits" in str(cause):
        return "malformed body: an integer with too many digits (every number field is bounded; see /docs)"
    return "malformed body: not UTF-8 JSON"


def _allowed_methods(request: Request) -> str:
    """The ``Allow`` header of a 405: every method some route answers on this path."""
    allowed = [
        method
        for method in ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")
        if any(
            route.matches({**request.scope, "method": method})[0] == Match.FULL
            for route in request.app.router.routes
        )
    ]
    return ", ".join(allowed)


def install_problem_handlers(app: FastAPI) -> None:
    """Map every error (ours, validation, routing, unexpected) to problem+json."""

    @app.exception_handler(ApiProblem)
    async def _api_problem(request: Request, exc: ApiProblem) -> JSONResponse:
        return problem_response(exc, request.url.path)

    @app.exception_handler(InvalidRequest)
    async def _invalid(request: Request, exc: InvalidRequest) -> JSONResponse:
        return problem_response(invalid_request_problem(exc), request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = field_errors(exc.errors())
        names = ", ".join(dict.fromkeys(e["field"] for e in errors))
        problem = ApiProblem(
            422, "validation", "Invalid request", f"{len(errors)} invalid field(s): {names}", errors=errors
        )
        return problem_response(problem, request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
            # the JSON parser failed on something other than syntax: say what
            problem = ApiProblem(
                422,
                "validation",
                "Invalid request",
                "1 invalid field(s): body",
                errors=[{"field": "body", "message": _unparsable_body(exc.__cause__)}],
            )
            return problem_response(problem, request.url.path)
        headers = exc.headers
        if exc.status_code == 405:
            headers = {**(headers or {}), "Allow": _allowed_methods(request)}
        titles = {
            404: "Not found",
            405: "Method not allowed",
            406: "Not acceptable",
            413: "Request body too large",
            415: "Unsupported media type",
        }
        title = titles.get(exc.status_code, "HTTP error")
        detail = exc.detail if isinstance(exc.detail, str) else title
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no resource at {request.url.path}; see /docs for the API"
        kind = title.lower().replace(" ", "-")
        problem = ApiProblem(exc.status_code, kind, title, detail, headers=headers)
        return problem_response(problem, request.url.path)

    @app.exception_handler(sqlite3.DatabaseError)
    async def _job_store(request: Request, exc: sqlite3.DatabaseError) -> JSONResponse:
        incident = uuid.uuid4().hex[:12]
        log.error("job store error %s on %s %s: %r", incident, request.method, request.url.path, exc)
        problem = ApiProblem(
            503,
            "job-store-unavailable",
            "Job store unavailable",
            f"the job database failed ({type(exc).__name__}); the server moves a corrupt store aside and "
            f"recreates it at its next start; quote incident {incident} to the operators",
            headers={"Retry-After": "30"},
            incident=incident,
            retry_after_s=30,
        )
        return problem_response(problem, request.url.path)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        incident = uuid.uuid4().hex[:12]
        log.exception("unhandled error %s on %s %s", incident, request.method, request.url.path)
        return problem_response(internal_problem(incident), request.url.path)


def queue_full_problem(exc: QueueFull, *, points: int | None = None) -> ApiProblem:
    """429 (with ``Retry-After``) for :class:`~service.jobs.errors.QueueFull`.

    ``points``: the uncached points of a sweep, refused whole; the problem says how many
    would fit now (``points_fit``) and ``limit.value`` is what the queue would hold with them.
    """
    retry = {"headers": {"Retry-After": str(exc.retry_after_s)}, "retry_after_s": exc.retry_after_s}
    if points is None:
        return ApiProblem(
            429, "queue-full", "Too many jobs",
            f"{exc.pending} simulations are queued or running (limit max_pending_jobs = {exc.limit}); "
            f"retry after {exc.retry_after_s} s, or follow a job you already have",
            limit={"name": "max_pending_jobs", "value": exc.pending, "limit": exc.limit}, **retry,
        )
    return ApiProblem(
        429, "queue-full", "Too many jobs",
        f"the sweep needs {exc.needed} new simulations for its {points} uncached points, and only "
        f"{exc.room} fit now ({exc.pending} queued or running, limit max_pending_jobs = {exc.limit}); "
        "the sweep was not started (no point of it is queued): retry after "
        f"{exc.retry_after_s} s, or split it into sweeps of at most {exc.room or exc.limit} uncached points",
        limit={"name": "max_pending_jobs", "value": exc.pending + exc.needed, "limit": exc.limit},
        points_uncached=points, points_fit=exc.room, **retry,
    )


def invalid_request_problem(exc: Any) -> ApiProblem:
    """422 for :class:`service.adapters.budgets.InvalidRequest` (with the exceeded limit, if any)."""
    extensions: dict[str, Any] = {"errors": [{"field": exc.field, "message": exc.message}]}
    if exc.limit:
        extensions["limit"] = exc.limit
    return ApiProblem(
        422,
        "limit-exceeded" if exc.limit else "validation",
        "Invalid request",
        f"invalid field {exc.field}: {exc.message}",
        **extensions,
    )


def problem_for_exception(exc: BaseException) -> dict[str, Any]:
    """The problem body stored on jobs whose computation failed with ``exc``.

    Data-product errors tell how to build the data; anything unexpected is logged
    with its (remote) traceback and reported generically under an incident id.
    """
    if isinstance(exc, JobTimedOut):
        return timed_out_problem(exc.limit_s).body(None)
    if isinstance(exc, JobFailure):
        if exc.kind == "data-missing":  # naming the product, or the source a product built on demand lacks
            named = {k: exc.extra[k] for k in ("product", "source") if exc.extra.get(k)} or {"product": None}
            return ApiProblem(
                503,
                "data-missing",
                "Data products missing",
                f"{exc.message}; run `telluric-rv data build` on the server",
                **named,
            ).body(None)
        if exc.kind == "cache-unwritable":
            return ApiProblem(
                503,
                "cache-unwritable",
                "Simulation cache not writable",
                f"{exc.message}; make the data directory's cache/simulations folder writable by the "
                "server's user (it is not a read-only mount), then POST the budget again",
                path=exc.extra.get("path"),
            ).body(None)
        incident = uuid.uuid4().hex[:12]
        log.error(
            "simulation failed (%s), incident %s: %s\n%s",
            exc.kind,
            incident,
            exc.message,
            exc.extra.get("traceback", ""),
        )
        if exc.kind == "invalid":
            return ApiProblem(
                422,
                "simulation-rejected",
                "Simulation rejected",
                f"the engine rejected this configuration: {exc.message.splitlines()[0][:300]}",
                incident=incident,
            ).body(None)
        return _simulation_failed(incident)
    if isinstance(exc, ProductError):
        return ApiProblem(
            503,
            "data-missing",
            "Data products missing",
            f"{exc}; run `telluric-rv data build` on the server",
            product=exc.product_id,
        ).body(None)
    if isinstance(exc, BrokenProcessPool):
        log.error("worker process died: %s", exc)
        return ApiProblem(
            500,
            "worker-died",
            "Worker process died",
            "the worker computing this simulation died (out of memory or killed); "
            "POST the budget again, with fewer nights or orders if it recurs",
        ).body(None)
    incident = uuid.uuid4().hex[:12]
    remote = getattr(exc, "__cause__", None)
    log.error("simulation failed, incident %s: %r\n%s", incident, exc, remote or "")
    return _simulation_failed(incident)


def _simulation_failed(incident: str) -> dict[str, Any]:
    return internal_problem(
        incident, kind="simulation-failed", title="Simulation failed", what="the simulation failed"
    ).body(None)
