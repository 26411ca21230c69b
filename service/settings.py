"""Application settings resolved from the environment (never inside the engine)."""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from engine.data.layout import DataDir

ENV_DATA = "TELLURIC_RV_DATA"


def default_data_root(environ: dict[str, str] | None = None) -> Path:
    """``$TELLURIC_RV_DATA``, else ``$XDG_CACHE_HOME/telluric-rv``, else ``~/.cache/telluric-rv``."""
    env = os.environ if environ is None else environ
    if env.get(ENV_DATA):
        return Path(env[ENV_DATA]).expanduser()
    base = Path(env["XDG_CACHE_HOME"]).expanduser() if env.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "telluric-rv"


@lru_cache(maxsize=1)
def get_data_dir() -> DataDir:
    """The data directory for this process."""
    return DataDir(default_data_root())
