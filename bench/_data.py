"""A scratch data directory whose raw line-list sources are the user's, for the benchmarks.

One helper for ``bench_atmosphere``, ``validation_n2o`` and
``plot_validation_optical_tellurics``: they synthesise tellurics into a temporary
directory (never touching the user's products) from the pinned, verified archives
already fetched into the user's data directory (linked, not copied).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from engine.atmosphere.synthesis import SYNTHESIS_SOURCES
from engine.data import SOURCES, DataDir, ensure_source
from service.config import default_data_root


@contextmanager
def scratch_data_dir() -> Iterator[DataDir]:
    """A temporary :class:`DataDir` with the synthesis sources linked from the user's one."""
    real = DataDir(default_data_root())
    with tempfile.TemporaryDirectory() as tmp:
        data = DataDir(Path(tmp))
        (data.root / "raw").mkdir(parents=True)
        for sid in SYNTHESIS_SOURCES:
            data.raw(sid).symlink_to(ensure_source(SOURCES[sid], real), target_is_directory=True)
        yield data
