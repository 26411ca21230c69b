"""RFC 9457 problem details, the body of every error response."""

from __future__ import annotations

from typing import Any

from pydantic import ConfigDict, Field

from api_schemas._base import StrictModel

__all__ = ["PROBLEM_MEDIA_TYPE", "FieldError", "Problem"]

PROBLEM_MEDIA_TYPE = "application/problem+json"


class FieldError(StrictModel):
    field: str = Field(description="dotted path of the failing field in the request, e.g. nights.n_nights")
    message: str


class Problem(StrictModel):
    """``{type, title, status, detail, instance}`` plus extensions (``errors``, ``limit``, ...)."""

    model_config = ConfigDict(
        extra="allow",
        json_schema_extra={
            "examples": [
                {
                    "type": "https://telluric-rv.example/problems/validation",
                    "title": "Invalid request",
                    "status": 422,
                    "detail": "1 invalid field: nights.n_nights",
                    "instance": "/v1/budgets",
                    "errors": [
                        {"field": "nights.n_nights", "message": "Input should be less than or equal to 365"}
                    ],
                }
            ]
        },
    )

    type: str = "about:blank"
    title: str
    status: int = Field(ge=400, le=599)
    detail: str = ""
    instance: str | None = None
    errors: list[FieldError] | None = None

    def extension(self, name: str) -> Any:
        return (self.model_extra or {}).get(name)
