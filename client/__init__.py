"""Typed HTTP client for the telluric-RV budget service."""
