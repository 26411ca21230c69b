"""``simulate`` runs an inputs source's ``prepare`` (a star synthesised on first use) before loading."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from engine.sim import ResultCache, SimulationConfig, simulate
from engine.sim.execution.executors import LocalExecutor
from engine.sim.inputs.analytic import analytic_inputs
from engine.sim.inputs.types import SimulationInputs, sub_range


@dataclass
class Preparing:
    """Analytic inputs whose ``prepare`` records its range and reports two star segments."""

    whole: SimulationInputs
    calls: list[tuple[float, float]] = field(default_factory=list)
    pools: list[object] = field(default_factory=list)

    def checksums(self, config: SimulationConfig) -> Mapping[str, str]:
        return dict(self.whole.checksums)

    def load(self, config: SimulationConfig, *, min_nm: float | None = None,
             max_nm: float | None = None) -> SimulationInputs:
        return sub_range(self.whole, config, min_nm, max_nm)

    def prepare(self, config: SimulationConfig, min_nm: float, max_nm: float, *,
                progress: Callable[[str, float, str], None] | None = None, pool: object = None) -> list[str]:
        self.calls.append((min_nm, max_nm))
        self.pools.append(pool)
        assert progress is not None
        progress("star", 0.5, "star: segment 1/2")
        progress("star", 1.0, "star: segment 2/2")
        return []


def test_prepare_runs_before_the_orders_and_reports_as_the_star_stage(tmp_path: Any) -> None:
    cfg = SimulationConfig(n_nights=3, min_nm=1000.0, max_nm=1040.0, n_orders=4, resolving_power=30_000.0,
                           methods=("ccf_division",))
    source = Preparing(analytic_inputs(cfg, seed=2))
    seen: list[tuple[str, str]] = []
    simulate(cfg, source, cache=ResultCache(tmp_path / "c"), orders=[1, 2],
             progress=lambda stage, f, m: seen.append((stage, m)))
    (lo, hi), = source.calls  # once, over the orders asked for
    assert 1000.0 < lo < hi < 1040.0
    stages = [s for s, _ in seen]
    assert ("star", "star: segment 2/2") in seen and stages.index("star") < stages.index("orders")
    source.calls.clear()
    simulate(cfg, source, cache=ResultCache(tmp_path / "c"), orders=[1, 2])
    assert source.calls == []  # cached: nothing to load, nothing to synthesise


class _ClusterLike(LocalExecutor):
    """Runs the orders here, but offers a task pool as a Dask executor does (``task_pool``)."""

    def __init__(self, pool: ThreadPoolExecutor) -> None:
        super().__init__(1)
        self.pool = pool

    def task_pool(self) -> ThreadPoolExecutor:
        return self.pool


def test_prepare_builds_on_the_executors_task_pool_where_it_has_one(tmp_path: Any) -> None:
    cfg = SimulationConfig(n_nights=3, min_nm=1000.0, max_nm=1040.0, n_orders=4, resolving_power=30_000.0,
                           methods=("ccf_division",))
    source = Preparing(analytic_inputs(cfg, seed=2))
    with ThreadPoolExecutor(1) as pool:
        simulate(cfg, source, cache=ResultCache(tmp_path / "c"), orders=[1], executor=_ClusterLike(pool))
        simulate(cfg, source, cache=ResultCache(tmp_path / "d"), orders=[1], executor=LocalExecutor(1))
    assert source.pools == [pool, None]  # a Dask executor's cluster; else this machine's processes
