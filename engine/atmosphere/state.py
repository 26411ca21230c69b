"""Telluric states (built products) and nightly transmission spectra.

Nightly transmission (docs/study.md):

.. math::

    T_s(\\lambda) = \\exp\\left(-\\tau_s(\\lambda)\\, X\\, f_s\\right), \\qquad
    f_{H_2O} = \\mathrm{PWV}/\\mathrm{PWV}_{ref}, \\quad f_{s \\neq H_2O} = 1,
    \\qquad T = \\prod_s T_s,

with X the airmass (plane-parallel scaling of the zenith optical depth) and then a
Doppler shift by ``velocity_km_s`` (positive = redshift): on the ln(lambda) grid a
shift is a translation by ``v/c``, ``T'(x) = T(x - v/c)``, applied to each tau_s by
cubic-spline interpolation (:func:`scipy.ndimage.shift`, ``order=3``; tau clipped at
zero afterwards).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import shift as nd_shift

from engine.atmosphere.products import TelluricStateMeta, telluric_product
from engine.atmosphere.sites import get_site
from engine.atmosphere.synthesis import SPECIES
from engine.atmosphere.windows import is_windowed, tiles, window_product
from engine.constants import C_KM_S
from engine.data.layout import DataDir
from engine.data.products import ProductError, ProductSidecar, product_status, resolve_product
from engine.data.store import read_json
from engine.data.unpacked import product_arrays, small_pages
from engine.grid import GridError, LogGrid
from engine.jsontypes import JSONObject

__all__ = ["TelluricState", "TransmissionError", "load_telluric_state", "shift_spectrum", "transmission"]


class TransmissionError(ValueError):
    """Invalid transmission request; carries the offending values."""

    def __init__(self, message: str, **values: object) -> None:
        super().__init__(message)
        self.values = values


@dataclass(frozen=True)
class TelluricState:
    """Zenith optical depths of one site-month on a native grid.

    Attributes
    ----------
    site : str
    month : int
    grid : LogGrid
    tau : Mapping[str, ndarray]
        Zenith optical depth per species of :data:`SPECIES` at ``pwv_ref_mm``
        (float64, read-only).
    pwv_ref_mm : float
    meta : Mapping
        The atmospheric state (layers, columns, sources, limitations).
    """

    site: str
    month: int
    grid: LogGrid
    tau: Mapping[str, NDArray[np.float64]]
    pwv_ref_mm: float
    meta: Mapping[str, Any] = field(default_factory=dict)

    def sub(self, min_nm: float, max_nm: float) -> TelluricState:
        """The state restricted to ``[min_nm, max_nm]`` (views, no copies)."""
        g = self.grid.sub(min_nm, max_nm)
        sl = self.grid.slice_of(g)
        return dataclasses.replace(
            self, grid=g, tau=MappingProxyType({k: v[sl] for k, v in self.tau.items()})
        )


def _built_path(data: DataDir, site: str, month: int) -> tuple[Path, dict[str, object]]:
    """The built whole product of a site-month (Kitt Peak, Maunakea) and its parameters."""
    product = resolve_product(telluric_product(site, month), data)  # the data directory's route
    st = product_status(product, data)
    path = data.product(product.relpath)
    if st["state"] == "built":
        return path, dict(product.params)
    if st["state"] == "stale":
        # a slice built by tests (other min_nm/max_nm, same everything else) is current too
        side = cast(ProductSidecar, read_json(path.with_name(path.name + ".json")))
        params = dict(side.get("params", {}))
        sliced = dataclasses.replace(
            product, params={**product.params, "min_nm": params.get("min_nm"), "max_nm": params.get("max_nm")}
        )
        if side.get("key") == sliced.key():
            return path, params
    raise ProductError(
        product.id,
        f"is {st['state']} in {data.root}; run `telluric-rv data build --only tellurics`",
    )


#: one stored product's grid, memory-mapped arrays and metadata
_Part = tuple[LogGrid, Mapping[str, NDArray[np.generic]], JSONObject]


def _read_tau(parts: list[_Part], grid: LogGrid, dtype: type[np.float32] | type[np.float64]
              ) -> dict[str, NDArray[np.float64]]:
    """Each species' optical depth over ``grid`` from ``parts`` (in wavelength order), each sample
    from the first part that holds it, sliced first (only ``grid`` is read), clipped at zero and
    cast to ``dtype``.

    The clip removes the synthesis' FFT round-off (|tau| < 1e-9 of a chunk's largest optical
    depth); it is exact in the stored precision, so clipping before the cast is the same.
    """
    tau: dict[str, NDArray[np.float64]] = {}
    with small_pages():  # a site's 12 months are read in a row: no huge-page compaction stalls
        for s in SPECIES:
            pieces: list[NDArray[np.generic]] = []
            pos = grid.start
            for g, arrays, _ in parts:
                a0, a1 = max(pos, g.start), min(grid.stop, g.stop)
                if a1 > a0:
                    src = arrays[f"tau_{s}"]
                    pieces.append(np.maximum(src[a0 - g.start:a1 - g.start], 0.0, dtype=src.dtype))
                    pos = a1
            joined = (pieces[0] if len(pieces) == 1 else np.concatenate(pieces)).astype(dtype, copy=False)
            joined.setflags(write=False)
            tau[s] = cast("NDArray[np.float64]", joined)  # or float32: the dtype asked for
    return tau


def _tile_arrays(data: DataDir, site: str, month: int, min_nm: float, max_nm: float) -> list[_Part]:
    """The built tiles of a site-month over ``[min_nm, max_nm]`` (:mod:`engine.atmosphere.windows`),
    each its grid, memory-mapped arrays and metadata, in wavelength order."""
    out: list[_Part] = []
    for lo, hi in tiles(min_nm, max_nm):
        product = resolve_product(window_product(site, month, lo, hi), data)
        if product_status(product, data)["state"] != "built":
            raise ProductError(product.id, f"is not built in {data.root}; it is built when a simulation "
                               "first needs it (engine.atmosphere.windows.ensure_windows)")
        arrays, meta = product_arrays(data.product(product.relpath), data.cache)
        grid = LogGrid(int(arrays["grid_start"]), int(arrays["grid_n"]), float(arrays["grid_step"]))
        out.append((grid, arrays, meta))
    return out


def _load_tiles(data: DataDir, site: str, month: int, min_nm: float | None, max_nm: float | None,
                dtype: type[np.float32] | type[np.float64]) -> TelluricState:
    """A tiled site-month over ``[min_nm, max_nm]``: its tiles joined, each sample from the first
    tile that holds it (adjacent tiles share their edge samples on the native lattice)."""
    if min_nm is None or max_nm is None:
        raise ValueError(f"site {site!r} is built in tiles on demand: give min_nm and max_nm to read it")
    lo, hi = float(min_nm), float(max_nm)
    parts = _tile_arrays(data, site, month, lo, hi)
    step = parts[0][0].step
    for (a, _, _), (b, _, _) in itertools.pairwise(parts):
        if b.step != step or b.start > a.stop:
            raise GridError("telluric tiles do not join on one grid", min_nm=a.max_nm, max_nm=b.min_nm)
    union = LogGrid(parts[0][0].start, parts[-1][0].stop - parts[0][0].start, step)
    if not union.contains(lo, hi):
        raise GridError("requested range lies outside the site's tiles", min_nm=lo, max_nm=hi,
                        built_min_nm=union.min_nm, built_max_nm=union.max_nm)
    grid = union.sub(lo, hi)
    refs = {float(cast(TelluricStateMeta, meta)["pwv_ref_mm"]) for _, _, meta in parts}
    if len(refs) != 1:
        raise ProductError(f"tellurics/{get_site(site).slug}/{month:02d}",
                           f"tiles with different reference PWV {sorted(refs)}; rebuild them")
    tau = _read_tau(parts, grid, dtype)
    stored = cast(TelluricStateMeta, parts[0][2])
    return TelluricState(site, int(month), grid, MappingProxyType(tau), refs.pop(), stored)


def load_telluric_state(
    data: DataDir, site: str, month: int, *, min_nm: float | None = None, max_nm: float | None = None,
    dtype: type[np.float32] | type[np.float64] = np.float64,
) -> TelluricState:
    """Read a built site-month (optionally a wavelength slice of it).

    ``dtype`` is that of the returned optical depths: float64 by default; float32, the
    products' own precision, for the simulation's inputs (the same values, half the
    memory, no float64 copy on the way).  A site built in tiles on demand (every site
    but Kitt Peak and Maunakea, :mod:`engine.atmosphere.windows`) is read from the tiles
    over ``[min_nm, max_nm]``, which it then needs, joined on the native grid.

    Raises
    ------
    engine.data.ProductError
        When the product is missing or stale (says to run ``telluric-rv data build --only tellurics``).
    engine.grid.GridError
        When ``[min_nm, max_nm]`` is outside the built range.
    """
    if not 1 <= int(month) <= 12:
        raise ValueError(f"month must be 1..12, got {month!r}")
    try:
        get_site(site)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None  # the message lists the known sites
    if is_windowed(site):
        return _load_tiles(data, site, int(month), min_nm, max_nm, dtype)
    path, _ = _built_path(data, site, int(month))
    arrays, meta = product_arrays(path, data.cache)  # memory-mapped: a slice reads only its bytes
    full = LogGrid(int(arrays["grid_start"]), int(arrays["grid_n"]), float(arrays["grid_step"]))
    grid = full
    if min_nm is not None or max_nm is not None:
        lo = full.min_nm if min_nm is None else float(min_nm)
        hi = full.max_nm if max_nm is None else float(max_nm)
        if not full.contains(lo, hi):
            raise GridError(
                "requested range lies outside the built telluric product; rebuild with a wider min_nm/max_nm",
                min_nm=lo,
                max_nm=hi,
                built_min_nm=full.min_nm,
                built_max_nm=full.max_nm,
            )
        grid = full.sub(lo, hi)
    tau = _read_tau([(full, arrays, meta)], grid, dtype)
    stored = cast(TelluricStateMeta, meta)  # what build_telluric_state stored
    return TelluricState(site, int(month), grid, MappingProxyType(tau), float(stored["pwv_ref_mm"]), stored)


def shift_spectrum(y: NDArray[np.float64], velocity_km_s: float, step: float) -> NDArray[np.float64]:
    """Shift samples on a ln(lambda) grid by ``v/c`` (positive = redshift), cubic spline, edges held."""
    if velocity_km_s == 0.0:
        return np.asarray(y, dtype=np.float64)
    shift_samples = velocity_km_s / C_KM_S / step
    return np.asarray(nd_shift(np.asarray(y, dtype=np.float64), shift_samples, order=3, mode="nearest"),
                      dtype=np.float64)


def transmission(
    state: TelluricState, *, airmass: float, pwv_mm: float, velocity_km_s: float = 0.0
) -> dict[str, NDArray[np.float64]]:
    """Transmission per species and ``"total"`` on ``state.grid`` (module docstring).

    Parameters
    ----------
    state : TelluricState
    airmass : float
        >= 1.
    pwv_mm : float
        Precipitable water vapour, mm (>= 0).
    velocity_km_s : float
        Doppler shift applied to the spectrum, km/s (positive = redshift).
    """
    if not (np.isfinite(airmass) and airmass >= 1.0):
        raise TransmissionError("airmass must be finite and >= 1", airmass=airmass)
    if not (np.isfinite(pwv_mm) and pwv_mm >= 0.0):
        raise TransmissionError("pwv_mm must be finite and >= 0", pwv_mm=pwv_mm)
    out: dict[str, NDArray[np.float64]] = {}
    total_tau = np.zeros(state.grid.n)
    for s in SPECIES:
        f = pwv_mm / state.pwv_ref_mm if s == "h2o" else 1.0
        tau = shift_spectrum(state.tau[s], velocity_km_s, state.grid.step) * (airmass * f)
        np.maximum(tau, 0.0, out=tau)
        total_tau += tau
        out[s] = np.exp(-tau)
    out["total"] = np.exp(-total_tau)
    return out
