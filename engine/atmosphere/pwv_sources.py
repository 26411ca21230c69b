"""Measured PWV records in the pinned archives: the SuomiNet record at Kitt Peak, the GDAS PWV products."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

__all__ = ["PWV_RELPATH", "KittPeakPwvMeta", "gdas_pwv_relpath", "read_kitt_peak_pwv"]

PWV_RELPATH = "sites/kitt_peak_pwv.npz"


_CSV = "pwv_kpno/site_data/kitt_peak/measured_pwv.csv"


_CONFIG = "pwv_kpno/site_data/kitt_peak/config.json"


class KittPeakPwvMeta(TypedDict):
    """What :func:`read_kitt_peak_pwv` kept of the KITT record, and why it dropped the rest."""

    receiver: str
    n_present: int
    n_kept: int
    n_flagged_interval: int
    night_only: bool
    min_mm: float
    max_mm: float
    max_err_mm: float
    #: month (1..12) -> median PWV of the kept samples, mm (``None``: no sample)
    median_mm: dict[int, float | None]
    #: first and last year of the record
    years: list[int]


def read_kitt_peak_pwv(
    kpno_dir: Path,
    *,
    min_mm: float = 0.1,
    max_mm: float = 40.0,
    max_err_mm: float = 3.0,
    night_only: bool = True,
) -> tuple[dict[int, NDArray[np.float64]], KittPeakPwvMeta]:
    """Clean the KITT record and split it by month (see module docstring).

    Returns
    -------
    by_month : dict
        Month -> PWV values (mm), in time order.
    meta : dict
        Counts kept and dropped per reason.
    """
    root = Path(kpno_dir)
    with open(root / _CSV) as fh:
        header = fh.readline().strip().split(",")
    data = np.genfromtxt(
        root / _CSV,
        delimiter=",",
        skip_header=1,
        usecols=(header.index("date"), header.index("KITT"), header.index("KITT_err")),
    )
    t, pwv, err = data[:, 0], data[:, 1], data[:, 2]
    present = np.isfinite(pwv)
    ok = present & (pwv > min_mm) & (pwv <= max_mm) & ~(np.isfinite(err) & (err > max_err_mm))
    cuts = json.loads((root / _CONFIG).read_text()).get("data_cuts", {}).get("KITT", {}).get("date", [])
    flagged = np.zeros_like(ok)
    for lo, hi in cuts:
        flagged |= (t >= lo) & (t <= hi)
    ok &= ~flagged
    frac_day = (t % 86400.0) / 86400.0
    if night_only:
        ok &= (frac_day > 0.1) & (frac_day < 0.5)
    months = (t.astype("datetime64[s]").astype("datetime64[M]").astype(np.int64) % 12) + 1
    by_month = {m: pwv[ok & (months == m)] for m in range(1, 13)}
    meta: KittPeakPwvMeta = {
        "receiver": "KITT",
        "n_present": int(present.sum()),
        "n_kept": int(ok.sum()),
        "n_flagged_interval": int((present & flagged).sum()),
        "night_only": night_only,
        "min_mm": min_mm,
        "max_mm": max_mm,
        "max_err_mm": max_err_mm,
        "median_mm": {m: float(np.median(v)) if v.size else None for m, v in by_month.items()},
        "years": [
            int(str(np.min(t).astype("datetime64[s]"))[:4]),
            int(str(np.max(t).astype("datetime64[s]"))[:4]),
        ],
    }
    return by_month, meta


def gdas_pwv_relpath(site_id: str) -> str:
    """Product path of a GDAS site's PWV climatology."""
    return f"sites/{site_id}_pwv.npz"
