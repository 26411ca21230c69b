"""OpenAPI fragments shared by the routers."""

from __future__ import annotations

from typing import Any

from api_schemas import PROBLEM_MEDIA_TYPE

__all__ = ["problem_responses"]

_PROBLEM_CONTENT = {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}}
_DESCRIPTIONS = {
    404: "unknown resource",
    409: "request conflicts with the resource's state",
    413: "request body too large (the body names the limit)",
    422: "invalid request: `errors` names each failing field",
    500: "unexpected error (detail only in the server log)",
    503: "not ready: data products missing (Retry-After)",
}


def problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries documenting problem+json answers for ``codes``."""
    return {code: {"description": _DESCRIPTIONS[code], "content": _PROBLEM_CONTENT} for code in codes}
