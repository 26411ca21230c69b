"""Pydantic v2 request/response models of the public HTTP API."""
