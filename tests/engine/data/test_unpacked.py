"""The unpacked, memory-mapped copy of a built product (engine.data.unpacked)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from engine.data.store import load_arrays, save_arrays, sha256_file
from engine.data.unpacked import FORMAT, product_arrays, unpacked_dir


def _product(folder: Path, name: str = "p.npz", seed: int = 0) -> tuple[Path, str]:
    """A product file (save_arrays) with the sidecar a build writes (its sha256)."""
    rng = np.random.default_rng(seed)
    path = folder / "products" / name
    save_arrays(path, {"tau_h2o": rng.random(40_000).astype(np.float32), "flux": rng.random(30_000),
                       "grid_start": np.int64(123), "small": np.arange(5)}, {"pwv_ref_mm": 4.0, "seed": seed})
    sha = sha256_file(path)
    path.with_name(path.name + ".json").write_text(json.dumps({"sha256": sha}))
    return path, sha


def _equal(a, b) -> None:  # type: ignore[no-untyped-def]
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert not a[k].flags.writeable


def test_memory_mapped_read_equals_the_npz_read(tmp_path: Path) -> None:
    path, sha = _product(tmp_path)
    ref, ref_meta = load_arrays(path)
    first, meta1 = product_arrays(path, tmp_path / "cache")  # writes the copy
    folder = unpacked_dir(tmp_path / "cache", sha)
    assert (folder / "manifest.json").exists() and (folder / "tau_h2o.npy").exists()
    again, meta2 = product_arrays(path, tmp_path / "cache")  # reads it
    assert isinstance(again["tau_h2o"], np.memmap)  # large arrays: memory-mapped
    assert not isinstance(again["small"], np.memmap)
    _equal(first, ref)
    _equal(again, ref)
    assert meta1 == meta2 == ref_meta
    np.testing.assert_array_equal(again["tau_h2o"][1000:2000], ref["tau_h2o"][1000:2000])


def test_deleted_copy_is_rebuilt(tmp_path: Path) -> None:
    path, sha = _product(tmp_path)
    product_arrays(path, tmp_path / "cache")
    folder = unpacked_dir(tmp_path / "cache", sha)
    (folder / "flux.npy").unlink()  # one member gone
    got, _ = product_arrays(path, tmp_path / "cache")
    _equal(got, load_arrays(path)[0])
    assert (folder / "flux.npy").exists()
    import shutil

    shutil.rmtree(folder)  # the whole copy gone
    got, _ = product_arrays(path, tmp_path / "cache")
    _equal(got, load_arrays(path)[0])
    assert (folder / "manifest.json").exists()


@pytest.mark.parametrize("damage", ["truncate", "manifest", "shape", "other-product"])
def test_corrupt_copy_is_refused_and_rebuilt(tmp_path: Path, damage: str,
                                             caplog: pytest.LogCaptureFixture) -> None:
    path, sha = _product(tmp_path)
    product_arrays(path, tmp_path / "cache")
    folder = unpacked_dir(tmp_path / "cache", sha)
    if damage == "truncate":
        data = (folder / "tau_h2o.npy").read_bytes()
        (folder / "tau_h2o.npy").write_bytes(data[: len(data) // 2])
    elif damage == "manifest":
        (folder / "manifest.json").write_text("{not json")
    elif damage == "shape":
        np.save(folder / "flux.npy", np.zeros(10))
    else:
        m = json.loads((folder / "manifest.json").read_text())
        m["sha256"] = "0" * 64
        (folder / "manifest.json").write_text(json.dumps(m))
    with caplog.at_level(logging.WARNING, logger="telluric_rv.engine.data"):
        got, meta = product_arrays(path, tmp_path / "cache")
    assert "unsound" in caplog.text
    ref, ref_meta = load_arrays(path)
    _equal(got, ref)
    assert meta == ref_meta
    assert json.loads((folder / "manifest.json").read_text())["sha256"] == sha  # rebuilt in place


def test_copy_is_addressed_by_the_product_sha256_and_earlier_builds_go(tmp_path: Path) -> None:
    path, sha1 = _product(tmp_path, seed=1)
    product_arrays(path, tmp_path / "cache")
    path, sha2 = _product(tmp_path, seed=2)  # the product rebuilt: other bytes, other sha256
    got, meta = product_arrays(path, tmp_path / "cache")
    assert sha1 != sha2 and meta["seed"] == 2
    _equal(got, load_arrays(path)[0])
    assert unpacked_dir(tmp_path / "cache", sha2).exists()
    assert not unpacked_dir(tmp_path / "cache", sha1).exists()
    manifest = json.loads((unpacked_dir(tmp_path / "cache", sha2) / "manifest.json").read_text())
    assert manifest["format"] == FORMAT


def test_no_copy_of_a_file_that_does_not_match_its_sidecar(tmp_path: Path,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    path, _ = _product(tmp_path)
    path.with_name(path.name + ".json").write_text(json.dumps({"sha256": "f" * 64}))
    with caplog.at_level(logging.WARNING, logger="telluric_rv.engine.data"):
        got, _ = product_arrays(path, tmp_path / "cache")
    _equal(got, load_arrays(path)[0])  # read as it is
    assert "sidecar records" in caplog.text
    assert not unpacked_dir(tmp_path / "cache", "f" * 64).exists()
    path.with_name(path.name + ".json").write_text("{}")  # no checksum: no copy either
    got, _ = product_arrays(path, tmp_path / "cache")
    _equal(got, load_arrays(path)[0])


def test_read_only_cache_falls_back_to_the_npz(tmp_path: Path) -> None:
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    path, _ = _product(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        got, _ = product_arrays(path, ro)
    finally:
        ro.chmod(0o755)
    _equal(got, load_arrays(path)[0])


def test_orphaned_copies_are_those_no_built_product_needs(tmp_path: Path) -> None:
    """Copies whose sha256 no product records, and a dead writer's old temporary folder."""
    import os
    import time

    from engine.data.unpacked import orphaned_copies

    cache = tmp_path / "cache"
    shas = {}
    for name, seed in (("kept", 1), ("gone", 2), ("moved", 3)):
        path, shas[name] = _product(tmp_path, f"{name}.npz", seed=seed)
        product_arrays(path, cache)
    old_tmp = cache / "unpacked" / f".{shas['kept']}.old"
    new_tmp = cache / "unpacked" / f".{shas['kept']}.new"
    old_tmp.mkdir()
    new_tmp.mkdir()
    (old_tmp / "x.npy").write_bytes(b"\0" * 100)
    os.utime(old_tmp, (time.time() - 7200, time.time() - 7200))
    needed = {shas["kept"], shas["moved"]}  # "moved": matched by its sha256 wherever its product lives
    found = dict(orphaned_copies(cache, needed, now=time.time(), stale_s=3600.0))
    assert set(found) == {unpacked_dir(cache, shas["gone"]), old_tmp}
    assert found[unpacked_dir(cache, shas["gone"])] > 100_000 and found[old_tmp] == 100
    assert orphaned_copies(tmp_path / "nowhere", needed, now=time.time(), stale_s=3600.0) == []


def test_small_pages_switches_numpys_huge_page_hint_off_and_back() -> None:
    """Inside the block new arrays carry no huge-page hint; numpy's setting is restored after,
    also when the block raises."""
    from numpy._core.multiarray import _set_madvise_hugepage

    from engine.data.unpacked import small_pages

    before = _set_madvise_hugepage(True)
    try:
        with small_pages():
            inside = _set_madvise_hugepage(False)  # reads (and keeps) the setting inside
            a = np.ones(1 << 20)
        assert inside is False
        assert _set_madvise_hugepage(True) is True  # restored
        with pytest.raises(RuntimeError), small_pages():
            raise RuntimeError("boom")
        assert _set_madvise_hugepage(True) is True
        assert float(a.sum()) == float(1 << 20)
    finally:
        _set_madvise_hugepage(before)
