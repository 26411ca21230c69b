"""Pinned data sources, fetching, and the build of the engine's data products."""

from engine.data.fetch import ChecksumError, FetchError, ensure_source, fetch_archive, raw_member
from engine.data.layout import DataDir
from engine.data.products import (
    BuildContext,
    Product,
    ProductError,
    all_products,
    build_products,
    product_status,
    require_product,
    source_status,
)
from engine.data.registry import SOURCES, Source, get_source
from engine.data.store import load_arrays, save_arrays

__all__ = [
    "SOURCES",
    "BuildContext",
    "ChecksumError",
    "DataDir",
    "FetchError",
    "Product",
    "ProductError",
    "Source",
    "all_products",
    "build_products",
    "ensure_source",
    "fetch_archive",
    "get_source",
    "load_arrays",
    "product_status",
    "raw_member",
    "require_product",
    "save_arrays",
    "source_status",
]
