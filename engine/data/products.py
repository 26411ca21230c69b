"""Data products: what the engine builds from the raw sources, and how.

A :class:`Product` names the sources it needs, where its file lives under
``products/``, and a *builder*: a top-level function ``build(ctx)`` that reads the
raw sources through ``ctx.data`` and writes exactly one file at ``ctx.output`` (a
temporary path; the orchestrator renames it into place only when the builder
returns).  Builders are pure functions of the sources and their parameters, so
``--jobs N`` runs them in a process pool.

Each built product gets a JSON sidecar ``<file>.json``: the sha256 of the file, the
source pins it was built from, the engine version, the builder's parameters, and the
metadata the builder returned.  A product is *built* when its sidecar matches the
current pins and parameters; otherwise :func:`build_products` rebuilds it.  A built
file is not trusted blindly: :func:`require_product` (every read) and
:func:`build_products` re-hash it against its sidecar (once per process while its size
and modification time stay the same); a file that fails is moved aside to
``<file>.corrupt`` and reported missing, so ``data build`` rebuilds it.

A product may depend on a choice recorded in the data directory (the telluric
products' route for CH4/CO2/N2O beyond 1.8 um: PSG or fetched HITRAN lines): its
``resolve(product, data)`` returns the product as configured there (other parameters, hence
another staleness key), and every function here works on the resolved product.  A
builder may return a ``route`` entry in its metadata (how the file was made), which
``data status`` shows.

Product groups (``--only``): ``tellurics``, ``stars``, ``sites``, and ``phoenix``
(PHOENIX-ACES star spectra, downloaded: one of :data:`ONLINE_GROUPS`, which ``data
build`` builds only when named).  Each group's module exposes ``products() ->
list[Product]``; :func:`all_products` collects them.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, TypeAlias, TypedDict, cast

from engine._version import __version__
from engine.data.fetch import ensure_source, source_state
from engine.data.layout import DataDir
from engine.data.registry import SOURCES, Source
from engine.data.store import atomic_path, read_json, sha256_file, write_json_atomic

__all__ = [
    "GROUPS",
    "ONLINE_GROUPS",
    "BuildContext",
    "BuiltProduct",
    "MissingProductStatus",
    "PresentProductStatus",
    "Product",
    "ProductError",
    "ProductSidecar",
    "ProductStatus",
    "ProgressQueue",
    "SourceStatus",
    "all_products",
    "build_products",
    "product_status",
    "require_product",
    "resolve_product",
    "source_status",
    "verify_product",
]

GROUPS: dict[str, str] = {
    "tellurics": "engine.atmosphere.products",
    "stars": "engine.stars.products",
    "sites": "engine.atmosphere.climate_products",
    "phoenix": "engine.stars.phoenix_products",
}
#: groups whose builders download (no pinned archive): built when asked for by name
#: (``data build --only phoenix``) or by a configuration that reads them, never by default
ONLINE_GROUPS: tuple[str, ...] = ("phoenix",)

#: progress(product_id, fraction 0..1, message)
Progress = Callable[[str, float, str], None]


class ProductError(RuntimeError):
    """A data product is missing, stale or failed to build; says how to fix it."""

    def __init__(self, product_id: str, message: str) -> None:
        super().__init__(f"data product {product_id!r}: {message}")
        self.product_id = product_id
        self.message = message

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # picklable across worker processes
        return (type(self), (self.product_id, self.message))


class ProductSidecar(TypedDict):
    """A built product's ``<file>.json`` sidecar, as :func:`build_products` writes it."""

    id: str
    #: :meth:`Product.key` at build time: the product is built while it still matches
    key: str
    sha256: str
    #: source id -> the pinned sha256 it was built from
    sources: dict[str, str]
    params: dict[str, object]
    engine_version: str
    built_at: str
    build_seconds: float
    #: the metadata the builder returned (its own ``TypedDict``; ``route``: how it was made)
    meta: Mapping[str, object]


class _ProductInfo(TypedDict):
    id: str
    group: str
    path: str
    sources: list[str]
    description: str
    limitations: str


class MissingProductStatus(_ProductInfo):
    """The status of a product without its file or sidecar (:func:`product_status`)."""

    state: Literal["missing"]


class _Route(TypedDict, total=False):
    #: the builder's ``route`` entry, as its sidecar holds it (absent: none recorded)
    route: object


class PresentProductStatus(_ProductInfo, _Route):
    """The status of a product with its file and sidecar (:func:`product_status`).

    ``built`` while its sidecar's key matches :meth:`Product.key`, else ``stale``.
    """

    state: Literal["built", "stale"]
    sha256: str | None
    size_bytes: int
    built_at: str | None
    engine_version: str | None


#: one product's state for ``data status``: :func:`product_status`
ProductStatus: TypeAlias = MissingProductStatus | PresentProductStatus


class SourceStatus(TypedDict):
    """One pinned source's state for ``data status`` (:func:`source_status`)."""

    id: str
    distribution: str
    filename: str
    sha256: str
    size_bytes: int
    #: ``extracted``, ``downloaded`` or ``missing``
    state: str
    description: str
    citation: str
    limitations: str


class BuiltProduct(TypedDict):
    """A product :func:`build_products` built: its id and the sha256 of its file."""

    id: str
    sha256: str


class ProgressQueue(Protocol):
    """Where a builder's progress goes: a manager's queue across processes, or a forwarder."""

    def put(self, item: tuple[str, float, str], /) -> None: ...


@dataclass(frozen=True)
class BuildContext:
    """What a builder gets: the data directory, its output path, parameters, progress."""

    data: DataDir
    output: Path
    params: Mapping[str, Any]
    report: Callable[[float, str], None]


@dataclass(frozen=True)
class Product:
    """One buildable data product.

    Parameters
    ----------
    id : str
        Unique id, e.g. ``"tellurics/kitt_peak/03"``; also the default file stem.
    group : str
        One of :data:`GROUPS`.
    relpath : str
        File path under ``products/``.
    sources : tuple of str
        Source ids (see :mod:`engine.data.registry`) the builder reads.
    builder : callable
        Top-level function ``builder(ctx: BuildContext) -> dict`` writing ``ctx.output``
        and returning JSON-serialisable metadata for the sidecar.
    params : dict
        JSON-serialisable parameters; part of the staleness key.
    description : str
        One line for ``data status``.
    limitations : str
        What the product lacks (reported by ``data status``).
    resolve : callable, optional
        Top-level function ``resolve(product, data) -> Product``: the product as the data
        directory configures it (see the module docstring); ``None``: as declared.
    options : dict
        Execution options the builder also receives in ``ctx.params`` (a download
        mirror, a timeout) that never change what it writes: not part of the key.
    """

    id: str
    group: str
    relpath: str
    sources: tuple[str, ...]
    builder: Callable[[BuildContext], Mapping[str, object]]
    params: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    limitations: str = ""
    resolve: Callable[[Product, DataDir], Product] | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    def key(self) -> str:
        """Staleness key: source pins, parameters and the builder's identity."""
        blob = json.dumps(
            {
                "sources": {s: SOURCES[s].sha256 for s in self.sources},
                "params": self.params,
                "builder": f"{self.builder.__module__}.{self.builder.__qualname__}",
            },
            sort_keys=True,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def all_products(only: Sequence[str] | None = None) -> list[Product]:
    """Every registered product, optionally restricted to some groups."""
    groups = list(only) if only else list(GROUPS)
    unknown = [g for g in groups if g not in GROUPS]
    if unknown:
        raise ValueError(f"unknown product group(s) {unknown}; choose from {sorted(GROUPS)}")
    out: list[Product] = []
    for g in groups:
        module = importlib.import_module(GROUPS[g])
        out.extend(module.products())
    return out


def resolve_product(product: Product, data: DataDir) -> Product:
    """The product as ``data`` configures it (``product.resolve``), else itself."""
    return product if product.resolve is None else product.resolve(product, data)


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def product_status(product: Product, data: DataDir) -> ProductStatus:
    """State of one product: ``built``, ``stale`` or ``missing``, with its sidecar."""
    product = resolve_product(product, data)
    path = data.product(product.relpath)
    side = _sidecar(path)
    info: _ProductInfo = {
        "id": product.id,
        "group": product.group,
        "path": str(path),
        "sources": list(product.sources),
        "description": product.description,
        "limitations": product.limitations,
    }
    if not (path.exists() and side.exists()):
        return {**info, "state": "missing"}
    meta = cast(ProductSidecar, read_json(side))
    state: Literal["built", "stale"] = "built" if meta.get("key") == product.key() else "stale"
    route = (meta.get("meta") or {}).get("route")
    recorded: _Route = {"route": route} if route is not None else {}
    return {
        **info,
        **recorded,
        "state": state,
        "sha256": meta.get("sha256"),
        "size_bytes": path.stat().st_size,
        "built_at": meta.get("built_at"),
        "engine_version": meta.get("engine_version"),
    }


#: (path, size, mtime_ns) of files whose sha256 matched their sidecar in this process
_VERIFIED: set[tuple[str, int, int]] = set()


def verify_product(product: Product, data: DataDir) -> bool:
    """Whether a built product's file still has the sha256 its sidecar recorded.

    A file that does not is moved aside (``<file>.corrupt``, its sidecar too), so the
    product reads as ``missing`` and :func:`build_products` rebuilds it.  The hash is
    computed once per process per (size, modification time) of the file.
    """
    product = resolve_product(product, data)
    path = data.product(product.relpath)
    side = _sidecar(path)
    try:
        st = path.stat()
        expected = cast(ProductSidecar, read_json(side)).get("sha256")
    except (OSError, ValueError):
        return False
    stamp = (str(path), st.st_size, st.st_mtime_ns)
    if stamp in _VERIFIED:
        return True
    if expected and sha256_file(path) == expected:
        _VERIFIED.add(stamp)
        return True
    for f in (path, side):
        try:
            f.replace(f.with_name(f.name + ".corrupt"))
        except OSError:
            pass
    return False


def source_status(source: Source, data: DataDir) -> SourceStatus:
    """State of one pinned source, for ``data status``."""
    return {
        "id": source.id,
        "distribution": source.requirement,
        "filename": source.filename,
        "sha256": source.sha256,
        "size_bytes": source.size_bytes,
        "state": source_state(source, data),
        "description": source.description,
        "citation": source.citation,
        "limitations": source.limitations,
    }


def require_product(product: Product, data: DataDir) -> Path:
    """Path of a built, current product, or :class:`ProductError` saying how to build it."""
    product = resolve_product(product, data)
    st = product_status(product, data)
    if st["state"] != "built":
        raise ProductError(
            product.id,
            f"is {st['state']} in {data.root}; run `telluric-rv data build --only {product.group}`",
        )
    if not verify_product(product, data):
        raise ProductError(
            product.id,
            f"failed its sha256 check (moved aside to {product.relpath}.corrupt); run "
            f"`telluric-rv data build --only {product.group}` to rebuild it",
        )
    return data.product(product.relpath)


def _run_builder(product: Product, data: DataDir, queue: ProgressQueue | None) -> BuiltProduct:
    """Build one product (runs in a worker process when ``--jobs`` > 1)."""

    def report(fraction: float, message: str) -> None:
        if queue is not None:
            queue.put((product.id, fraction, message))

    for sid in product.sources:
        ensure_source(SOURCES[sid], data, lambda f, m: report(0.0, m))
    final = data.product(product.relpath)
    t0 = time.perf_counter()
    with atomic_path(final, suffix=final.suffix) as tmp:
        ctx = BuildContext(data=data, output=tmp, params={**product.options, **product.params}, report=report)
        meta = dict(product.builder(ctx) or {})
        if not tmp.exists() or tmp.stat().st_size == 0:
            raise ProductError(product.id, f"builder {product.builder.__qualname__} wrote no output")
        digest = sha256_file(tmp)
    sidecar: ProductSidecar = {
        "id": product.id,
        "key": product.key(),
        "sha256": digest,
        "sources": {s: SOURCES[s].sha256 for s in product.sources},
        "params": dict(product.params),
        "engine_version": __version__,
        "built_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "build_seconds": round(time.perf_counter() - t0, 3),
        "meta": meta,
    }
    write_json_atomic(_sidecar(final), sidecar)
    report(1.0, "built")
    return {"id": product.id, "sha256": digest}


def build_products(
    products: Sequence[Product],
    data: DataDir,
    *,
    jobs: int = 1,
    force: bool = False,
    progress: Progress | None = None,
) -> list[BuiltProduct]:
    """Build every product that is missing or stale; idempotent.

    Sources are fetched first (serially: downloads are I/O-bound and share the
    cache), then builders run, ``jobs`` at a time in worker processes.

    Returns
    -------
    list of dict
        ``{"id", "sha256"}`` for each product built in this call.
    """
    products = [resolve_product(p, data) for p in products]
    todo = [
        p
        for p in products
        if force or product_status(p, data)["state"] != "built" or not verify_product(p, data)
    ]
    needed = sorted({s for p in todo for s in p.sources})
    for sid in needed:
        ensure_source(SOURCES[sid], data, functools.partial(_forward, progress, f"source:{sid}"))
    if jobs <= 1:
        queue = _DirectQueue(progress)
        return [_run_builder(p, data, queue) for p in todo]
    import multiprocessing as mp

    built: list[BuiltProduct] = []
    with mp.Manager() as manager, ProcessPoolExecutor(max_workers=jobs) as pool:
        q = manager.Queue()
        pending: set[Future[BuiltProduct]] = {pool.submit(_run_builder, p, data, q) for p in todo}
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            while not q.empty():
                pid, frac, msg = q.get()
                if progress:
                    progress(pid, frac, msg)
            built.extend(f.result() for f in done)
    return built


def _forward(progress: Progress | None, pid: str, fraction: float, message: str) -> None:
    """``progress(pid, fraction, message)`` if there is a callback (a source's progress)."""
    if progress:
        progress(pid, fraction, message)


class _DirectQueue:
    """A queue stand-in that forwards progress immediately (serial builds)."""

    def __init__(self, progress: Progress | None) -> None:
        self._progress = progress

    def put(self, item: tuple[str, float, str]) -> None:
        if self._progress:
            self._progress(*item)
