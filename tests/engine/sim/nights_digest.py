"""A digest of a nights table, for the tests that pin the nights of the old code bit for bit."""

from __future__ import annotations

import hashlib

import numpy as np

from engine.sim.setup.nights import Nights

__all__ = ["nights_digest"]


def nights_digest(n: Nights) -> str:
    """sha256 over every field's name, dtype and bytes."""
    h = hashlib.sha256()
    for f in ("day", "month", "airmass", "pwv_mm", "bc_km_s", "hour_angle_h"):
        a = np.ascontiguousarray(getattr(n, f))
        h.update(f.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    return h.hexdigest()
