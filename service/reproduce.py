"""The study reproduced: tables, figures and a self-contained report for M2V and G2V.

``telluric-rv reproduce --out DIR`` (../shared/INTERFACE.md) runs the fiducial study of
../shared/METHOD.md for the M dwarf and the Sun (Kitt Peak truth, Maunakea K-profile
mismatch, R = 120,000, 365 nights, 230 orders, all five methods) through
:func:`engine.sim.simulate` (content-addressed cache: a second run only reads the
results back), then writes into ``DIR``:

- ``tables.json``: ``{star: {"instruments": {id: ROW}, "bands": {id: ROW},
  "comparison": {"380-900": ROW, "900-2500": ROW}}}`` with ROW
  ``{method: {"rms_m_s", "p95_range_m_s"}, ..., "photon_limited_m_s"}``;
- ``tables.md``: the same tables for people, with the perfect forward-model control
  stated explicitly;
- ``figures/*.png``: figures 1-8 of METHOD.md, per star where they are per star;
- ``report.html``: one page, figures embedded as base64 PNG, a sentence or two per
  table and figure, every input (data sources and products with checksums, engine
  version, configuration and seeds), and the known limitations of the inputs.

The budgets follow METHOD.md: nightly multi-order RV is the weighted mean of the
orders in a range with ``w_i = 1 / (sigma_photon,i^2 + RMS_tell,i^2)``, sigma_photon
at SNR 400 per pixel; the photon limit of a range is quoted at SNR 100 per pixel
(both parameters of :class:`StudyOptions`).  Ranges that do not overlap a reduced
simulation (``--min-nm/--max-nm`` quick looks) are left out of the tables and listed
in the report.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import html
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine import __version__
from engine.data import DataDir, ProductError, all_products, product_status, source_status
from engine.data.registry import SOURCES
from engine.sim import METHODS, ResultCache, SimulationConfig, budget, data_checksums, simulate
from engine.sim.presets import BANDS, COMPARISON, INSTRUMENTS, WavelengthRange
from service import figures as F

__all__ = [
    "COMPARISON",
    "CONTROL_METHOD",
    "FIGURE_CAPTIONS",
    "MissingDataError",
    "StudyOptions",
    "StudyOutput",
    "comparison_rows",
    "control_summary",
    "findings",
    "missing_products",
    "report_html",
    "run_study",
    "section_budgets",
    "spectra_from_inputs",
    "spectra_from_products",
    "study_config",
    "table_rows",
    "tables_document",
    "tables_markdown",
]

Progress = Callable[[str, float, str], None]

#: The perfect-knowledge forward model: the control that must sit at the numerical floor.
CONTROL_METHOD = "forward_model"
#: METHOD.md: the control "must return the injected RV to numerical precision (well under 1 mm/s)".
CONTROL_TOLERANCE_M_S = 1e-3
#: The four telluric-mitigation methods the tables compare (the control is stated apart).
TABLE_METHODS: tuple[str, ...] = tuple(m for m in METHODS if m != CONTROL_METHOD)


class MissingDataError(RuntimeError):
    """Data products the study needs are not built; says which ``data build`` to run."""

    def __init__(self, missing: Sequence[Mapping[str, Any]]) -> None:
        groups = sorted({str(p["group"]) for p in missing})
        self.missing = list(missing)
        self.command = "telluric-rv data build " + " ".join(f"--only {g}" for g in groups)
        counts = ", ".join(f"{g}: {sum(p['group'] == g for p in missing)}" for g in groups)
        first = missing[0]
        super().__init__(f"{len(missing)} data product(s) not built ({counts}; e.g. {first['id']} is "
                         f"{first['state']}); run `{self.command}` first")


@dataclass(frozen=True)
class StudyOptions:
    """What to run: the fiducial study by default; reductions for quick looks.

    Parameters
    ----------
    stars : tuple of str
        Star presets (the study: M2V and G2V).
    n_nights, n_orders : int, optional
        Override the configuration's 365 nights / 230 orders.
    min_nm, max_nm : float, optional
        Override the simulated range (350-2500 nm).  With ``n_orders`` unset, the
        number of orders is scaled to keep the fiducial order width
        (d lambda / lambda constant).
    snr_photon : float
        SNR per pixel of the quoted photon limit (METHOD.md: 100).
    snr_weights : float
        SNR per pixel of the photon term in the order weights (METHOD.md: 400).
    figure_dpi : int
        Resolution of the PNG figures.
    workers : int
        Processes for the per-order simulation tasks (an execution knob: never part of
        the cache key, never changes a result).
    overrides : dict
        Further :class:`engine.sim.SimulationConfig` fields (e.g. ``{"bc_amplitude_km_s": 30.0}``).
    """

    stars: tuple[str, ...] = ("M2V", "G2V")
    n_nights: int | None = None
    n_orders: int | None = None
    min_nm: float | None = None
    max_nm: float | None = None
    snr_photon: float = 100.0
    snr_weights: float = 400.0
    figure_dpi: int = 110
    workers: int = 1
    overrides: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class StudyOutput:
    """What :func:`run_study` wrote."""

    out: Path
    tables: Mapping[str, Any]
    tables_json: Path
    tables_md: Path
    figures: Mapping[str, Path]
    report: Path
    results: Mapping[str, Any]
    seconds: float
    cached: Mapping[str, bool]


# ----------------------------------------------------------------------------- configuration


def study_config(star: str, options: StudyOptions = StudyOptions()) -> SimulationConfig:
    """The fiducial :class:`SimulationConfig` for ``star``, with the options' reductions."""
    base = SimulationConfig(star=star, **dict(options.overrides))
    changes: dict[str, Any] = {}
    if options.n_nights is not None:
        changes["n_nights"] = int(options.n_nights)
    lo = base.min_nm if options.min_nm is None else float(options.min_nm)
    hi = base.max_nm if options.max_nm is None else float(options.max_nm)
    if not 0 < lo < hi:
        raise ValueError(f"need 0 < min_nm < max_nm, got min_nm={lo}, max_nm={hi}")
    if (lo, hi) != (base.min_nm, base.max_nm):
        changes["min_nm"], changes["max_nm"] = lo, hi
    if options.n_orders is not None:
        changes["n_orders"] = int(options.n_orders)
    elif "min_nm" in changes:  # keep the fiducial order width in ln(lambda)
        width = math.log(base.max_nm / base.min_nm) / base.n_orders
        changes["n_orders"] = max(1, round(math.log(hi / lo) / width))
    return dataclasses.replace(base, **changes) if changes else base


def missing_products(data: DataDir,
                     configs: Sequence[SimulationConfig] | None = None) -> list[dict[str, Any]]:
    """Status of the data products the configurations read that are not built and current.

    A product is needed when it belongs to the ``sites`` group (PWV climatology) or its
    id names a configuration's star, true site or mismatch site; without
    configurations, every registered product counts.
    """
    tokens = None if configs is None else {t for c in configs for t in (c.star, c.site, c.mismatch_site)}

    def needed(p: Any) -> bool:
        return tokens is None or p.group == "sites" or any(t in p.id.split("/") for t in tokens)

    return [st for p in all_products() if needed(p) and (st := product_status(p, data))["state"] != "built"]


# ----------------------------------------------------------------------------- tables


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _row(rb: Any) -> dict[str, Any]:
    row: dict[str, Any] = {
        m: {"rms_m_s": _finite(b.rms_m_s), "p95_range_m_s": _finite(b.p95_range_m_s)}
        for m, b in rb.methods.items()
    }
    row["photon_limited_m_s"] = _finite(rb.photon_limited_m_s)
    return row


def _sections() -> dict[str, Mapping[str, WavelengthRange]]:
    return {"instruments": INSTRUMENTS, "bands": BANDS, "comparison": COMPARISON}


def _covered(result: Any, ranges: Mapping[str, WavelengthRange]) -> dict[str, WavelengthRange]:
    centres = np.asarray(result.order_center_nm)
    return {k: r for k, r in ranges.items() if np.any((centres >= r.min_nm) & (centres <= r.max_nm))}


def section_budgets(result: Any, *, snr_photon: float = 100.0, snr_weights: float = 400.0
                    ) -> dict[str, dict[str, Any]]:
    """RangeBudgets per table section (``instruments``, ``bands``, ``comparison``).

    Only ranges holding at least one order centre of ``result`` are budgeted.
    """
    out: dict[str, dict[str, Any]] = {}
    for section, ranges in _sections().items():
        cov = _covered(result, ranges)
        rbs = budget(result, list(cov.values()), snr_photon=snr_photon, snr_weights=snr_weights)
        out[section] = dict(zip(cov, rbs, strict=True))
    return out


def tables_document(budgets: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """The ``tables.json`` object of ../shared/INTERFACE.md from per-star section budgets.

    Parameters
    ----------
    budgets : mapping star -> section -> range id -> RangeBudget
        As returned per star by :func:`section_budgets`.
    """
    return {
        star: {section: {rid: _row(rb) for rid, rb in secs.get(section, {}).items()}
               for section in _sections()}
        for star, secs in budgets.items()
    }


def _fmt(x: float | None) -> str:
    if x is None:
        return "n/a"
    ax = abs(x)
    if ax == 0:
        return "0"
    if ax < 1e-3 or ax >= 1e4:
        return f"{x:.2e}"
    return f"{x:.3g}" if ax < 100 else f"{x:.0f}"


def control_summary(tables: Mapping[str, Any]) -> dict[str, Any]:
    """Largest perfect-forward-model RMS and 95% range over all stars and ranges."""
    cells = [row[CONTROL_METHOD] for st in tables.values() for sec in st.values() for row in sec.values()
             if CONTROL_METHOD in row]
    rms = [c["rms_m_s"] for c in cells if c["rms_m_s"] is not None]
    p95 = [c["p95_range_m_s"] for c in cells if c["p95_range_m_s"] is not None]
    if not rms:
        return {"present": False}
    worst = max(rms)
    return {"present": True, "max_rms_m_s": worst, "max_p95_range_m_s": max(p95),
            "tolerance_m_s": CONTROL_TOLERANCE_M_S, "passes": worst < CONTROL_TOLERANCE_M_S}


def _control_sentence(ctrl: Mapping[str, Any]) -> str:
    if not ctrl.get("present"):
        return "The perfect forward-model control was not run in this study."
    verdict = ("at the numerical floor, as METHOD.md requires" if ctrl["passes"]
               else "ABOVE the required numerical floor: the extraction is not exact and the other "
                    "numbers must not be trusted")
    return (f"Control: the forward model with perfect knowledge of the telluric templates "
            f"(`{CONTROL_METHOD}`) returns the injected RV with at most {_fmt(ctrl['max_rms_m_s'])} m/s RMS "
            f"and {_fmt(ctrl['max_p95_range_m_s'])} m/s 95% range over every range and star of this study "
            f"(requirement: well under {CONTROL_TOLERANCE_M_S * 1e3:g} mm/s): {verdict}.")


#: Column order of the human-readable tables: the four telluric methods, then the control.
_SHOWN_METHODS: tuple[str, ...] = (*TABLE_METHODS, CONTROL_METHOD)


def _cell(row: Mapping[str, Any], method: str) -> str:
    if method not in row:
        return "-"
    return f"{_fmt(row[method]['rms_m_s'])} / {_fmt(row[method]['p95_range_m_s'])}"


def _head(first: str) -> list[str]:
    return [first, "nm", "orders", "photon limit SNR=100", *(f"{m} RMS / 95%" for m in _SHOWN_METHODS)]


def table_rows(tables: Mapping[str, Any], budgets: Mapping[str, Mapping[str, Mapping[str, Any]]],
               star: str, section: str) -> list[list[str]]:
    """Formatted rows (range, nm, orders, photon limit, method cells) of one star's section."""
    ranges = _sections()[section]
    rows = []
    for rid, row in tables[star][section].items():
        r, n = ranges[rid], budgets[star][section][rid].n_orders
        rows.append([rid, f"{r.min_nm:g}-{r.max_nm:g}", str(n), _fmt(row["photon_limited_m_s"]),
                     *(_cell(row, m) for m in _SHOWN_METHODS)])
    return rows


def comparison_rows(tables: Mapping[str, Any], budgets: Mapping[str, Mapping[str, Mapping[str, Any]]]
                    ) -> list[list[str]]:
    """Formatted rows of the M-vs-G comparison: each comparison range, one row per star."""
    rows = []
    for rid, r in COMPARISON.items():
        for star in tables:
            row = tables[star]["comparison"].get(rid)
            if row is not None:
                n = budgets[star]["comparison"][rid].n_orders
                rows.append([f"{rid} {star}", f"{r.min_nm:g}-{r.max_nm:g}", str(n),
                             _fmt(row["photon_limited_m_s"]), *(_cell(row, m) for m in _SHOWN_METHODS)])
    return rows


def _md(rows: Sequence[Sequence[str]], head: Sequence[str]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows), ""]


def tables_markdown(tables: Mapping[str, Any], budgets: Mapping[str, Mapping[str, Mapping[str, Any]]],
                    *, configs: Mapping[str, SimulationConfig], snr_photon: float = 100.0,
                    snr_weights: float = 400.0, inputs_desc: Mapping[str, str] | None = None) -> str:
    """``tables.md``: per star the instrument and band tables, then the M-vs-G comparison.

    All values in m/s: "RMS / 95%" is the RMS over nights of the weighted nightly
    multi-order RV and the 95th-percentile range of the nightly values; the perfect
    forward model (the control) is the last column and is stated in words on top.
    """
    inputs_desc = inputs_desc or {}
    out = ["# Telluric RV error budgets", "",
           f"Engine {__version__}. All values in m/s. \"RMS / 95%\": RMS over nights of the weighted "
           "nightly RV of the orders inside each range (weights 1/(sigma_photon^2 + RMS_tell^2), "
           f"sigma_photon at SNR {snr_weights:g}/pixel) and the 95th-percentile range of the nightly "
           f"values; photon limit at SNR {snr_photon:g} per pixel (continuum, per detector pixel).", "",
           _control_sentence(control_summary(tables)), ""]
    for star, secs in tables.items():
        cfg = configs[star]
        out += [f"## {star}", "",
                f"{cfg.n_nights} nights, {cfg.n_orders} orders over {cfg.min_nm:g}-{cfg.max_nm:g} nm, "
                f"R={cfg.resolving_power:g}, truth {cfg.site}, K-profile {cfg.mismatch_site}, "
                f"BC amplitude {cfg.bc_amplitude_km_s:g} km/s, seed {cfg.seed}.", ""]
        if star in inputs_desc:
            out += [f"Inputs: {inputs_desc[star]}.", ""]
        for section, title in (("instruments", "Instrument arms"), ("bands", "Photometric bands")):
            out += [f"### {title}", ""]
            if secs[section]:
                out += _md(table_rows(tables, budgets, star, section), _head("range"))
            else:
                out += ["No range of this section overlaps the simulation.", ""]
        out += [f"- {t}" for t in findings(tables, star)] + [""]
    out += ["## M dwarf vs Sun", ""]
    out += _md(comparison_rows(tables, budgets), _head("range, star"))
    return "\n".join(out)


def findings(tables: Mapping[str, Any], star: str, *, method: str = "ccf_no_correction") -> list[str]:
    """Sentences computed from one star's tables: worst bands, NIR vs visible, division gain."""
    secs = tables[star]
    out: list[str] = []
    bands = {k: r[method]["rms_m_s"] for k, r in secs["bands"].items()
             if method in r and r[method]["rms_m_s"] is not None}
    if bands:
        worst = sorted(bands, key=bands.__getitem__, reverse=True)[:3]
        out.append(f"{star}: worst bands without correction: "
                   + ", ".join(f"{b} ({_fmt(bands[b])} m/s)" for b in worst) + ".")
    inst = secs["instruments"]
    if "EFE_VIS" in inst and "EFE_NIR" in inst and method in inst["EFE_VIS"]:
        vis, nir = inst["EFE_VIS"][method]["rms_m_s"], inst["EFE_NIR"][method]["rms_m_s"]
        if vis is not None and nir is not None:
            rel = "exceeds" if nir > vis else "does not exceed"
            out.append(f"{star}: without correction the NIR arm ({_fmt(nir)} m/s) {rel} the visible arm "
                       f"({_fmt(vis)} m/s).")
    gains = []
    for k, r in secs["bands"].items():
        a, b = r.get(method, {}).get("rms_m_s"), r.get("ccf_division", {}).get("rms_m_s")
        if a and b is not None:
            gains.append((k, b / a))
    if gains:
        beaten = [k for k, g in gains if g < 1.0]
        out.append(f"{star}: division by the true telluric spectrum beats no correction in "
                   f"{len(beaten)} of {len(gains)} bands (ratio "
                   f"{_fmt(min(g for _, g in gains))}-{_fmt(max(g for _, g in gains))}).")
    return out


# ----------------------------------------------------------------------------- figures

#: Figure file stem -> (METHOD.md figure number, caption).
FIGURE_CAPTIONS: dict[str, tuple[int, str]] = {
    "fig1_spectra": (1, "The M-dwarf and solar model spectra and the Kitt Peak telluric transmission "
                        "(airmass 1, reference PWV) over the simulated range, at native resolution "
                        "(per-bin envelope)."),
    "rv_vs_bc": (2, "Example orders (star and tellurics, native resolution) and their nightly RV error "
                    "against the barycentric correction: the structured \"rastering\" of stellar lines "
                    "sweeping across fixed telluric lines."),
    "nightly_vs_conditions": (3, "Combined nightly RV error (weighted over all simulated orders) against "
                                 "airmass, PWV and BC for three methods. Where tellurics drive the error, "
                                 "the uncorrected RV correlates with PWV and BC; a good correction "
                                 "removes that correlation along with the scatter."),
    "orders_rms": (4, "RMS over nights of each order's RV error vs wavelength per method, with an "
                      "11-order moving average and the per-order photon limit at SNR 100."),
    "fig5_information_content": (5, "Per-order telluric RV error against the order's stellar RV "
                                    "information content (photon-limited precision at SNR 100), M dwarf "
                                    "vs Sun."),
    "band_budget": (6, "Per-band telluric RV error, RMS and 95th-percentile range, per method, with "
                       "the SNR=100 photon limit of each band marked (dashed)."),
    "rv_vs_time": (7, "Combined nightly RV vs time per method next to a 25 cm/s Earth-analog signal."),
    "residual_vs_depth": (8, "Forward-model flux residual RMS vs telluric absorption depth in 50 bins, "
                             "from the simulated fits: the K-profile residual is expected to grow with "
                             "line depth, the perfect-knowledge control to stay at the floor."),
}


Spectrum = tuple[np.ndarray, np.ndarray]  # (vacuum wavelength nm, flux or transmission)


def spectra_from_inputs(inputs: Any, *, month: int = 1) -> tuple[Spectrum, Spectrum]:
    """Star and true-site telluric transmission (zenith, reference PWV) from SimulationInputs.

    ``T = exp(-sum_s tau_s)`` at airmass 1 and the month's reference PWV.
    """
    star = (inputs.star_grid.wavelength_nm(), np.asarray(inputs.star_flux))
    tau = sum(np.asarray(t) for t in inputs.true.tau[month - 1].values())
    return star, (inputs.true.grid.wavelength_nm(), np.exp(-np.asarray(tau)))


def spectra_from_products(data: DataDir, stars: Sequence[str], *, site: str = "kitt_peak", month: int = 1,
                          min_nm: float | None = None, max_nm: float | None = None
                          ) -> tuple[dict[str, Spectrum], Spectrum]:
    """Native star spectra and one telluric transmission (airmass 1, reference PWV), from products.

    Uses :func:`engine.stars.load_star` and :func:`engine.atmosphere.load_telluric_state`
    / :func:`engine.atmosphere.transmission` (the stellar and telluric engines).

    Raises
    ------
    engine.data.ProductError
        A product is missing (the message names the ``data build`` command).
    """
    from engine.atmosphere import load_telluric_state, transmission
    from engine.stars.presets import STARS

    try:
        from engine.stars import load_star  # the contract (docs/architecture.md)
    except ImportError:  # pragma: no cover - until the package re-exports it
        from engine.stars.products import load_star

    out: dict[str, Spectrum] = {}
    for star in stars:
        spec = load_star(data, STARS[star], min_nm=min_nm, max_nm=max_nm)
        out[star] = (spec.grid.wavelength_nm(), np.asarray(spec.flux))
    state = load_telluric_state(data, site, month, min_nm=min_nm, max_nm=max_nm)
    tr = transmission(state, airmass=1.0, pwv_mm=float(state.pwv_ref_mm))
    return out, (state.grid.wavelength_nm(), np.asarray(tr["total"]))


def _figure1_panels(spectra: Mapping[str, Spectrum],
                    telluric: Spectrum | None) -> list[tuple[str, np.ndarray, np.ndarray]]:
    panels = [(f"{star} model spectrum (continuum-normalised, v sin i broadened)", wl, fl)
              for star, (wl, fl) in spectra.items()]
    if telluric is not None:
        panels.append(("telluric transmission, Kitt Peak, airmass 1, reference PWV", *telluric))
    return panels


# ----------------------------------------------------------------------------- report


def _img(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _html_table(rows: Sequence[Sequence[str]], head: Sequence[str]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:0.6em 0 1.4em;font-size:0.85em}
th,td{border:1px solid #bbb;padding:3px 6px;text-align:right}th{background:#eee}
td:first-child,th:first-child{text-align:left}
figure{margin:1.2em 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:0.9em;color:#444}code{background:#f4f4f4;padding:0 3px}
.warn{color:#a00}
"""


def report_html(
    *,
    tables: Mapping[str, Any],
    budgets: Mapping[str, Mapping[str, Mapping[str, Any]]],
    results: Mapping[str, Any],
    figures: Mapping[str, Path],
    data: DataDir,
    options: StudyOptions,
    skipped: Mapping[str, Sequence[str]],
    notes: Sequence[str] = (),
) -> str:
    """The self-contained ``report.html`` (figures embedded as base64 PNG)."""
    head_cols = [f"{h} (m/s)" if "/" in h or "limit" in h else h for h in _head("range")]
    parts = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             "<title>Telluric RV error budgets: the study reproduced</title>"
             f"<style>{_CSS}</style></head><body>",
             "<h1>Telluric RV error budgets: M dwarf and Sun</h1>",
             "<p>A year of nightly observations of each star through a varying Kitt Peak atmosphere, "
             "RVs measured per order with five telluric-mitigation methods (see METHOD.md), and the "
             "resulting RV error budgets per instrument arm and photometric band next to the "
             "photon-limited precision. Telluric error = RMS over nights of the weighted nightly RV of "
             "the orders inside a range (weights 1/(&sigma;<sub>photon</sub><sup>2</sup> + "
             f"RMS<sub>tell</sub><sup>2</sup>), &sigma;<sub>photon</sub> at SNR {options.snr_weights:g} "
             f"per pixel); 95% = 95th-percentile range of the nightly values; photon limit at SNR "
             f"{options.snr_photon:g} per pixel (SNR is per detector pixel, continuum).</p>",
             f"<p><b>{html.escape(_control_sentence(control_summary(tables)))}</b></p>",
             "<p>Inputs of these simulations: " + "; ".join(
                 f"{html.escape(star)}: {html.escape(str(res.provenance.get('inputs', 'not recorded')))}"
                 for star, res in results.items()) + ".</p>"]
    for star, secs in tables.items():
        parts.append(f"<h2>{html.escape(star)}</h2>")
        parts.append("<ul>" + "".join(f"<li>{html.escape(t)}</li>" for t in findings(tables, star)) + "</ul>")
        for section, title, text in (
            ("instruments", "Instrument arms",
             "Each instrument arm's telluric RV error per method, RMS / 95% range in m/s. The physical "
             "expectation: division by the true telluric spectrum removes most of the error (not all: "
             "the LSF convolution happens after the product), the K-profile corrections leave a residual "
             "set by the line-shape mismatch, and NIR arms suffer more than visible ones."),
            ("bands", "Photometric bands",
             "The same per photometric band. Expected worst without correction: J (water), K (water and "
             "CH4), with the O2 A band (760 nm) and water weighing on I and Z."),
        ):
            parts.append(f"<h3>{title}</h3><p>{text}</p>")
            if secs[section]:
                parts.append(_html_table(table_rows(tables, budgets, star, section), head_cols))
            else:
                parts.append("<p>No range of this section overlaps the simulation.</p>")
    parts.append("<h2>M dwarf vs Sun</h2><p>The same budget for both stars over the visible (380-900 nm) "
                 "and NIR (900-2500 nm) arms: a star's own RV information content (line density and "
                 "depth) sets how strongly the same tellurics bias it.</p>")
    parts.append(_html_table(comparison_rows(tables, budgets), ["range, star", *head_cols[1:]]))
    if any(skipped.values()):
        text = "; ".join(f"{star}: {', '.join(v)}" for star, v in skipped.items() if v)
        parts.append("<p>Ranges outside this (reduced) simulation, left out of the tables: "
                     f"{html.escape(text)}</p>")
    parts.append("<h2>Figures</h2>")
    if notes:
        parts.append("<ul>" + "".join(f"<li class='warn'>{html.escape(n)}</li>" for n in notes) + "</ul>")
    stars = list(tables)

    def order(item: tuple[str, Path]) -> tuple[int, int]:
        head = item[0].split("_", 1)[0]
        return FIGURE_CAPTIONS[_stem_key(item[0])][0], stars.index(head) if head in stars else -1

    for stem, path in sorted(figures.items(), key=order):
        num, cap = FIGURE_CAPTIONS[_stem_key(stem)]
        who = stem.split("_", 1)[0] if stem.split("_", 1)[0] in tables else " and ".join(tables)
        parts.append(f"<figure><img src='{_img(path)}' alt='figure {num}: {html.escape(stem)}'>"
                     f"<figcaption><b>Figure {num} ({html.escape(who)}).</b> {html.escape(cap)}"
                     "</figcaption></figure>")
    parts.append(_inputs_html(results, data, options))
    parts.append("</body></html>")
    return "\n".join(parts)


def _stem_key(stem: str) -> str:
    if stem in FIGURE_CAPTIONS:
        return stem
    return stem.split("_", 1)[1]


def _inputs_html(results: Mapping[str, Any], data: DataDir, options: StudyOptions) -> str:
    parts = ["<h2>Inputs</h2>", f"<p>Engine version <code>{html.escape(__version__)}</code>; "
             f"data directory <code>{html.escape(str(data.root))}</code>.</p>", "<h3>Simulations</h3>"]
    for star, res in results.items():
        cfg = dataclasses.asdict(res.config)
        cfg_rows = [[k, json.dumps(v, default=str)] for k, v in cfg.items()]
        parts.append(f"<h4>{html.escape(star)}: simulation <code>{html.escape(res.key)}</code></h4>")
        parts.append(_html_table(cfg_rows, ["parameter", "value"]))
        prov = json.dumps(res.provenance, indent=1, sort_keys=True, default=str)
        parts.append(f"<details><summary>provenance</summary><pre>{html.escape(prov)}</pre></details>")
    src_rows = []
    lims: dict[str, list[str]] = {}  # limitation text -> what it applies to
    for s in SOURCES.values():
        st = source_status(s, data)
        src_rows.append([s.id, s.requirement, s.filename, s.sha256, st["state"], s.citation])
        if s.limitations:
            lims.setdefault(s.limitations, []).append(f"source {s.id}")
    parts += ["<h3>Data sources (pinned archives)</h3>",
              _html_table(src_rows, ["id", "distribution", "file", "sha256", "state", "citation"])]
    prod_rows = []
    for p in all_products():
        st = product_status(p, data)
        prod_rows.append([p.id, st["state"], str(st.get("sha256") or ""), ", ".join(p.sources)])
        if p.limitations:
            lims.setdefault(p.limitations, []).append(f"product {p.id}")
    parts += ["<h3>Data products</h3>", _html_table(prod_rows, ["id", "state", "sha256", "sources"])]
    for star, res in results.items():
        for w in res.warnings:
            lims.setdefault(w, []).append(f"{star} simulation")
    parts.append("<h3>Known limitations of the inputs</h3>")
    if lims:
        items = []
        for text, where in lims.items():
            who = ", ".join(dict.fromkeys(where))
            items.append(f"<li><b>{html.escape(who)}</b>: {html.escape(text)}</li>")
        parts.append("<ul>" + "".join(items) + "</ul>")
    else:
        parts.append("<p>None recorded by the data sources, the data products or the simulations.</p>")
    return "\n".join(parts)


# ----------------------------------------------------------------------------- the study


def run_study(
    out: Path,
    data: DataDir,
    *,
    options: StudyOptions = StudyOptions(),
    cache: ResultCache | None = None,
    progress: Progress | None = None,
    inputs: Mapping[str, Any] | None = None,
    spectra: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    telluric: tuple[np.ndarray, np.ndarray] | None = None,
) -> StudyOutput:
    """Run (or read from the cache) the study and write tables, figures and the report.

    Parameters
    ----------
    out : Path
        Output folder (created).
    data : DataDir
        The data directory (products are read from it; its ``cache/simulations/`` is the default
        result cache).
    options : StudyOptions
    cache : ResultCache, optional
        Default ``ResultCache(data.simulations)``, the cache the CLI and the service share.
    progress : callable, optional
        ``progress(stage, fraction, message)``; engine stages are prefixed by the star.
    inputs : mapping star -> SimulationInputs, optional
        Pre-built inputs (tests: analytic spectra); default read from the data products.
    spectra, telluric : optional
        Native ``(wavelength_nm, flux)`` of each star and of a telluric transmission for
        figures 1 and 2; default taken from the inputs.

    Raises
    ------
    MissingDataError
        Data products are missing or stale (and no ``inputs`` were given).
    """
    t0 = time.perf_counter()
    configs = {star: study_config(star, options) for star in options.stars}
    if inputs is None and (missing := missing_products(data, list(configs.values()))):
        raise MissingDataError(missing)
    cache = cache if cache is not None else ResultCache(data.simulations)
    report = progress or (lambda stage, fraction, message: None)
    results: dict[str, Any] = {}
    cached: dict[str, bool] = {}
    for star, cfg in configs.items():
        star_inputs = None if inputs is None else inputs[star]
        sums = star_inputs.checksums if star_inputs is not None else data_checksums(cfg, data)
        cached[star] = cache.contains(cfg.key(sums))
        results[star] = simulate(
            cfg, data, cache=cache, inputs=star_inputs, workers=options.workers,
            progress=lambda stage, f, msg, star=star: report(f"{star} {stage}", f, msg),
        )
    report("tables", 0.0, "budgets per range")
    budgets = {star: section_budgets(res, snr_photon=options.snr_photon, snr_weights=options.snr_weights)
               for star, res in results.items()}
    tables = tables_document(budgets)
    skipped = {star: [rid for sec, ranges in _sections().items() for rid in ranges
                      if rid not in tables[star][sec]] for star in results}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tj = _write_text(out / "tables.json", json.dumps(tables, indent=2, allow_nan=False) + "\n")
    desc = {star: str(res.provenance.get("inputs", "")) for star, res in results.items()}
    tm = _write_text(out / "tables.md", tables_markdown(tables, budgets, configs=configs,
                                                          snr_photon=options.snr_photon,
                                                          snr_weights=options.snr_weights, inputs_desc=desc))
    report("tables", 1.0, "tables.json, tables.md")
    notes: list[str] = []
    native = _NativeSpectra(data, configs, inputs, spectra, telluric, notes, report)
    figs = _write_figures(out / "figures", results, options, native, _FigureStore(cache.root / "figures"),
                          report, notes)
    report("report", 0.0, "report.html")
    page = report_html(tables=tables, budgets=budgets, results=results, figures=figs, data=data,
                       options=options, skipped=skipped, notes=notes)
    rp = _write_text(out / "report.html", page)
    report("report", 1.0, str(rp))
    return StudyOutput(out=out, tables=tables, tables_json=tj, tables_md=tm, figures=figs, report=rp,
                       results=results, seconds=time.perf_counter() - t0, cached=cached)


def _write_text(path: Path, text: str) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


class _NativeSpectra:
    """Native spectra for figures 1-2, loaded once and only when a figure must be drawn."""

    def __init__(self, data: DataDir, configs: Mapping[str, SimulationConfig],
                 inputs: Mapping[str, Any] | None, spectra: Mapping[str, Spectrum] | None,
                 telluric: Spectrum | None, notes: list[str], report: Progress) -> None:
        self._args = (data, configs, inputs)
        self._value = (dict(spectra), telluric) if spectra is not None and telluric is not None else None
        self._notes, self._report = notes, report

    def get(self) -> tuple[dict[str, Spectrum], Spectrum | None]:
        if self._value is None:
            data, configs, inputs = self._args
            self._report("figures", 0.0, "native spectra for figures 1-2")
            try:
                if inputs is not None:
                    first = next(iter(configs))
                    self._value = ({star: spectra_from_inputs(inputs[star])[0] for star in configs},
                                   spectra_from_inputs(inputs[first])[1])
                else:
                    cfg = next(iter(configs.values()))
                    lo = min(c.min_nm for c in configs.values())
                    hi = max(c.max_nm for c in configs.values())
                    got, tel = spectra_from_products(data, list(configs), site=cfg.site, min_nm=lo, max_nm=hi)
                    self._value = (got, tel)
            except (ProductError, ImportError, KeyError, ValueError) as exc:
                self._notes.append(f"Figure 1 and the spectrum panels of figure 2 were not drawn: {exc}")
                self._value = ({}, None)
        return self._value


class _FigureStore:
    """Rendered PNGs keyed by what they show (result keys, options, figure code)."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def get(self, key: str) -> bytes | None:
        p = self.root / f"{key}.png"
        return p.read_bytes() if p.exists() else None

    def put(self, key: str, png: bytes) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        _write_bytes(self.root / f"{key}.png", png)


def _code_digest() -> str:
    h = hashlib.sha256()
    for mod in (F, sys.modules[__name__]):
        h.update(Path(str(mod.__file__)).read_bytes())
    return h.hexdigest()


def _figure_key(stem: str, results: Mapping[str, Any], options: StudyOptions) -> str:
    blob = json.dumps({"stem": stem, "results": {s: r.key for s, r in results.items()},
                       "dpi": options.figure_dpi, "snr_photon": options.snr_photon,
                       "snr_weights": options.snr_weights, "engine": __version__, "code": _code_digest()},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _write_bytes(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path


def _write_figures(folder: Path, results: Mapping[str, Any], options: StudyOptions, native: _NativeSpectra,
                   store: _FigureStore, report: Progress, notes: list[str]) -> dict[str, Path]:
    """Draw (or copy from the figure store) every figure; returns stem -> PNG path."""
    jobs: list[tuple[str, Mapping[str, Any], Callable[[], Any]]] = []

    def fig1() -> Any:
        spectra, telluric = native.get()
        panels = _figure1_panels(spectra, telluric)
        if not panels:
            raise F.FigureError("fig1_spectra", "no native spectra available")
        ylabels = ["normalised flux"] * len(spectra) + ["transmission"] * (telluric is not None)
        return F.spectra_figure(panels, ylabels=ylabels)

    jobs.append(("fig1_spectra", results, fig1))
    for star, res in results.items():
        for name in F.SIMULATION_FIGURES:
            def draw(name: str = name, star: str = star, res: Any = res) -> Any:
                kw: dict[str, Any] = {}
                if name == "rv_vs_bc":
                    spectra, telluric = native.get()
                    if star in spectra and telluric is not None:
                        kw["spectra"] = _order_spectra(res, spectra[star], telluric)
                return F.render_figure(name, res, **kw)

            jobs.append((f"{star}_{name}", {star: res}, draw))
    if len(results) >= 2:
        jobs.append(("fig5_information_content", results,
                     lambda: F.information_content_figure(results, snr_photon=options.snr_photon)))
    figs: dict[str, Path] = {}
    for k, (stem, deps, draw) in enumerate(jobs):
        key = _figure_key(stem, deps, options)
        png = store.get(key)
        if png is None:
            try:
                png = F.figure_png(draw(), dpi=options.figure_dpi)
            except F.FigureError as exc:
                notes.append(str(exc))
                continue
            store.put(key, png)
        figs[stem] = _write_bytes(folder / f"{stem}.png", png)
        report("figures", (k + 1) / len(jobs), stem)
    return figs


def _order_spectra(result: Any, star: tuple[np.ndarray, np.ndarray], telluric: tuple[np.ndarray, np.ndarray]
                   ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    out = {}
    swl, sfl = star
    twl, ttr = telluric
    for k in F._pick_orders(result, (628.0, 762.0, 1135.0, 2320.0)):
        lo, hi = float(result.order_min_nm[k]), float(result.order_max_nm[k])
        sel = (swl >= lo) & (swl <= hi)
        tsel = np.interp(swl[sel], twl, ttr)
        out[k] = (swl[sel], sfl[sel], tsel)
    return out
