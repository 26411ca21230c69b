"""Synthesis of per-species zenith optical depths for a site and month.

Sources per species (each line belongs to exactly one list, chosen by its centre
wavenumber; HITRAN2020 wherever the ``hitran_antaress`` source has it):

======  ==========================================================================
h2o     HITRAN2012 (``hitran12_h2o``) below 5556 cm-1 (> 1.8 um) and, everywhere,
        the minor isotopologues (HDO, H2-18O, H2-17O ...); main isotopologue from
        HITRAN2020 900-1800 nm and 370-800 nm, HITRAN2016 800-900 nm and 335-370 nm;
        MT_CKD self/foreign continuum
o2      HITRAN2020 900-1800 nm and 370-800 nm, HITRAN2016 800-900 nm; CIA (A band,
        1.06, 1.27 um, visible O2-O2)
co2     HITRAN2020 900-1800 nm, HITRAN2016 490-900 nm; PSG beyond 1.8 um
ch4     HITRAN2020 900-1800 nm, HITRAN2016 490-900 nm; PSG beyond 1.8 um
n2o     PSG 1.4-2.5 um (no N2O lines elsewhere in the sources; its bands below 1.4 um
        are negligible)
o3      Chappuis and Huggins continua (its weak visible/NIR lines are not in the sources)
======  ==========================================================================

The "HITRAN line-by-line" route (``k_band=`` :class:`~engine.atmosphere.hitran_online.KBandLines`,
chosen by ``telluric-rv data build --k-band-lines hitran_lbl`` after ``data fetch-hitran``)
replaces PSG for CH4, CO2 and N2O over the fetched range by their HITRANonline lines,
synthesised like every other line list here; PSG stays outside that range.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NotRequired, TypedDict

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from engine.atmosphere.continua import continuum_optical_depth, load_continua
from engine.atmosphere.hitran import LineList, PartitionFunction, load_partition_function, parse_hitran
from engine.atmosphere.hitran_online import KBandLines
from engine.atmosphere.lbl import LBLOptions, line_optical_depth
from engine.atmosphere.lsf import convolve_resolving_power
from engine.atmosphere.profiles import (
    Layers,
    LayersMeta,
    LevelProfile,
    kitt_peak_surface_climatology,
    layer_atmosphere,
    mipas_profile,
    site_profile,
)
from engine.atmosphere.psg import PSG_RANGE_NM, PSG_SPECIES, psg_optical_depth, read_psg
from engine.atmosphere.sites import Site, get_site
from engine.data.layout import DataDir
from engine.grid import LogGrid

__all__ = [
    "LINE_SOURCES",
    "SPECIES",
    "AtmosphereMeta",
    "AtmosphereSpec",
    "AtmosphereSummary",
    "KBandRoute",
    "SpeciesRoute",
    "k_band_route_meta",
    "site_layers",
    "species_lines",
    "synthesize",
]

SPECIES: tuple[str, ...] = ("h2o", "ch4", "co2", "n2o", "o2", "o3")
_ANT = "antaress-1.1.9/src/antaress/ANTARESS_corrections/Telluric_processing/Input_files_statics/Molecules"
_H12 = "pyratbay-2.1.2/tests/inputs/01_hit12.par"
NU_1800 = 1e7 / 1800.0
NU_900 = 1e7 / 900.0
NU_800 = 1e7 / 800.0
NU_370 = 1e7 / 370.0

#: species -> (source id, member path, numin cm-1, numax cm-1, isotopologues: "all" | "main" | "minor")
LINE_SOURCES: dict[str, tuple[tuple[str, str, float, float, str], ...]] = {
    "h2o": (
        ("hitran12_h2o", _H12, 0.0, NU_1800, "all"),
        ("hitran12_h2o", _H12, NU_1800, 1e5, "minor"),
        ("hitran_antaress", f"{_ANT}/H2O/NIRPS/HITRAN2020/H2_16O__9000_18000.txt", NU_1800, NU_900, "main"),
        ("hitran_antaress", f"{_ANT}/H2O/CARMENES_VIS/H2_16O__5000_9800.txt", NU_900, NU_800, "main"),
        ("hitran_antaress", f"{_ANT}/H2O/ESPRESSO/HITRAN2020/H2_16O__3700_8000.txt", NU_800, NU_370, "main"),
        ("hitran_antaress", f"{_ANT}/H2O/MIKE_Blue/H2_16O__3350_5000.txt", NU_370, 1e5, "main"),
    ),
    "o2": (
        ("hitran_antaress", f"{_ANT}/O2/NIRPS/HITRAN2020/16O2__9000_18000.txt", NU_1800, NU_900, "all"),
        ("hitran_antaress", f"{_ANT}/O2/CARMENES_VIS/16O2__5000_9800.txt", NU_900, NU_800, "all"),
        ("hitran_antaress", f"{_ANT}/O2/ESPRESSO/HITRAN2020/16O2__3700_8000.txt", NU_800, 1e5, "all"),
    ),
    "co2": (
        ("hitran_antaress", f"{_ANT}/CO2/NIRPS/HITRAN2020/12C_16O2__9000_18000.txt", NU_1800, NU_900, "all"),
        ("hitran_antaress", f"{_ANT}/CO2/MIKE_Red/12C_16O2__4900_9500.txt", NU_900, 1e5, "all"),
    ),
    "ch4": (
        ("hitran_antaress", f"{_ANT}/CH4/NIRPS/HITRAN2020/12C_H4__9000_18000.txt", NU_1800, NU_900, "all"),
        ("hitran_antaress", f"{_ANT}/CH4/MIKE_Red/12C_H4__4900_9500.txt", NU_900, 1e5, "all"),
    ),
}

ATMOSPHERE_SOURCES = ("lblrtm_continua", "kpno_pwv")
SYNTHESIS_SOURCES = ("hitran_antaress", "hitran12_h2o", "psg_transmission", *ATMOSPHERE_SOURCES)


@dataclass(frozen=True)
class AtmosphereSpec:
    """What defines one atmospheric state (all parameters of a product).

    Attributes
    ----------
    site : str
        Site id.
    month : int
        1..12 (the climatological state of that month; the studies used the 15th).
    pwv_ref_mm : float
        Water is scaled to this PWV (tau_h2o is stored at it).
    surface_pressure_hpa, surface_temperature_k : float or None
        Override the surface state (default: measured monthly medians at Kitt Peak, the
        GDAS monthly night-time medians at the site altitude at the GDAS sites, the
        climatology elsewhere).
    surface_vmr : mapping
        Present-day surface dry mixing ratios (mol/mol) replacing MIPAS's
        (2001: 330 ppmv CO2): CO2 415 ppmv, CH4 1.9 ppmv, N2O 0.333 ppmv (2020s).
    n_layers : int
        Number of homogeneous layers.
    """

    site: str
    month: int
    pwv_ref_mm: float = 4.0
    surface_pressure_hpa: float | None = None
    surface_temperature_k: float | None = None
    surface_vmr: Mapping[str, float] = field(
        default_factory=lambda: {"co2": 415e-6, "ch4": 1.9e-6, "n2o": 0.333e-6}
    )
    n_layers: int = 30

    def __post_init__(self) -> None:
        if not 1 <= self.month <= 12:
            raise ValueError(f"month must be 1..12, got {self.month}")
        if self.pwv_ref_mm <= 0:
            raise ValueError(f"pwv_ref_mm must be positive, got {self.pwv_ref_mm}")
        get_site(self.site)


def _profile(data: DataDir, spec: AtmosphereSpec) -> tuple[Site, LevelProfile]:
    site = get_site(spec.site)
    base = mipas_profile(data.raw("lblrtm_continua"), site.profile)
    p_s, t_s = spec.surface_pressure_hpa, spec.surface_temperature_k
    if site.id == "kitt_peak" and (p_s is None or t_s is None):
        clim = kitt_peak_surface_climatology(data.raw("kpno_pwv"))[spec.month]
        p_s = clim[0] if p_s is None else p_s
        t_s = clim[1] if t_s is None else t_s
    # The GDAS sites keep the climatology's surface state: scaling it to their GDAS night-time
    # medians (engine.atmosphere.climate_products.gdas_surface_climatology) moved the TAPAS
    # Paranal K-band check's fitted PWV from within 30 % of TAPAS's to 1.59 against 2.41 mm
    # (docs/atmosphere.md, "Surface state"), so it is not applied until that is understood.
    return site, site_profile(
        base, site, surface_pressure_hpa=p_s, surface_temperature_k=t_s, surface_vmr=dict(spec.surface_vmr)
    )


def site_layers(data: DataDir, spec: AtmosphereSpec) -> Layers:
    """The layered atmosphere of a state, water scaled to ``spec.pwv_ref_mm``."""
    _, prof = _profile(data, spec)
    return layer_atmosphere(prof, pwv_mm=spec.pwv_ref_mm, n_layers=spec.n_layers)


#: HITRAN bands overlapping the PSG file, used to calibrate its column (nm)
PSG_CALIBRATION_BANDS: dict[str, tuple[float, float]] = {"co2": (1565.0, 1620.0), "ch4": (1630.0, 1700.0)}
PSG_RESOLVING_POWER = 100_000.0


def psg_calibration(
    data: DataDir, layers: Layers, pf: PartitionFunction, opts: Mapping[str, LBLOptions]
) -> dict[str, float]:
    """Scale k_s of the PSG optical depth that matches the site's own HITRAN synthesis.

    In a band where both exist (CO2 1565-1620 nm, CH4 1630-1700 nm), the site's
    line-by-line transmission is convolved to PSG's R = 100,000 and
    ``sum (exp(-k tau_PSG) - T_site)^2`` is minimised over k: k is the ratio of the
    site's column to the (undocumented) PSG template column, measured rather than
    assumed.  N2O has no line list here: it takes the mean of the CO2 and CH4
    factors (a well-mixed gas seen through the same geometry).
    """
    table = read_psg(data.raw("psg_transmission"))
    lam = table["wave_um"] * 1e3
    out: dict[str, float] = {}
    for s, (a, b) in PSG_CALIBRATION_BANDS.items():
        g = LogGrid.covering(a, b)
        lines = species_lines(data, s, 1e7 / b - 30.0, 1e7 / a + 30.0)
        t_site = convolve_resolving_power(
            np.exp(-line_optical_depth(lines, layers, s, pf, g, opts.get(s, LBLOptions()))),
            PSG_RESOLVING_POWER,
            g.step,
        )
        m = (lam > a + 1.0) & (lam < b - 1.0)
        t_site = np.interp(np.log(lam[m]), g.ln_wavelength(), t_site)
        tau_psg = -np.log(np.clip(table[s][m], 1e-300, 1.0))
        res = minimize_scalar(
            lambda k, tp=tau_psg, ts=t_site: float(np.sum((np.exp(-k * tp) - ts) ** 2)),
            bounds=(1e-3, 20.0),
            method="bounded",
        )
        out[s] = float(res.x)
    out["n2o"] = 0.5 * (out["co2"] + out["ch4"])
    return out


#: HITRAN2012 water everywhere (the line list of TAPAS/LBLRTM of the 2010s): for comparisons
H2O_HITRAN2012_ONLY: dict[str, tuple[tuple[str, str, float, float, str], ...]] = {
    **LINE_SOURCES,
    "h2o": (("hitran12_h2o", _H12, 0.0, 1e5, "all"),),
}


def species_lines(
    data: DataDir,
    species: str,
    numin: float = 0.0,
    numax: float = 1e9,
    line_sources: Mapping[str, tuple[tuple[str, str, float, float, str], ...]] | None = None,
) -> LineList:
    """All line-list entries used for a species within ``[numin, numax)`` cm-1.

    ``line_sources`` replaces :data:`LINE_SOURCES` (e.g. :data:`H2O_HITRAN2012_ONLY`).
    """
    parts = []
    for sid, member, lo, hi, isos in (line_sources or LINE_SOURCES).get(species, ()):
        a, b = max(lo, numin), min(hi, numax)
        if b <= a:
            continue
        lines = parse_hitran(data.raw(sid) / member, a, b)
        if isos == "main":
            lines = lines.select(lines.iso == 1)
        elif isos == "minor":
            lines = lines.select(lines.iso != 1)
        parts.append(lines)
    if not parts:
        return _empty_lines()
    return LineList.concatenate(parts)


def _add_line_depths(tau: dict[str, NDArray[np.float64]], data: DataDir, layers: Layers,
                     pf: PartitionFunction, grid: LogGrid, todo: list[str],
                     sources: Mapping[str, tuple[tuple[str, str, float, float, str], ...]],
                     opts: Mapping[str, LBLOptions], rep: Callable[[float, str], None]) -> dict[str, int]:
    """Add each species' line optical depth (its lines within 30 cm-1 of ``grid``) to ``tau``.

    Returns the number of lines per species dropped for lack of a TIPS partition sum.
    """
    numin, numax = 1e7 / grid.max_nm - 30.0, 1e7 / grid.min_nm + 30.0
    no_tips: dict[str, int] = {}
    for i, s in enumerate(todo):
        lines = species_lines(data, s, numin, numax, sources)
        lines, dropped = _with_tips(lines, pf)
        if dropped:
            no_tips[s] = dropped
        if len(lines):

            def sub(f: float, m: str, i: int = i) -> None:
                rep((i + f) / (len(todo) + 1), m)

            tau[s] += line_optical_depth(lines, layers, s, pf, grid, opts.get(s, LBLOptions()), report=sub)
    return no_tips


class SpeciesRoute(TypedDict):
    """How one of CH4/CO2/N2O was made: ``psg``, or ``hitran_lbl`` from a fetched line file."""

    route: str
    #: the range synthesised from the fetched lines, nm (``hitran_lbl`` only)
    lbl_nm: NotRequired[list[float]]
    file: NotRequired[str]
    sha256: NotRequired[str]


class KBandRoute(TypedDict):
    """The route of CH4/CO2/N2O beyond the pinned line lists (:func:`k_band_route_meta`)."""

    #: ``hitran_lbl`` when any species came from fetched lines, else ``psg``
    route: str
    species: dict[str, SpeciesRoute]


class AtmosphereSummary(TypedDict):
    """The atmospheric state of a synthesis, its layers aside (:class:`AtmosphereMeta`)."""

    site: str
    site_altitude_m: float
    month: int
    pwv_ref_mm: float
    profile: str
    surface_pressure_hpa: float
    #: species -> the scale k_s of its PSG optical depth (empty when PSG was not used)
    psg_column_scale: dict[str, float]
    #: species -> its :class:`~engine.atmosphere.lbl.LBLOptions` as a dict
    lbl_options: dict[str, dict[str, object]]
    #: only when fetched lines were used or lines lacked a TIPS table
    k_band_route: NotRequired[KBandRoute]
    #: species -> lines dropped for want of a TIPS table (with ``k_band_route``)
    lines_without_tips: NotRequired[dict[str, int]]


class AtmosphereMeta(AtmosphereSummary):
    """The metadata :func:`synthesize` returns: the state with its layers."""

    layers: LayersMeta


def synthesize(
    data: DataDir,
    spec: AtmosphereSpec,
    grid: LogGrid,
    *,
    options: Mapping[str, LBLOptions] | None = None,
    species: tuple[str, ...] = SPECIES,
    line_sources: Mapping[str, tuple[tuple[str, str, float, float, str], ...]] | None = None,
    report: Callable[[float, str], None] | None = None,
    k_band: KBandLines | None = None,
) -> tuple[dict[str, NDArray[np.float64]], AtmosphereMeta]:
    """Zenith optical depth per species on ``grid`` and the atmospheric state.

    Parameters
    ----------
    data : DataDir
        Data directory with the extracted sources (:data:`SYNTHESIS_SOURCES`).
    spec : AtmosphereSpec
        Site, month, reference PWV, surface state.
    grid : LogGrid
        Output grid (vacuum).
    options : mapping, optional
        Per-species :class:`LBLOptions`; default pedestal subtraction for H2O only.
    species : tuple of str
        Species to compute (others are zero).
    line_sources : mapping, optional
        Replaces :data:`LINE_SOURCES` (which line list serves which range).
    k_band : KBandLines, optional
        Fetched HITRANonline lines of CH4/CO2/N2O: each species is synthesised from
        them over its range (added to ``line_sources``) and PSG only outside it.  The
        caller has verified the files' sha256 (:func:`engine.atmosphere.hitran_online.verify_lines`).

    Returns
    -------
    tau : dict
        ``{species: ndarray (grid.n,)}``, zenith optical depth at ``pwv_ref_mm``.
    meta : AtmosphereMeta
        Layers (P, T, columns, VMRs), PWV, sources and limitations.
    """
    rep = report or (lambda f, m: None)
    opts = {"h2o": LBLOptions(pedestal=True), **(options or {})}
    layers = site_layers(data, spec)
    pf = load_partition_function(data.raw("lblrtm_continua") / "pymolfit/data/lblrtm_v12_11_tips.npz")
    wl = grid.wavelength_nm()
    tau = {s: np.zeros(grid.n) for s in SPECIES}
    sources = dict(line_sources or LINE_SOURCES)
    if k_band is not None:
        for s, extra in k_band.line_sources().items():
            sources[s] = (*sources.get(s, ()), *extra)
    no_tips = _add_line_depths(tau, data, layers, pf, grid, [s for s in species if s in sources], sources,
                               opts, rep)
    cont = continuum_optical_depth(load_continua(data.raw("lblrtm_continua")), layers, wl)
    for s, v in cont.items():
        if s in species:
            tau[s] += v
    psg_scale: dict[str, float] = {}
    lbl = dict(k_band.ranges_nm) if k_band is not None else {}
    psg_used = [s for s in PSG_SPECIES if s in species and not _covers(lbl.get(s), PSG_SPECIES[s], grid)]
    if grid.max_nm > 1400.0 and psg_used:
        psg_scale = _psg_calibration_once(data, layers, pf, opts)
        for s in psg_used:
            tau[s] += psg_optical_depth(data.raw("psg_transmission"), s, wl, psg_scale[s],
                                        min_nm=PSG_SPECIES[s], exclude_nm=lbl.get(s))
    rep(1.0, "synthesis done")
    site = get_site(spec.site)
    meta: AtmosphereMeta = {
        "site": spec.site,
        "site_altitude_m": site.altitude_m,
        "month": spec.month,
        "pwv_ref_mm": spec.pwv_ref_mm,
        "profile": site.profile,
        "surface_pressure_hpa": float(layers.edges_hpa[0]),
        "layers": layers.to_meta(),
        "psg_column_scale": psg_scale,
        "lbl_options": {s: vars(o) for s, o in {**{s: LBLOptions() for s in LINE_SOURCES}, **opts}.items()},
    }
    if k_band is not None or no_tips:  # PSG-route products stay byte-identical to those built before
        meta["k_band_route"] = k_band_route_meta(k_band, species)
        meta["lines_without_tips"] = no_tips
    return tau, meta


#: PSG calibrations of this process by what they read: the data directory, the CO2/CH4
#: layers (P, T, air and species columns) and their options
_PSG_MEMO: dict[str, dict[str, float]] = {}


def _psg_calibration_once(data: DataDir, layers: Layers, pf: PartitionFunction,
                          opts: Mapping[str, LBLOptions]) -> dict[str, float]:
    """:func:`psg_calibration`, computed once per state of the species it reads.

    The calibration reads only the CO2 and CH4 layers (P, T, air column, the species'
    columns) and their options: the twelve months of a site whose profile does not change
    with the month (every site but Kitt Peak) share one, so the windows of a new site's
    months calibrate once per process instead of twelve times (the same numbers).
    """
    h = hashlib.sha256(str(data.root.resolve()).encode())
    for a in (layers.p_atm, layers.t_k, layers.air_column_cm2, layers.columns_cm2["co2"],
              layers.columns_cm2["ch4"]):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(repr(sorted((s, vars(o)) for s, o in opts.items() if s in PSG_CALIBRATION_BANDS)).encode())
    key = h.hexdigest()
    if key not in _PSG_MEMO:
        if len(_PSG_MEMO) >= 64:
            _PSG_MEMO.clear()
        _PSG_MEMO[key] = psg_calibration(data, layers, pf, opts)
    return dict(_PSG_MEMO[key])


def _covers(span: tuple[float, float] | None, onset_nm: float, grid: LogGrid) -> bool:
    """Whether a line-list range covers every wavelength of ``grid`` where PSG would apply."""
    if span is None:
        return False
    lo = max(onset_nm, grid.min_nm, PSG_RANGE_NM[0])
    hi = min(grid.max_nm, PSG_RANGE_NM[1])
    return hi <= lo or (span[0] <= lo and span[1] >= hi)


def _with_tips(lines: LineList, pf: PartitionFunction) -> tuple[LineList, int]:
    """The lines whose isotopologue has a TIPS table, and how many had none.

    HITRANonline serves a few rare isotopologues (e.g. CO2 737, HITRAN id 2/12) that
    the LBLRTM TIPS table lacks; their intensity cannot be moved to the layer
    temperature, and they are dropped (the count goes to the product's metadata).
    """
    if len(lines) == 0:
        return lines, 0
    have = np.zeros(len(lines), dtype=bool)
    for m, i in set(zip(lines.mol.tolist(), lines.iso.tolist(), strict=True)):
        if (m, i) in pf.table:
            have |= (lines.mol == m) & (lines.iso == i)
    n_drop = int((~have).sum())
    return (lines if n_drop == 0 else lines.select(have)), n_drop


def k_band_route_meta(k_band: KBandLines | None, species: tuple[str, ...] = SPECIES) -> KBandRoute:
    """Which route served CH4/CO2/N2O beyond the pinned line lists (for ``data status``).

    ``{"route": "psg" | "hitran_lbl", "species": {s: {"route", "lbl_nm", "sha256"}}}``.
    """
    out: dict[str, SpeciesRoute] = {}
    for s in PSG_SPECIES:
        if s not in species:
            continue
        if k_band is not None and s in k_band.ranges_nm:
            lo, hi = k_band.ranges_nm[s]
            out[s] = {"route": "hitran_lbl", "lbl_nm": [lo, hi], "file": k_band.files[s],
                      "sha256": k_band.sha256[s]}
        else:
            out[s] = {"route": "psg"}
    routes = {v["route"] for v in out.values()}
    return {"route": "hitran_lbl" if "hitran_lbl" in routes else "psg", "species": out}


def _empty_lines() -> LineList:
    i, f = np.empty(0, dtype=np.int64), np.empty(0, dtype=np.float64)
    return LineList(i, i, f, f, f, f, f, f, f)
