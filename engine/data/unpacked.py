"""A derived, uncompressed copy of each built product, read by memory map.

The products are compressed ``.npz`` files (:func:`engine.data.store.save_arrays`): a
wavelength slice of one still inflates the whole file (the 24 telluric site-months of
a 21-order K-band span cost ~5 s of ``zlib``, for ~10% of their samples).  The first
read of a product therefore writes its arrays once, uncompressed, as ``.npy`` files

    <data root>/cache/unpacked/<product sha256>/<array>.npy + manifest.json

and every later read memory-maps them (``numpy.load(mmap_mode="r")``): a slice touches
only its own bytes.  The copy is *derived* data:

* **Content-addressed** by the sha256 its sidecar records for the ``.npz`` (checked
  against the file's bytes when the copy is written), so a rebuilt product gets a new
  copy, copies of the product's earlier builds are removed, and no simulation key
  changes (keys hold the products' sha256, never this cache).
* **Atomic**: written into a temporary folder renamed into place, the manifest (names,
  dtypes, shapes, the ``.npz``'s metadata) last; concurrent first readers each build
  and the first rename wins.
* **Checked on every open**: manifest readable and naming this sha256, every array
  present with its dtype, shape and file length.  A copy that fails (truncated,
  deleted member, garbled manifest) is removed and rebuilt from the ``.npz``; a
  missing one is rebuilt.  A data directory that cannot be written reads the ``.npz``
  as before.

Arrays come back read-only, like :func:`~engine.data.store.load_arrays`'s.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from collections.abc import Collection, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict, cast

import numpy as np
from numpy.typing import NDArray

from engine.data.store import load_arrays, read_json, sha256_file
from engine.jsontypes import JSONObject

if TYPE_CHECKING:
    from engine.data.products import ProductSidecar

__all__ = ["FORMAT", "UnpackedError", "orphaned_copies", "product_arrays", "small_pages", "unpacked_dir"]

log = logging.getLogger("telluric_rv.engine.data")


@contextmanager
def small_pages() -> Iterator[None]:
    """New numpy arrays without the transparent-huge-page hint while the block runs.

    numpy asks Linux for transparent huge pages (``madvise(MADV_HUGEPAGE)``) for every
    array of 4 MB or more.  Copying a slice of a memory-mapped product makes hundreds
    of MB of such arrays in a row (the inputs' 24 telluric site-months over 350-2500 nm:
    1.1 GB), and once the free huge pages run out, each new one waits on the kernel's
    direct compaction: loading the inputs took 2-4 s instead of 1.1 s on a 2-core VM
    (``defrag = madvise``, the common setting), the same page faults costing 10x the
    system time.  Arrays read by slices, once, gain nothing from huge pages.  A no-op
    where numpy has no such switch.  The switch is numpy's process-wide setting,
    restored on exit.
    """
    try:
        from numpy._core.multiarray import _set_madvise_hugepage  # type: ignore[attr-defined]
    except ImportError:  # pragma: no cover - numpy without the switch
        yield
        return
    previous = _set_madvise_hugepage(False)
    try:
        yield
    finally:
        _set_madvise_hugepage(previous)

#: version of the folder layout (part of the manifest: another version is rebuilt)
FORMAT = 1
#: arrays smaller than this are read into memory (a memory map costs a file handle and a page)
MMAP_MIN_BYTES = 1 << 16


#: the arrays and metadata of a product, as :func:`~engine.data.store.load_arrays` reads them
Arrays = dict[str, NDArray[np.generic]]


class ArraySpec(TypedDict):
    """One array of an unpacked copy, in its manifest."""

    dtype: str
    shape: list[int]
    file_bytes: int


class Manifest(TypedDict):
    """``manifest.json`` of an unpacked copy (written last: the copy is complete)."""

    format: int
    sha256: str
    #: the ``.npz`` it was unpacked from
    source: str
    arrays: dict[str, ArraySpec]
    #: the ``.npz``'s metadata
    meta: JSONObject


class UnpackedError(ValueError):
    """An unpacked copy that does not match its manifest (rebuilt by :func:`product_arrays`).

    ``values`` holds what did not match (the manifest's sha256, an array's name, the
    expected and actual checksums).
    """

    def __init__(self, message: str, **values: str | None) -> None:
        super().__init__(message)
        self.values = values


class _ChecksumMismatch(UnpackedError):
    """The ``.npz`` does not have the sha256 its sidecar records: no copy; its arrays as read."""

    def __init__(self, message: str, arrays: Arrays, meta: JSONObject, **values: str | None) -> None:
        super().__init__(message, **values)
        self.arrays = arrays
        self.meta = meta


def unpacked_dir(cache_root: Path, sha256: str) -> Path:
    """The folder of the unpacked copy of the product whose ``.npz`` has ``sha256``."""
    return Path(cache_root) / "unpacked" / sha256


def _open(folder: Path, sha256: str) -> tuple[Arrays, JSONObject]:
    """The arrays of an unpacked copy; raises (``OSError``, ``ValueError``) when it is unsound."""
    manifest = cast(Manifest, read_json(folder / "manifest.json"))
    if manifest.get("format") != FORMAT or manifest.get("sha256") != sha256:
        raise UnpackedError(f"{folder}: manifest of another product or format",
                            manifest=manifest.get("sha256"))
    arrays: Arrays = {}
    for name, spec in manifest["arrays"].items():
        p = folder / f"{name}.npy"
        dtype, shape = np.dtype(spec["dtype"]), tuple(spec["shape"])
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if p.stat().st_size != int(spec["file_bytes"]):
            raise UnpackedError(f"{p}: {p.stat().st_size} bytes, the manifest says {spec['file_bytes']}",
                                array=name)
        a = np.load(p, mmap_mode="r" if nbytes >= MMAP_MIN_BYTES else None, allow_pickle=False)
        if a.dtype != dtype or a.shape != shape:
            raise UnpackedError(f"{p}: {a.dtype}{a.shape}, the manifest says {dtype}{shape}", array=name)
        if isinstance(a, np.ndarray) and a.flags.writeable:
            a.setflags(write=False)
        arrays[name] = a
    return arrays, dict(manifest["meta"])


def _write(npz: Path, sha256: str, folder: Path) -> tuple[Arrays, JSONObject]:
    """Unpack ``npz`` into ``folder`` (atomically); returns the arrays read from the ``.npz``."""
    arrays, meta = load_arrays(npz)
    actual = sha256_file(npz)
    if actual != sha256:  # the sidecar does not describe this file: derive nothing from it
        raise _ChecksumMismatch(f"{npz}: sha256 {actual}, its sidecar records {sha256}; rebuild the product "
                                "(`telluric-rv data build`)", arrays, meta, expected=sha256, actual=actual)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{sha256}.", dir=folder.parent))
    try:
        spec: dict[str, ArraySpec] = {}
        for name, a in arrays.items():
            p = tmp / f"{name}.npy"
            np.save(p, a, allow_pickle=False)
            spec[name] = {"dtype": a.dtype.str, "shape": list(a.shape), "file_bytes": p.stat().st_size}
        manifest: Manifest = {"format": FORMAT, "sha256": sha256, "source": str(npz), "arrays": spec,
                              "meta": meta}
        (tmp / "manifest.json").write_text(json.dumps(manifest, sort_keys=True))
        os.chmod(tmp, 0o777 & ~_umask())
        try:
            os.rename(tmp, folder)
        except OSError:  # another process renamed its copy first
            if not (folder / "manifest.json").exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    _drop_earlier_builds(folder, npz)
    return arrays, meta


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _drop_earlier_builds(folder: Path, npz: Path) -> None:
    """Remove the unpacked copies of earlier builds of the same product file."""
    for other in folder.parent.iterdir():
        if other == folder or other.name.startswith(".") or not other.is_dir():
            continue
        try:
            if cast(Manifest, read_json(other / "manifest.json")).get("source") == str(npz):
                shutil.rmtree(other, ignore_errors=True)
        except (OSError, ValueError):
            continue


def product_arrays(npz: Path, cache_root: Path, sha256: str | None = None
                   ) -> tuple[Mapping[str, NDArray[np.generic]], JSONObject]:
    """The arrays and metadata of a built product, memory-mapped from its unpacked copy.

    Parameters
    ----------
    npz : Path
        The product file (written by :func:`~engine.data.store.save_arrays`).
    cache_root : Path
        The data directory's cache folder (``DataDir.cache``); the copy lives in
        ``<cache_root>/unpacked/<sha256>/``.
    sha256 : str, optional
        The product's sha256 (default: read from its ``<file>.json`` sidecar).

    Returns
    -------
    arrays, meta
        As :func:`engine.data.store.load_arrays` returns them (equal values; large
        arrays are read-only memory maps).  The first call for a product (or after
        its copy was deleted or found unsound) reads the ``.npz`` and writes the copy.

    A ``.npz`` whose bytes do not have the sha256 its sidecar records gets no copy (it
    is read as it is, and a warning logged), nor does a data directory that cannot be
    written.
    """
    npz = Path(npz)
    if sha256 is None:
        try:
            sha256 = cast("ProductSidecar", read_json(npz.with_name(npz.name + ".json"))).get("sha256")
        except (OSError, ValueError):
            sha256 = None
    if not sha256:  # no sidecar checksum: nothing to address a copy by
        return load_arrays(npz)
    folder = unpacked_dir(cache_root, sha256)
    if (folder / "manifest.json").exists():
        try:
            return _open(folder, sha256)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("unpacked copy %s is unsound (%s): rebuilding it from %s", folder, exc, npz)
            shutil.rmtree(folder, ignore_errors=True)
    elif folder.exists():  # a folder without its manifest (written by hand, or half deleted)
        shutil.rmtree(folder, ignore_errors=True)
    try:
        _write(npz, sha256, folder)
    except _ChecksumMismatch as exc:
        log.warning("%s: no unpacked copy made", exc)
        return exc.arrays, exc.meta
    except OSError as exc:  # a read-only or full data directory: read the .npz as it is
        log.warning("cannot write the unpacked copy of %s (%s): reading the .npz", npz, exc)
        return load_arrays(npz)
    return _open(folder, sha256)


def _folder_bytes(folder: Path) -> int:
    total = 0
    for f in folder.rglob("*"):
        try:
            total += f.stat().st_size if f.is_file() else 0
        except OSError:
            continue
    return total


def orphaned_copies(cache_root: Path, needed: Collection[str], *, now: float,
                    stale_s: float) -> list[tuple[Path, int]]:
    """Unpacked copies that no built product needs any more, with their sizes in bytes.

    ``needed`` holds the sha256 of every built product (their sidecars').  A copy is
    orphaned when its folder's sha256 is not among them (the product was deleted, or
    rebuilt and its new copy replaces this one); a temporary folder (``.<sha256>.*``)
    once it is older than ``stale_s`` (its writer died).  A copy is matched by its
    sha256 only, so a data directory moved elsewhere keeps its copies.  Used by the
    service's retention (``telluric-rv cache prune``); a removed copy is rebuilt on
    the next read of its product.
    """
    root = Path(cache_root) / "unpacked"
    if not root.is_dir():
        return []
    keep = set(needed)
    out: list[tuple[Path, int]] = []
    for folder in root.iterdir():
        if not folder.is_dir():
            continue
        if folder.name.startswith("."):
            try:
                if now - folder.stat().st_mtime > stale_s:
                    out.append((folder, _folder_bytes(folder)))
            except OSError:
                pass
        elif folder.name not in keep:
            out.append((folder, _folder_bytes(folder)))
    return out
