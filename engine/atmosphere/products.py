"""Data products of this group (see :mod:`engine.data.products`)."""

from __future__ import annotations

from engine.data.products import Product


def products() -> list[Product]:
    """The products this group builds."""
    return []
