"""Terminal progress rendering for long engine work (tqdm bars, one per task)."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm


class ProgressBars:
    """A callable ``(task_id, fraction, message)`` that keeps one bar per task."""

    def __init__(self, stream: Any = None, disable: bool | None = None) -> None:
        self._bars: dict[str, tqdm[Any]] = {}
        self._stream = stream or sys.stderr
        self._disable = disable

    def __call__(self, task: str, fraction: float, message: str) -> None:
        bar = self._bars.get(task)
        if bar is None:
            bar = tqdm(
                total=1000, desc=task, file=self._stream, leave=True, disable=self._disable,
                bar_format="{desc:<28.28} {percentage:3.0f}%|{bar:24}| {elapsed} {postfix}",
            )
            self._bars[task] = bar
        target = round(1000 * min(max(fraction, 0.0), 1.0))
        if target > bar.n:
            bar.update(target - bar.n)
        bar.set_postfix_str(message[:60], refresh=True)
        if fraction >= 1.0:
            bar.close()

    def close(self) -> None:
        for bar in self._bars.values():
            bar.close()
