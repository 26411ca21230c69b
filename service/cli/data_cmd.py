"""``telluric-rv data build|status``: fetch pinned sources and build data products.

``data build`` builds every group but the downloaded ones (``ONLINE_GROUPS``: ``phoenix``),
which it builds only when named (``--only phoenix``, from ``--phoenix-url`` or
``TELLURIC_RV_PHOENIX_URL``, default the official server).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from engine.data import (
    SOURCES,
    ChecksumError,
    FetchError,
    ProductError,
    all_products,
    build_products,
    product_status,
    source_status,
)
from engine.data.products import GROUPS, ONLINE_GROUPS
from service.cli.progress import ProgressBars
from service.config import get_data_dir, phoenix_url


def register(sub: Any) -> None:
    p = sub.add_parser("data", help="fetch, verify and build the data products")
    dsub = p.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    b = dsub.add_parser("build", help="fetch pinned archives and build data products (idempotent)")
    b.add_argument("--only", choices=sorted(GROUPS), action="append",
                   help="build only this group (repeatable)")
    b.add_argument("--jobs", type=int, default=1, help="parallel builders (default 1)")
    b.add_argument("--force", action="store_true", help="rebuild even products that are current")
    b.add_argument("--phoenix-url", default=None, metavar="URL",
                   help="PHOENIX server or mirror of --only phoenix (default TELLURIC_RV_PHOENIX_URL, else "
                        "the official server)")
    b.set_defaults(func=cmd_build)
    s = dsub.add_parser("status", help="list sources and products with checksums and state")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=cmd_status)


def cmd_build(args: argparse.Namespace) -> int:
    import dataclasses

    from engine.stars.phoenix import PhoenixError

    data = get_data_dir()
    groups = args.only or [g for g in GROUPS if g not in ONLINE_GROUPS]
    url = args.phoenix_url or phoenix_url()
    products = [dataclasses.replace(p, options={**p.options, "base_url": url}) if p.group == "phoenix" else p
                for p in all_products(groups)]
    print(f"data directory: {data.root}", file=sys.stderr)
    bars = ProgressBars()
    try:
        built = build_products(products, data, jobs=max(1, args.jobs), force=args.force, progress=bars)
    except (ChecksumError, FetchError, ProductError) as exc:
        bars.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except PhoenixError as exc:
        bars.close()
        print(f"error: {exc}; point --phoenix-url or TELLURIC_RV_PHOENIX_URL at a reachable mirror "
              "(file:///path or http://host/...)", file=sys.stderr)
        return 2
    bars.close()
    print(f"{len(built)} product(s) built, {len(products) - len(built)} already current", file=sys.stderr)
    return 0


def status_document() -> dict[str, Any]:
    data = get_data_dir()
    return {
        "data_dir": str(data.root),
        "sources": [source_status(s, data) for s in SOURCES.values()],
        "products": [product_status(p, data) for p in all_products()],
    }


def cmd_status(args: argparse.Namespace) -> int:
    doc = status_document()
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"data directory: {doc['data_dir']}")
    print("sources:")
    for s in doc["sources"]:
        print(f"  {s['id']:<20} {s['state']:<11} {s['distribution']:<24} sha256:{s['sha256'][:12]}  "
              f"{s['size_bytes'] / 1e6:6.1f} MB")
    print("products:")
    notes: dict[str, list[str]] = {}
    for p in doc["products"]:
        sha = (p.get("sha256") or "")[:12]
        mark = ""
        if p.get("limitations"):
            ids = notes.setdefault(p["limitations"], [])
            ids.append(p["id"])
            mark = f"[{list(notes).index(p['limitations']) + 1}]"
        print(f"  {p['id']:<32} {p['state']:<8} {sha:<12} {mark}")
    for i, (text, ids) in enumerate(notes.items(), start=1):
        print(f"limitation [{i}] ({len(ids)} product(s)): {text}")
    return 0
