"""PWV climatology per calendar month: measured records, GDAS, published statistics.

Per site (``Site.pwv_source``, the site table of :mod:`engine.atmosphere.sites`):

- ``suominet`` (Kitt Peak): the measured SuomiNet GPS record, cleaned as below;
- ``gdas`` (Paranal, La Silla, Calar Alto): the night-time PWV of every GDAS profile
  of the month (:mod:`engine.atmosphere.gdas`), built as ``sites/<site>_pwv``;
- ``published`` (Maunakea): the published percentiles of the site table.  Samples
  are the quantiles ``F^-1((i + 1/2)/N)``, ``N =`` :data:`N_PUBLISHED_SAMPLES`, of the
  lognormal through the published median and outer percentiles,
  :math:`\\ln \\mathrm{PWV} \\sim N(\\ln q_{50}, \\sigma)`,
  :math:`\\sigma = \\ln(q_{hi}/q_{lo}) / (z_{hi} - z_{lo})` (a modelling choice: PWV
  distributions are right-skewed and bounded below by zero; the published numbers
  fix the median and the spread, the shape is this assumption);
- ``custom``: the user's monthly median, one sample per month (every night of the
  month at it: no spread is invented).

The Kitt Peak record:

The ``kpno_pwv`` source carries ``measured_pwv.csv`` (unix time, PWV in mm and its
error for the KITT receiver and four nearby ones, 2010-2019, 30-min cadence).  Only
the Kitt Peak receiver itself (``KITT``) is used.  Cleaning (parameters):

- missing values, PWV <= ``min_mm`` (0.1 mm: the GPS retrieval's floor) or
  > ``max_mm`` (40 mm) and PWV errors > ``max_err_mm`` (3 mm) are dropped;
- the interval the pwv_kpno authors flag as bad for KITT (2016-01-01 to 2016-04-01,
  from the source's ``config.json``) is dropped;
- night-time only by default (02:24-12:00 UT = 19:24-05:00 MST): the simulated
  observations are at night.

The night simulator samples a month's empirical distribution:
:meth:`PWVClimatology.samples`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

from engine.atmosphere.climate_products import products, site_pwv_product
from engine.atmosphere.sites import PwvStats, get_site
from engine.data.layout import DataDir
from engine.data.products import require_product
from engine.data.store import load_arrays

__all__ = ["N_PUBLISHED_SAMPLES", "PWV_SITES", "PWVClimatology", "load_pwv_climatology", "published_samples"]

PWV_SITES = ("kitt_peak",)  # sites with a measured record (the others: GDAS, published, custom)
N_PUBLISHED_SAMPLES = 999


@dataclass(frozen=True)
class PWVClimatology:
    """Measured PWV values per calendar month.

    Attributes
    ----------
    site : str
        Site id.
    by_month : Mapping[int, ndarray]
        Month (1..12) -> PWV values, mm (read-only).
    meta : Mapping
        Provenance and cleaning counts.
    """

    site: str
    by_month: Mapping[int, NDArray[np.float64]]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def samples(self, month: int) -> NDArray[np.float64]:
        """Measured PWV values (mm) of calendar month ``month`` (1..12)."""
        if month not in self.by_month:
            raise ValueError(f"month must be 1..12, got {month!r}")
        return self.by_month[month]

    def median_mm(self, month: int) -> float:
        """Median PWV of a month, mm."""
        return float(np.median(self.samples(month)))


def published_samples(stats: PwvStats, month: int,
                      n: int = N_PUBLISHED_SAMPLES) -> NDArray[np.float64]:
    """PWV samples (mm) of a month from published percentiles (module docstring).

    ``stats``: ``{"kind": "annual" | "monthly", "percentiles": [lo, 50, hi], "mm": rows}``
    (one row for ``annual``, twelve for ``monthly``) or ``{"kind": "monthly_median", "mm": [12]}``.
    """
    if stats["kind"] == "monthly_median":
        return np.array([float(stats["mm"][month - 1])], dtype=np.float64)
    rows = stats["mm"]
    lo, mid, hi = (float(v) for v in rows[0 if stats["kind"] == "annual" else month - 1])
    p_lo, p_mid, p_hi = (float(v) / 100.0 for v in stats["percentiles"])
    if p_mid != 0.5 or not 0.0 < lo < mid < hi:
        raise ValueError(f"published PWV percentiles need a median and lo < median < hi, got {rows}")
    sigma = np.log(hi / lo) / float(ndtri(p_hi) - ndtri(p_lo))
    probs = (np.arange(n, dtype=np.float64) + 0.5) / n
    return np.asarray(mid * np.exp(sigma * ndtri(probs)), dtype=np.float64)


def load_pwv_climatology(data: DataDir, site: str) -> PWVClimatology:
    """The per-month PWV climatology of a site (its ``pwv_source``, module docstring).

    Raises
    ------
    KeyError
        For an unknown site id.
    engine.data.ProductError
        When the site's product is not built (run ``telluric-rv data build --only sites``).
    """

    s = get_site(site)
    if s.pwv_source in ("published", "custom"):
        stats = cast(PwvStats, s.pwv_stats)  # the site table's (or a custom site's) for these sources
        by_month = {m: published_samples(stats, m) for m in range(1, 13)}
        for v in by_month.values():
            v.setflags(write=False)
        return PWVClimatology(site, by_month, {"source": s.pwv_source, "citation": s.pwv_citation,
                                               "stats": dict(s.pwv_stats)})
    product = products()[0] if s.pwv_source == "suominet" else site_pwv_product(s.id)
    path = require_product(product, data)
    arrays, meta = load_arrays(path)
    # the builders store float64 months (climate_products)
    by_month = {m: cast(NDArray[np.float64], arrays[f"month_{m:02d}"]) for m in range(1, 13)}
    return PWVClimatology(site, by_month, meta)
