"""Typed HTTP client of the telluric-RV budget service (httpx, sync and async).

>>> from client import TelluricRVClient                                  # doctest: +SKIP
>>> TelluricRVClient("http://127.0.0.1:8000").budget(ranges=[{"preset": "J"}])

Imports only httpx and :mod:`api_schemas` (pydantic), never the engine.
"""

from client._async import AsyncTelluricRVClient
from client._errors import ApiError, JobFailed, JobTimeout
from client._sync import TelluricRVClient

__all__ = ["ApiError", "AsyncTelluricRVClient", "JobFailed", "JobTimeout", "TelluricRVClient"]
