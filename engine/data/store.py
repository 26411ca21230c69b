"""Atomic, compressed array storage with a JSON sidecar of metadata.

Writes go to a temporary file in the destination folder and are moved into place
with :func:`os.replace`, so an interrupted write never leaves a half-written file.
Arrays come back read-only: cached products are shared, never mutated.  Files get the
mode a plain ``open()`` would give them (``0o666`` less the umask), not the ``0o600`` of
:func:`tempfile.mkstemp`, so a data directory shared by a group works.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from engine.jsontypes import JSONObject, JSONValue

__all__ = [
    "atomic_path",
    "load_arrays",
    "read_json",
    "save_arrays",
    "sha256_file",
    "write_json_atomic",
]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: the process umask, read once at import (``os.umask`` can only be read by setting it)
_UMASK = _umask()


@contextlib.contextmanager
def atomic_path(final: Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``final``; rename onto ``final`` on success."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix or ".tmp", dir=final.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if tmp_path.exists():
            os.chmod(tmp_path, 0o666 & ~_UMASK)
        os.replace(tmp_path, final)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def save_arrays(path: Path, arrays: Mapping[str, NDArray[np.generic]], meta: Mapping[str, object]) -> None:
    """Write ``arrays`` to a compressed ``.npz`` and ``meta`` into it as JSON, atomically."""
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    payload["__meta__"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    with atomic_path(Path(path), suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            # allow_pickle=False: an object array fails here, not later in load_arrays
            np.savez_compressed(fh, allow_pickle=False, **payload)


def load_arrays(path: Path) -> tuple[dict[str, NDArray[np.generic]], JSONObject]:
    """Read a file written by :func:`save_arrays`; arrays are read-only.

    The metadata is the JSON object :func:`save_arrays` wrote; its reader states the
    shape it expects (the product's ``TypedDict``).
    """
    # our own file handle: closed even when numpy fails on a damaged file
    meta: JSONObject
    with open(Path(path), "rb") as fh, np.load(fh, allow_pickle=False) as npz:
        arrays: dict[str, NDArray[np.generic]] = {k: npz[k] for k in npz.files if k != "__meta__"}
        meta = json.loads(bytes(npz["__meta__"]).decode()) if "__meta__" in npz.files else {}
    for a in arrays.values():
        a.setflags(write=False)
    return arrays, meta


def write_json_atomic(path: Path, obj: object) -> None:
    with atomic_path(Path(path), suffix=".json") as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))


def read_json(path: Path) -> JSONValue:
    """The JSON value in the file at ``path`` (its reader states the shape it expects)."""
    value: JSONValue = json.loads(Path(path).read_text())
    return value


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()
