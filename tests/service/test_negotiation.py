"""Content negotiation of the tables: Accept q-values and the ?format override."""

from __future__ import annotations

import pytest
from starlette.requests import Request

from service.deps import wants_csv


def _request(accept: str | None) -> Request:
    headers = [] if accept is None else [(b"accept", accept.encode())]
    return Request({"type": "http", "method": "GET", "path": "/", "headers": headers, "query_string": b""})


@pytest.mark.parametrize(
    ("accept", "fmt", "csv"),
    [
        (None, None, False),
        ("*/*", None, False),
        ("text/csv", None, True),
        ("application/json", None, False),
        ("text/csv;q=0.5, application/json", None, False),
        ("application/json;q=0.2, text/csv;q=0.9", None, True),
        ("text/html, text/csv", None, True),
        ("text/csv", "json", False),
        (None, "csv", True),
    ],
)
def test_csv_only_when_preferred(accept: str | None, fmt: str | None, csv: bool) -> None:
    assert wants_csv(_request(accept), fmt) is csv
