"""Typed dependencies of the routes (the lifespan's state, content negotiation)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from service.state import ServiceState

__all__ = ["StateDep", "get_state", "wants_csv"]


async def get_state(request: Request) -> ServiceState:
    """The :class:`ServiceState` the lifespan opened (async: no threadpool hop per request)."""
    return request.app.state.svc  # type: ignore[no-any-return]


StateDep = Annotated[ServiceState, Depends(get_state)]


def wants_csv(request: Request, fmt: str | None = None) -> bool:
    """CSV when ``?format=csv`` or when ``Accept`` prefers ``text/csv`` over JSON."""
    if fmt is not None:
        return fmt == "csv"
    accept = request.headers.get("accept", "")
    best, best_q = "application/json", -1.0
    for part in accept.split(","):
        media, _, params = part.strip().partition(";")
        q = 1.0
        for p in params.split(";"):
            k, _, v = p.strip().partition("=")
            if k == "q":
                try:
                    q = float(v)
                except ValueError:
                    q = 0.0
        if media.strip() in ("text/csv", "application/json") and q > best_q:
            best, best_q = media.strip(), q
    return best == "text/csv"
