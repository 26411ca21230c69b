"""What a simulation consumes: a stellar spectrum, two sites' telluric templates, PWV.

:class:`SimulationInputs` holds exactly what :func:`engine.sim.run_simulation` needs,
on anchored native :class:`~engine.grid.LogGrid` grids:

- the continuum-normalised, broadened stellar spectrum (star's rest frame);
- for the true and the mismatched site, twelve monthly states of zenith optical
  depth per species at the state's reference PWV;
- the measured PWV samples of each calendar month at the true site.

:func:`load_inputs` reads them from the data products (the telluric and stellar
engines, imported lazily); :func:`analytic_inputs` builds small analytic spectra
made of Gaussian lines, so tests and benchmarks run without any product.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.constants import C_KM_S
from engine.grid import LogGrid

if TYPE_CHECKING:
    from engine.sim.config import SimulationConfig

__all__ = [
    "SPECIES", "FixedInputs", "InputsError", "InputsSource", "SimulationInputs", "SiteTemplates",
    "content_digest", "input_margin_km_s", "site_position", "sub_range",
]

SPECIES: tuple[str, ...] = ("h2o", "ch4", "co2", "n2o", "o2", "o3")

FloatArray = NDArray[np.float64]


class InputsError(ValueError):
    """Inputs that do not fit a configuration; says which and how to fix it."""

    def __init__(self, message: str, **values: object) -> None:
        super().__init__(message)
        self.values = values


_S = TypeVar("_S", bound=np.generic)


def _view(a: NDArray[_S], sl: slice) -> NDArray[_S]:
    v = a[sl]
    v.setflags(write=False)
    return v


def content_digest(inputs: SimulationInputs) -> str:
    """sha256 of every array and grid of the inputs (the checksum of inputs made in memory)."""
    h = hashlib.sha256()
    for g, arr in ((inputs.star_grid, inputs.star_flux),):
        h.update(f"{g.start}:{g.n}:{g.step!r}".encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    for site in (inputs.true, inputs.mismatch):
        h.update(f"{site.site}:{site.grid.start}:{site.grid.n}:{site.pwv_ref_mm}".encode())
        for m in site.tau:
            for sp in sorted(m):
                h.update(sp.encode())
                h.update(np.ascontiguousarray(m[sp]).tobytes())
    for s in inputs.pwv_samples_mm:
        h.update(np.ascontiguousarray(s).tobytes())
    for s in inputs.mismatch_pwv_samples_mm or ():  # absent: the digest of before the field
        h.update(b"mismatch_pwv")
        h.update(np.ascontiguousarray(s).tobytes())
    return h.hexdigest()


def _readonly(a: ArrayLike) -> FloatArray:
    arr = np.array(a, dtype=np.float64, copy=True)
    arr.setflags(write=False)
    return arr


def site_position(site: str) -> tuple[float, float, float]:
    """(latitude_deg, longitude_deg, altitude_m) of a site id."""
    from engine.atmosphere.sites import SITES, get_site

    try:
        s = get_site(site)
    except (KeyError, ValueError):
        raise InputsError(f"unknown site {site!r}; known: {sorted(SITES)} or a custom site",
                          site=site) from None
    return (s.latitude_deg, s.longitude_deg, s.altitude_m)


@dataclass(frozen=True)
class SiteTemplates:
    """Twelve monthly telluric states of one site on one native grid.

    Parameters
    ----------
    site : str
        Site id.
    grid : LogGrid
        Native grid of every optical-depth array.
    tau : tuple of 12 mappings
        ``tau[m][species]``: zenith optical depth of month ``m+1`` at ``pwv_ref_mm[m]``
        (float64 or float32 arrays; float32 from the products saves memory).
    pwv_ref_mm : tuple of 12 floats
        Reference PWV of each monthly water optical depth, mm.
    latitude_deg, longitude_deg, altitude_m : float
        Site position (airmass and barycentric models).
    """

    site: str
    grid: LogGrid
    tau: tuple[Mapping[str, NDArray[np.floating[Any]]], ...]
    pwv_ref_mm: tuple[float, ...]
    latitude_deg: float = 0.0
    longitude_deg: float = 0.0
    altitude_m: float = 0.0

    def __post_init__(self) -> None:
        if len(self.tau) != 12 or len(self.pwv_ref_mm) != 12:
            raise InputsError(f"site {self.site}: need 12 monthly states", n=len(self.tau))
        for m, states in enumerate(self.tau):
            for sp, arr in states.items():
                if np.shape(arr) != (self.grid.n,):
                    raise InputsError(
                        f"site {self.site} month {m + 1} species {sp}: tau has shape {np.shape(arr)}, "
                        f"grid has {self.grid.n} samples", month=m + 1)

    def species(self) -> tuple[str, ...]:
        return tuple(sp for sp in SPECIES if sp in self.tau[0])

    def sub(self, min_nm: float, max_nm: float) -> SiteTemplates:
        """The templates restricted to ``[min_nm, max_nm]`` (exact slices; shared months stay shared)."""
        grid = self.grid.sub(min_nm, max_nm)
        sl = self.grid.slice_of(grid)
        done: dict[int, Mapping[str, NDArray[np.floating[Any]]]] = {}  # the type of tau's months
        taus = tuple(done.setdefault(id(m), {sp: _view(a, sl) for sp, a in m.items()}) for m in self.tau)
        return dataclasses.replace(self, grid=grid, tau=taus)


@dataclass(frozen=True)
class SimulationInputs:
    """Everything :func:`engine.sim.run_simulation` reads (no file access during a run).

    Parameters
    ----------
    star_grid : LogGrid
        Native grid of ``star_flux``.
    star_flux : ndarray
        Continuum-normalised, rotationally broadened stellar spectrum, star's rest
        frame, vacuum.
    true, mismatch : SiteTemplates
        Telluric templates of the true site and of the mismatched ("K-profile") site.
    pwv_samples_mm : tuple of 12 ndarrays
        Measured PWV values of each calendar month at the true site, mm.
    checksums : mapping
        Data checksums (product id -> sha256) entering the cache key.
    description : str
        Where the inputs came from.
    mismatch_pwv_samples_mm : tuple of 12 ndarrays, optional
        The mismatched site's own PWV values per month, for ``mismatch_pwv="own"``
        (:mod:`engine.sim.inputs.pwv`); ``None`` when its templates take the true night's.
    """

    star_grid: LogGrid
    star_flux: FloatArray
    true: SiteTemplates
    mismatch: SiteTemplates
    pwv_samples_mm: tuple[FloatArray, ...]
    checksums: Mapping[str, str] = field(default_factory=dict)
    description: str = ""
    mismatch_pwv_samples_mm: tuple[FloatArray, ...] | None = None

    def __post_init__(self) -> None:
        if np.shape(self.star_flux) != (self.star_grid.n,):
            raise InputsError("star_flux length differs from star_grid.n",
                              n_flux=len(self.star_flux), n_grid=self.star_grid.n)
        for name in ("pwv_samples_mm", "mismatch_pwv_samples_mm"):
            v = getattr(self, name)
            if (v is not None or name == "pwv_samples_mm") and (len(v) != 12 or any(len(s) == 0 for s in v)):
                raise InputsError(f"need non-empty PWV samples for each of the 12 months ({name})")
        for a in (self.true.grid, self.mismatch.grid):
            if a.step != self.star_grid.step:
                raise InputsError("star and telluric grids must share one step", step=a.step)

    def sub(self, min_nm: float, max_nm: float) -> SimulationInputs:
        """The same inputs restricted to ``[min_nm, max_nm]``: exact slices, no resampling.

        Months sharing one telluric state keep sharing it.
        """
        star = self.star_grid.sub(min_nm, max_nm)
        return dataclasses.replace(
            self, star_grid=star, star_flux=_view(self.star_flux, self.star_grid.slice_of(star)),
            true=self.true.sub(min_nm, max_nm), mismatch=self.mismatch.sub(min_nm, max_nm),
        )

    def check_covers(self, min_nm: float, max_nm: float, margin_km_s: float) -> None:
        """Raise :class:`InputsError` unless every grid covers the range plus margins."""
        f = math.exp(margin_km_s / C_KM_S)
        lo, hi = min_nm / f, max_nm * f
        for name, g in (("star", self.star_grid), ("true telluric", self.true.grid),
                        ("mismatch telluric", self.mismatch.grid)):
            if not g.contains(lo, hi):
                raise InputsError(
                    f"{name} grid covers {g.min_nm:.3f}-{g.max_nm:.3f} nm but the simulation needs "
                    f"{lo:.3f}-{hi:.3f} nm (range plus {margin_km_s:.1f} km/s margins); "
                    "build the inputs over a wider range",
                    grid_min_nm=g.min_nm, grid_max_nm=g.max_nm, need_min_nm=lo, need_max_nm=hi,
                )


def input_margin_km_s(config: SimulationConfig) -> float:
    """Velocity margin (km/s) the inputs need beyond the simulated range.

    The stellar spectrum is shifted by up to ``|BC| + |v_inj|`` (|BC| <= 30.3 km/s with
    the astropy nights models, else the sine's amplitude) plus the search window, the
    LSF kernel reaches ``lsf_truncation_sigma`` sigma, and 30 km/s are kept spare
    (spline taps, pixel half-widths, and the samples each order's spline prefilter reads
    beyond its window, ``engine.sim.execution.plan.PREFILTER_PAD``).
    """
    bc = 30.3 if config.airmass_model in ("astropy", "astropy_night") else config.bc_amplitude_km_s
    reach = config.lsf_truncation_sigma * C_KM_S / (config.resolving_power * math.sqrt(8.0 * math.log(2.0)))
    return bc + config.ccf_window_km_s + abs(config.injected_rv_m_s) / 1e3 + reach + 30.0


# --------------------------------------------------------------------------- analytic


# --------------------------------------------------------------------------- products


# --------------------------------------------------------------------------- sources


@runtime_checkable
class InputsSource(Protocol):
    """Where a simulation's inputs come from: their checksums (the key) and the inputs.

    ``checksums(config)`` must be cheap relative to ``load(config)`` where it can be (the
    key of a cached result is computed from it alone) and must equal
    ``load(config).checksums``.  ``load(config, min_nm=, max_nm=)`` gives the inputs of
    the orders inside that range only (plus the velocity margins): exactly the same
    samples as the whole coverage's inputs there, so an order's result does not depend
    on which other orders were computed with it.  Sources are frozen and picklable: worker processes
    receive the source, not the arrays.
    """

    def checksums(self, config: SimulationConfig) -> Mapping[str, str]: ...

    def load(self, config: SimulationConfig, *, min_nm: float | None = None,
             max_nm: float | None = None) -> SimulationInputs: ...


@dataclass(frozen=True)
class FixedInputs:
    """Inputs already in memory (analytic spectra, user spectra): used as they are."""

    inputs: SimulationInputs

    def checksums(self, config: SimulationConfig) -> Mapping[str, str]:
        return dict(self.inputs.checksums)

    def load(self, config: SimulationConfig, *, min_nm: float | None = None,
             max_nm: float | None = None) -> SimulationInputs:
        return sub_range(self.inputs, config, min_nm, max_nm)


def sub_range(inputs: SimulationInputs, config: SimulationConfig, min_nm: float | None,
              max_nm: float | None) -> SimulationInputs:
    """``inputs`` cut to the orders in ``[min_nm, max_nm]`` plus the velocity margins (or whole)."""
    if min_nm is None and max_nm is None:
        return inputs
    lo, hi = _with_margin(config, config.min_nm if min_nm is None else min_nm,
                          config.max_nm if max_nm is None else max_nm)
    return inputs.sub(lo, hi)


def _with_margin(config: SimulationConfig, min_nm: float, max_nm: float) -> tuple[float, float]:
    """The wavelengths the inputs of orders over ``[min_nm, max_nm]`` must cover."""
    f = math.exp((input_margin_km_s(config) + 2.0) / C_KM_S)
    return min_nm / f, max_nm * f
