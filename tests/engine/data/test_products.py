"""Building products: idempotency, staleness, atomicity, parallel builds."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from engine.data import (
    BuildContext,
    DataDir,
    Product,
    ProductError,
    build_products,
    load_arrays,
    product_status,
    require_product,
    save_arrays,
)


def _ramp_builder(ctx: BuildContext) -> dict[str, Any]:
    n = int(ctx.params["n"])
    ctx.report(0.5, "half way")
    save_arrays(ctx.output, {"x": np.arange(n, dtype=np.float64)}, {"n": n})
    return {"n": n}


def _failing_builder(ctx: BuildContext) -> dict[str, Any]:
    ctx.output.write_bytes(b"partial")
    raise RuntimeError("interrupted")


def _product(pid: str = "test/ramp", n: int = 5, builder: Any = _ramp_builder) -> Product:
    return Product(id=pid, group="sites", relpath=f"{pid}.npz", sources=(), builder=builder,
                   params={"n": n}, description="a ramp")


def test_build_is_idempotent_and_records_sidecar(tmp_path: Path) -> None:
    data = DataDir(tmp_path)
    p = _product()
    events: list[tuple[str, float, str]] = []
    assert [b["id"] for b in build_products([p], data, progress=lambda *e: events.append(e))] == [p.id]
    st = product_status(p, data)
    assert st["state"] == "built" and len(st["sha256"]) == 64
    arrays, meta = load_arrays(require_product(p, data))
    np.testing.assert_array_equal(arrays["x"], np.arange(5.0))
    assert meta == {"n": 5} and not arrays["x"].flags.writeable
    assert ("test/ramp", 0.5, "half way") in events
    assert build_products([p], data) == []  # second run: nothing to do


def test_changed_parameters_make_a_product_stale(tmp_path: Path) -> None:
    data = DataDir(tmp_path)
    build_products([_product(n=5)], data)
    changed = _product(n=6)
    assert product_status(changed, data)["state"] == "stale"
    with pytest.raises(ProductError, match="data build"):
        require_product(changed, data)
    build_products([changed], data)
    assert load_arrays(data.product(changed.relpath))[0]["x"].size == 6


def test_failed_builder_leaves_no_half_written_product(tmp_path: Path) -> None:
    data = DataDir(tmp_path)
    p = _product(builder=_failing_builder)
    with pytest.raises(RuntimeError, match="interrupted"):
        build_products([p], data)
    assert product_status(p, data)["state"] == "missing"
    assert list(data.product(p.relpath).parent.iterdir()) == []


def test_parallel_build_builds_each_product_once(tmp_path: Path) -> None:
    data = DataDir(tmp_path)
    products = [_product(pid=f"test/p{i}", n=i + 1) for i in range(3)]
    built = build_products(products, data, jobs=2)
    assert sorted(b["id"] for b in built) == [p.id for p in products]
    for i, p in enumerate(products):
        assert load_arrays(data.product(p.relpath))[0]["x"].size == i + 1


def test_force_rebuilds(tmp_path: Path) -> None:
    data = DataDir(tmp_path)
    p = dataclasses.replace(_product(), id="test/force")
    build_products([p], data)
    assert len(build_products([p], data, force=True)) == 1


def test_errors_survive_pickling_across_worker_processes(tmp_path: Path) -> None:
    import pickle

    from engine.data import SOURCES, ChecksumError, FetchError
    from engine.grid import GridError

    errors = [
        ProductError("stars/M2V", "is missing"),
        ChecksumError(tmp_path / "a.whl", "0" * 64, "1" * 64),
        FetchError(SOURCES["kpno_pwv"], "no route"),
        GridError("outside", min_nm=1.0, max_nm=2.0),
    ]
    for err in errors:
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err)
    assert pickle.loads(pickle.dumps(errors[3])).values == {"min_nm": 1.0, "max_nm": 2.0}
