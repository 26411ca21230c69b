"""Content-addressed, atomic on-disk cache of simulation results, per order and whole.

Two levels, one folder:

- ``<root>/orders/<order key>.npz``: one order's result over all nights
  (:class:`OrderCache`).  The order key (:meth:`SimulationConfig.order_key`) holds exactly
  what determines that order: the physics without the coverage, the order's own edges,
  the data checksums and the engine version.  Any design that shares an order with an
  earlier request, study or CLI run reuses it; ``<root>/orders/nights-<key>.npz`` holds
  the nights every order of a physics shares.
- ``<root>/<key>.npz``: a whole simulation (:class:`ResultCache`), keyed by
  :meth:`SimulationConfig.key`; written when every order of a configuration was asked
  for, read first: whole files written before the order level existed stay readable
  and are never recomputed (they do not seed other designs' orders).

Files are compressed npz written by :func:`engine.data.store.save_arrays` (temporary
file + rename, so readers never see a partial file); arrays come back read-only.  An
order being computed is locked (``fcntl.flock`` on ``<root>/orders/locks/<key>``), so
concurrent processes that need the same order compute it once; a lock dies with its
process.

An entry that cannot be read back (truncated, overwritten, written by an incompatible
version) is moved aside to ``<file>.corrupt`` and reported through the cache's
``on_corrupt`` callback; the lookup is then a miss, so the result is recomputed
instead of failing forever.  A hit refreshes the file's modification time (the last
use, which ``telluric-rv cache prune`` drops oldest first).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import re
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NotRequired, TypedDict, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from engine.data.store import load_arrays, read_json, save_arrays, write_json_atomic
from engine.jsontypes import JSONObject, JSONValue
from engine.sim.config import SimulationConfig
from engine.sim.execution.task import OrderResult
from engine.sim.result import FloatArray, SimulationResult
from engine.sim.setup.nights import Nights

__all__ = ["CORRUPT_ERRORS", "CorruptHook", "OrderCache", "ResultCache"]

#: what reading a damaged ``.npz`` raises (numpy, zipfile, zlib, json, a missing member or field)
CORRUPT_ERRORS: tuple[type[BaseException], ...] = (
    zipfile.BadZipFile, EOFError, ValueError, KeyError, TypeError, OSError, zlib.error, json.JSONDecodeError,
)

#: ``on_corrupt(path, moved_to, error)``
CorruptHook = Callable[[Path, Path, BaseException], None]
#: the arrays of an entry, as :func:`~engine.data.store.load_arrays` reads them
Arrays = Mapping[str, NDArray[np.generic]]
_T = TypeVar("_T")


class _ResultMeta(TypedDict):
    """The metadata of a whole simulation's entry ``<key>.npz``."""

    key: str
    #: :meth:`SimulationConfig.physics`
    config: JSONObject
    methods: list[str]
    provenance: NotRequired[dict[str, object]]
    warnings: NotRequired[list[str]]


class _Manifest(TypedDict):
    """``<key>.json``: what a simulation key stands for (:meth:`ResultCache.put_manifest`)."""

    key: str
    config: JSONObject
    #: the data checksums of the key
    data: dict[str, str]


class _OrderMeta(TypedDict):
    """The metadata of a per-order entry: the fields of an order result that are no arrays."""

    #: mapping field -> its non-array entries (its arrays are stored as ``<field>__<key>``)
    maps: dict[str, dict[str, JSONValue]]
    scalars: dict[str, JSONValue]
    #: ``OrderResult.issues`` as lists
    issues: NotRequired[list[list[str | int]]]


class _NightsMeta(TypedDict):
    #: the description of the inputs the nights came from
    inputs: str


def _quarantine(p: Path, error: BaseException, on_corrupt: CorruptHook | None) -> Path | None:
    """Move an unreadable entry aside to ``<file>.corrupt``; returns where (None: already gone)."""
    aside = p.with_name(p.name + ".corrupt")
    try:
        os.replace(p, aside)
    except FileNotFoundError:
        return None
    if on_corrupt is not None:
        on_corrupt(p, aside, error)
    return aside


def _read(p: Path, on_corrupt: CorruptHook | None, build: Callable[[Arrays, JSONObject], _T]) -> _T | None:
    """``build(arrays, meta)`` of the entry at ``p``; ``None`` when absent or corrupt (moved aside)."""
    if not p.exists():
        return None
    try:
        arrays, meta = load_arrays(p)
        value = build(arrays, meta)
    except FileNotFoundError:  # removed concurrently (prune, another reader's quarantine)
        return None
    except CORRUPT_ERRORS as exc:
        _quarantine(p, exc, on_corrupt)
        return None
    try:
        os.utime(p)
    except OSError:  # a read-only shared cache
        pass
    return value

_KEY = re.compile(r"^[0-9a-f]{8,64}$")
#: the per-order and per-night arrays of a result (stored under their names)
_FIELDS = ("order_min_nm", "order_max_nm", "order_center_nm", "photon_sigma_snr1_m_s",
           "night_day", "night_month", "airmass", "pwv_mm", "bc_km_s")


class ResultCache:
    """Simulation results keyed by their content address.

    Parameters
    ----------
    root : Path
        Folder of the cache (e.g. ``DataDir.cache``); created on first write.
    on_corrupt : callable, optional
        ``on_corrupt(path, moved_to, error)``, called after an unreadable entry (whole or
        per order) was moved aside (the service logs it; the engine itself prints nothing).
    """

    def __init__(self, root: Path, on_corrupt: CorruptHook | None = None) -> None:
        self.root = Path(root)
        self.on_corrupt = on_corrupt
        self.orders = OrderCache(self.root / "orders", on_corrupt=on_corrupt)

    def path(self, key: str) -> Path:
        """File of a key (the key is validated: hex digits only)."""
        if not _KEY.match(key):
            raise ValueError(f"key={key!r}: not a simulation key (8-64 lowercase hex digits)")
        return self.root / f"{key}.npz"

    def contains(self, key: str) -> bool:
        return self.path(key).exists()

    def get(self, key: str) -> SimulationResult | None:
        """The cached result of ``key``, or None (also when the entry was corrupt: moved aside)."""
        p = self.path(key)
        result = _read(p, self.on_corrupt, self._result)
        if result is not None and result.key != key:
            _quarantine(p, ValueError(f"entry holds key {result.key}, not {key}"), self.on_corrupt)
            return None
        return result

    def quarantine(self, key: str, error: BaseException) -> Path | None:
        """Move the entry of ``key`` aside to ``<key>.npz.corrupt``; returns where (None: already gone)."""
        return _quarantine(self.path(key), error, self.on_corrupt)

    @staticmethod
    def _result(arrays: Arrays, stored: JSONObject) -> SimulationResult:
        meta = cast(_ResultMeta, stored)
        # every array of the entry is float64 but the nights' day and month (int64) and extras
        floats = cast(Mapping[str, FloatArray], arrays)
        rv = {m: floats[f"rv__{m}"] for m in meta["methods"]}
        extras = {k[len("extra__"):]: v for k, v in arrays.items() if k.startswith("extra__")}
        config = SimulationConfig.from_physics(meta["config"])
        # per-order RMS stored with the result: the first range query needs no pass over nights
        memo = {(m, config.rms_about): floats[f"rms__{m}"] for m in meta["methods"] if f"rms__{m}" in arrays}
        return SimulationResult(
            config=config, key=str(meta["key"]),
            order_min_nm=floats["order_min_nm"], order_max_nm=floats["order_max_nm"],
            order_center_nm=floats["order_center_nm"], photon_sigma_snr1_m_s=floats["photon_sigma_snr1_m_s"],
            night_day=cast(NDArray[np.int64], arrays["night_day"]),
            night_month=cast(NDArray[np.int64], arrays["night_month"]), airmass=floats["airmass"],
            pwv_mm=floats["pwv_mm"], bc_km_s=floats["bc_km_s"], rv_m_s=rv, extras=extras,
            provenance=meta.get("provenance", {}), warnings=tuple(meta.get("warnings", ())), _memo=memo,
        )

    def put(self, result: SimulationResult) -> Path:
        """Store a result atomically; returns its path."""
        p = self.path(result.key)
        arrays: dict[str, NDArray[np.generic]] = {f: np.asarray(getattr(result, f)) for f in _FIELDS}
        arrays.update({f"rv__{m}": np.asarray(v) for m, v in result.rv_m_s.items()})
        arrays.update({f"extra__{k}": np.asarray(v) for k, v in result.extras.items()})
        arrays.update({f"rms__{m}": np.asarray(result.rms_m_s(m)) for m in result.rv_m_s})
        meta: _ResultMeta = {
            "key": result.key,
            "config": result.config.physics(),
            "methods": list(result.rv_m_s),
            "provenance": dict(result.provenance),
            "warnings": list(result.warnings),
        }
        save_arrays(p, arrays, meta)
        return p

    def put_manifest(self, config: SimulationConfig, checksums: Mapping[str, str]) -> None:
        """Record what a simulation key stands for, so its computed orders can be assembled."""
        key = config.key(checksums)
        path = self.root / f"{key}.json"
        if not path.exists():
            manifest: _Manifest = {"key": key, "config": config.physics(), "data": dict(checksums)}
            write_json_atomic(path, manifest)

    def manifest(self, key: str) -> tuple[SimulationConfig, dict[str, str]] | None:
        """The configuration and data checksums of ``key`` (from :meth:`put_manifest`), or None."""
        path = self.path(key).with_suffix(".json")
        if not path.exists():
            return None
        doc = cast(_Manifest, read_json(path))
        return SimulationConfig.from_physics(doc["config"]), dict(doc["data"])


_NIGHT_FIELDS = tuple(f.name for f in dataclasses.fields(Nights))


def _order_arrays(r: OrderResult) -> tuple[dict[str, NDArray[np.generic]], _OrderMeta]:
    """An order result as npz arrays + JSON meta (every field, by its kind)."""
    arrays: dict[str, NDArray[np.generic]] = {}
    meta: _OrderMeta = {"maps": {}, "scalars": {}}
    for f in dataclasses.fields(r):
        if f.name == "index":
            continue
        v = getattr(r, f.name)
        if isinstance(v, np.ndarray):
            arrays[f.name] = v
        elif isinstance(v, Mapping):
            meta["maps"][f.name] = {}
            for k, x in v.items():
                if isinstance(x, np.ndarray):
                    arrays[f"{f.name}__{k}"] = x
                else:
                    meta["maps"][f.name][k] = x.item() if hasattr(x, "item") else x
        elif f.name == "issues":
            meta["issues"] = [list(i) for i in v]
        else:
            meta["scalars"][f.name] = v.item() if hasattr(v, "item") else v
    return arrays, meta


def _order_from(index: int, arrays: Arrays, stored: JSONObject) -> OrderResult:
    meta = cast(_OrderMeta, stored)
    # the fields' values as stored: OrderResult's own types (checked by the tests' round trips)
    kw: dict[str, Any] = {"index": index}
    for f in dataclasses.fields(OrderResult):
        if f.name in arrays:
            kw[f.name] = arrays[f.name]
        elif f.name in meta["maps"]:
            m: dict[str, object] = dict(meta["maps"][f.name])
            prefix = f"{f.name}__"
            m.update({k[len(prefix):]: a for k, a in arrays.items() if k.startswith(prefix)})
            kw[f.name] = m
        elif f.name in meta["scalars"]:
            kw[f.name] = meta["scalars"][f.name]
    kw["issues"] = tuple(tuple(i) for i in meta.get("issues", ()))
    return OrderResult(**kw)


def _nights_from(arrays: Arrays, stored: JSONObject) -> tuple[Nights, str]:
    """The nights of an entry (days and months int64, the rest float64) and their inputs' description."""
    days = cast(Mapping[str, NDArray[np.int64]], arrays)
    floats = cast(Mapping[str, FloatArray], arrays)
    nights = Nights(day=days["day"], month=days["month"], airmass=floats["airmass"], pwv_mm=floats["pwv_mm"],
                    bc_km_s=floats["bc_km_s"], hour_angle_h=floats["hour_angle_h"])
    return nights, str(cast(_NightsMeta, stored).get("inputs", ""))


class OrderCache:
    """Per-order results and shared nights, keyed by content; with cross-process locks.

    Parameters
    ----------
    root : Path
        Folder of the entries (``<ResultCache root>/orders``); created on first write.
    on_corrupt : callable, optional
        As for :class:`ResultCache`.
    """

    def __init__(self, root: Path, on_corrupt: CorruptHook | None = None) -> None:
        self.root = Path(root)
        self.on_corrupt = on_corrupt

    def path(self, key: str) -> Path:
        if not _KEY.match(key):
            raise ValueError(f"key={key!r}: not an order key (8-64 lowercase hex digits)")
        return self.root / f"{key}.npz"

    def contains(self, key: str) -> bool:
        return self.path(key).exists()

    def get(self, key: str, index: int) -> OrderResult | None:
        """The cached order ``key``, labelled as order ``index`` of the asking configuration."""
        return _read(
            self.path(key), self.on_corrupt, lambda arrays, meta: _order_from(index, arrays, meta)
        )

    def put(self, key: str, result: OrderResult) -> None:
        arrays, meta = _order_arrays(result)
        save_arrays(self.path(key), arrays, meta)

    def get_nights(self, key: str) -> tuple[Nights, str] | None:
        """The shared nights of a physics and the description of the inputs they came from."""
        if not _KEY.match(key):
            return None
        return _read(
            self.root / f"nights-{key}.npz",
            self.on_corrupt,
            _nights_from,
        )

    def put_nights(self, key: str, nights: Nights, description: str) -> None:
        if not _KEY.match(key):
            raise ValueError(f"key={key!r}: not a nights key")
        arrays = {f: np.asarray(getattr(nights, f)) for f in _NIGHT_FIELDS}
        stored: _NightsMeta = {"inputs": description}
        save_arrays(self.root / f"nights-{key}.npz", arrays, stored)

    @contextlib.contextmanager
    def claim(self, keys: Sequence[str]) -> Iterator[list[str]]:
        """Lock the keys no other process holds; yields those claimed (released on exit)."""
        locks = self.root / "locks"
        locks.mkdir(parents=True, exist_ok=True)
        held: list[tuple[str, IO[bytes]]] = []
        try:
            for k in keys:
                fh = open(locks / k, "ab")
                try:
                    fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    fh.close()
                    continue
                held.append((k, fh))
            yield [k for k, _ in held]
        finally:
            for _, held_fh in held:
                fcntl.flock(held_fh.fileno(), fcntl.LOCK_UN)
                held_fh.close()

    def wait(self, key: str) -> None:
        """Block until no process holds ``key``'s lock."""
        locks = self.root / "locks"
        locks.mkdir(parents=True, exist_ok=True)
        with open(locks / key, "ab") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH)
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


