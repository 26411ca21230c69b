"""RFC 9457 problem details: the exceptions routes raise and the handlers that map them.

Every error response of the service is ``application/problem+json``
``{type, title, status, detail, instance}`` plus extensions: ``errors`` (a list of
``{field, message}``) for invalid input, ``limit`` for exceeded limits, ``retry_after_s``
when not ready.  Unexpected exceptions become a generic 500 whose detail (with the
traceback) goes only to the log, under a correlation id that the body repeats.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from api_schemas import PROBLEM_MEDIA_TYPE

__all__ = [
    "PROBLEM_BASE",
    "ApiProblem",
    "field_errors",
    "install_problem_handlers",
    "invalid_field",
    "invalid_request_problem",
    "not_found",
    "problem_for_exception",
    "problem_response",
]

log = logging.getLogger("telluric_rv.service")

PROBLEM_BASE = "https://telluric-rv.example/problems/"


class ApiProblem(Exception):
    """An error with its HTTP meaning; the handler turns it into problem+json.

    Parameters
    ----------
    status : int
        HTTP status.
    kind : str
        Short slug appended to :data:`PROBLEM_BASE` as the problem ``type``.
    title : str
        Summary of the problem type.
    detail : str
        This occurrence, with how to fix it.
    headers : mapping, optional
        Extra response headers (``Retry-After``, ``Location``).
    **extensions
        Extra members of the body (``errors``, ``limit``, ...).
    """

    def __init__(
        self,
        status: int,
        kind: str,
        title: str,
        detail: str = "",
        *,
        headers: Mapping[str, str] | None = None,
        **extensions: Any,
    ) -> None:
        super().__init__(detail or title)
        self.status = status
        self.kind = kind
        self.title = title
        self.detail = detail
        self.headers = dict(headers or {})
        self.extensions = extensions

    def body(self, instance: str | None) -> dict[str, Any]:
        return {
            "type": PROBLEM_BASE + self.kind,
            "title": self.title,
            "status": self.status,
            "detail": self.detail,
            "instance": instance,
            **self.extensions,
        }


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


def problem_response(problem: ApiProblem, instance: str | None) -> JSONResponse:
    return JSONResponse(
        problem.body(instance),
        status_code=problem.status,
        media_type=PROBLEM_MEDIA_TYPE,
        headers=problem.headers,
    )


def _loc_to_field(loc: Sequence[Any]) -> str:
    parts = list(loc)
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


def install_problem_handlers(app: FastAPI) -> None:
    """Map every error (ours, validation, routing, unexpected) to problem+json."""

    @app.exception_handler(ApiProblem)
    async def _api_problem(request: Request, exc: ApiProblem) -> JSONResponse:
        return problem_response(exc, request.url.path)

    from service.adapter import InvalidRequest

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
            # undecodable bytes (e.g. not UTF-8): the same 422 as malformed JSON
            problem = ApiProblem(
                422,
                "validation",
                "Invalid request",
                "1 invalid field(s): body",
                errors=[{"field": "body", "message": "malformed body: not UTF-8 JSON"}],
            )
            return problem_response(problem, request.url.path)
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
        problem = ApiProblem(exc.status_code, kind, title, detail, headers=exc.headers)
        return problem_response(problem, request.url.path)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        incident = uuid.uuid4().hex[:12]
        log.exception("unhandled error %s on %s %s", incident, request.method, request.url.path)
        problem = ApiProblem(
            500,
            "internal",
            "Internal server error",
            f"an unexpected error occurred; quote incident {incident} to the operators",
            incident=incident,
        )
        return problem_response(problem, request.url.path)


def invalid_request_problem(exc: Any) -> ApiProblem:
    """422 for :class:`service.adapter.InvalidRequest` (with the exceeded limit, if any)."""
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
    from concurrent.futures.process import BrokenProcessPool

    from engine.data import ProductError
    from service.jobs import JobFailure

    if isinstance(exc, JobFailure):
        if exc.kind == "data-missing":
            return ApiProblem(
                503,
                "data-missing",
                "Data products missing",
                f"{exc.message}; run `telluric-rv data build` on the server",
                product=exc.extra.get("product"),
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
        return ApiProblem(
            500,
            "simulation-failed",
            "Simulation failed",
            f"the simulation failed; quote incident {incident} to the operators",
            incident=incident,
        ).body(None)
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
    return ApiProblem(
        500,
        "simulation-failed",
        "Simulation failed",
        f"the simulation failed; quote incident {incident} to the operators",
        incident=incident,
    ).body(None)
