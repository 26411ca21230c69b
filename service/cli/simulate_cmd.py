"""``telluric-rv simulate``: run (or reuse from cache) a simulation and print its budget.

``--json`` prints exactly the object ``POST /v1/budgets`` answers: both go through
:mod:`service.adapters.budgets` (request model -> engine config -> budget object).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from pydantic import ValidationError

from api_schemas import BudgetRequest, BudgetResponse, RangeSpec
from service.adapters.budgets import budget_response, plan_budget
from service.adapters.plan import InvalidRequest
from service.cli.progress import ProgressBars
from service.config import get_data_dir
from service.problems import field_errors

__all__ = ["add_star_source_arguments", "build_request", "cmd_simulate", "nights_argument", "prepare_star",
           "range_spec", "register"]


def add_star_source_arguments(p: Any) -> None:
    """``--star-source`` and ``--phoenix-url`` (simulate, reproduce, star)."""
    p.add_argument("--star-source", choices=["synthesis", "phoenix"], default="synthesis",
                   help="the star's spectrum: the built SME presets (default) or PHOENIX-ACES HiRes at the "
                        "preset's parameters, downloaded once into the data directory")
    p.add_argument("--phoenix-url", default=None, metavar="URL",
                   help="PHOENIX server or mirror holding HiResFITS/ (https://, http:// or file://; "
                        "default TELLURIC_RV_PHOENIX_URL, else the official server)")


def prepare_star(config: Any, data: Any, url: str | None) -> str | None:
    """Download (once) the star product of a ``star_source="phoenix"`` configuration.

    Returns ``None``, or the error message to print when the PHOENIX files cannot be had.
    """
    from engine.sim.inputs.stars import ensure_star
    from engine.stars.phoenix import PhoenixError
    from service.config import ENV_PHOENIX_URL, phoenix_url

    if config.star_source == "synthesis":
        return None
    base = url or phoenix_url()
    try:
        ensure_star(config, data, phoenix_url=base, timeout_s=30.0)
    except KeyError as exc:  # an unknown preset
        return str(exc.args[0]) if exc.args else repr(exc)
    except PhoenixError as exc:
        return (f"--star-source {config.star_source}: the PHOENIX spectra of {config.star} could not be had "
                f"from {base}: {exc}\nfix: run this once on a machine that is online (the files land in "
                f"{data.root}), or point --phoenix-url / {ENV_PHOENIX_URL} at a mirror holding the server's "
                "HiResFITS/ layout (file:///path or http://host/...), or use --star-source synthesis")
    return None


def register(sub: Any) -> None:
    p = sub.add_parser("simulate", help="simulate a year of observations and print the RV error budget")
    p.add_argument("--star", default=None,
                   help="stellar preset (GET /v1/stars: M2V, G2V, F5V ... M5V; default M2V)")
    p.add_argument("--teff", type=float, default=None, metavar="K",
                   help="a star by its parameters instead: Teff (with --logg, --mh), synthesised on "
                        "first use")
    p.add_argument("--logg", type=float, default=None, metavar="G", help="log10 surface gravity (cgs)")
    p.add_argument("--mh", type=float, default=None, metavar="Z", help="metallicity [M/H] (dex)")
    p.add_argument("--vsini-km-s", type=float, default=None, metavar="V",
                   help="v sin i of a star by parameters (km/s, default 2)")
    add_star_source_arguments(p)
    p.add_argument("--site", default="kitt_peak", help="site of the true atmosphere")
    p.add_argument("--mismatch-site", default="maunakea", help="site of the mismatched telluric templates")
    p.add_argument("--resolving-power", type=float, default=120_000.0, help="R = lambda/FWHM")
    p.add_argument("--sampling", type=float, default=3.0, help="pixels per resolution element")
    p.add_argument("--nights", type=int, default=365, help="number of nights")
    p.add_argument("--bc-amplitude-km-s", type=float, default=10.7, help="barycentric amplitude A")
    p.add_argument("--target-ra-deg", type=float, default=None, metavar="DEG",
                   help="a real target (nights.target, with --target-dec-deg): right ascension, ICRS deg; "
                        "each night at its best hour of astronomical night, unobservable nights skipped")
    p.add_argument("--target-dec-deg", type=float, default=None, metavar="DEG",
                   help="the target's declination, ICRS deg")
    p.add_argument("--start", default=None, metavar="YYYY-MM-DD",
                   help="the first night (nights.start; only the month and day count); default 1 January, "
                        "or with a target the start that places the nights in its season")
    p.add_argument("--max-airmass", type=float, default=2.0,
                   help="highest airmass observed (nights.max_airmass, default 2)")
    p.add_argument("--seed", type=int, default=None, help="seed of the nights model")
    p.add_argument("--min-nm", type=float, default=350.0, help="coverage lower edge (nm)")
    p.add_argument("--max-nm", type=float, default=2500.0, help="coverage upper edge (nm)")
    p.add_argument("--n-orders", type=int, default=230, help="orders over the coverage")
    p.add_argument(
        "--method", action="append", dest="methods", help="method to run (repeatable; default all)"
    )
    p.add_argument("--snr-photon", type=float, default=100.0, help="SNR per pixel of the photon limit")
    p.add_argument("--snr-weights", type=float, default=400.0, help="SNR per pixel in the order weights")
    p.add_argument("--fit-microtellurics", action="store_true", help="fit micro-telluric species too")
    p.add_argument(
        "--range",
        action="append",
        dest="ranges",
        metavar="INSTRUMENT_OR_BAND_OR_MIN-MAX",
        help="range to report (repeatable; default every preset inside the coverage)",
    )
    p.add_argument("--json", action="store_true", help="print the budget object of POST /v1/budgets")
    p.add_argument("--workers", type=int, default=1,
                   help="processes for the per-order tasks (local pool or --scheduler local; default 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the per-order tasks on a Dask cluster: a scheduler address (tcp://host:8786) "
                        "or 'local' (a LocalCluster of --workers processes); never changes results")
    p.add_argument(
        "--analytic-inputs",
        action="store_true",
        help="demo mode: analytic Gaussian-line spectra instead of the data products",
    )
    p.set_defaults(func=cmd_simulate)


def range_spec(text: str) -> RangeSpec:
    """``"NEID"``, ``"J"`` or ``"1100-1300"`` as a request range (engine's parser)."""
    from engine.sim.setup.ranges import resolve_range

    wr = resolve_range(text)
    if wr.kind in ("instrument", "band"):
        return RangeSpec.model_validate({"preset": wr.id})
    return RangeSpec(min_nm=wr.min_nm, max_nm=wr.max_nm)


def star_argument(args: argparse.Namespace) -> str | dict[str, Any]:
    """``--star ID``, or ``--teff --logg --mh [--vsini-km-s]`` as a request's ``star`` object."""
    params = {"teff_k": args.teff, "logg": args.logg, "m_h": args.mh}
    if all(v is None for v in params.values()) and args.vsini_km_s is None:
        return str(args.star or "M2V")
    if args.star is not None:
        raise ValueError("give either --star or --teff/--logg/--mh, not both")
    flags = {"teff_k": "--teff", "logg": "--logg", "m_h": "--mh"}
    missing = [flags[k] for k, v in params.items() if v is None]
    if missing:
        raise ValueError(f"a star by parameters needs --teff, --logg and --mh (missing {', '.join(missing)})")
    star: dict[str, Any] = dict(params)
    if args.vsini_km_s is not None:
        star["vsini_km_s"] = args.vsini_km_s
    return star


def nights_argument(args: argparse.Namespace) -> dict[str, Any]:
    """The request's ``nights`` object: ``--nights``, ``--bc-amplitude-km-s``, ``--seed``, ``--start``,
    ``--max-airmass`` and a target from ``--target-ra-deg`` and ``--target-dec-deg`` (both or neither)."""
    nights: dict[str, Any] = {"n_nights": args.nights, "bc_amplitude_km_s": args.bc_amplitude_km_s,
                              "seed": args.seed, "max_airmass": args.max_airmass}
    ra, dec = getattr(args, "target_ra_deg", None), getattr(args, "target_dec_deg", None)
    if (ra is None) != (dec is None):
        raise ValueError("a target needs both --target-ra-deg and --target-dec-deg")
    if ra is not None:
        nights["target"] = {"ra_deg": ra, "dec_deg": dec}
    if getattr(args, "start", None) is not None:
        nights["start"] = args.start
    return nights


def build_request(args: argparse.Namespace) -> BudgetRequest:
    """The API request the command line describes (validated like an HTTP body)."""
    body: dict[str, Any] = {
        "star": star_argument(args),
        "star_source": args.star_source,
        "site": args.site,
        "mismatch_site": args.mismatch_site,
        "resolving_power": args.resolving_power,
        "sampling_px_per_resel": args.sampling,
        "nights": nights_argument(args),
        "coverage": {"min_nm": args.min_nm, "max_nm": args.max_nm, "n_orders": args.n_orders},
        "snr_photon": args.snr_photon,
        "snr_weights": args.snr_weights,
        "fit_microtellurics": args.fit_microtellurics,
    }
    if args.methods:
        body["methods"] = args.methods
    if args.ranges:
        body["ranges"] = [range_spec(r).model_dump(exclude_none=True) for r in args.ranges]
    return BudgetRequest.model_validate(body)


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def print_table(budget: BudgetResponse, file: Any = None) -> None:
    """The budget as a plain-text table (m/s): photon limit, then RMS / 95% range per method."""
    out = file or sys.stdout
    methods = list(budget.ranges[0].methods) if budget.ranges else []
    head = f"{'range':<14} {'nm':>11} {'orders':>6} {'photon':>8}  " + "  ".join(f"{m:>24}" for m in methods)
    print(
        f"simulation {budget.simulation_id} (engine {budget.provenance.engine_version}); "
        "RMS / 95% range, m/s",
        file=out,
    )
    print(head, file=out)
    for r in budget.ranges:
        cells = "  ".join(
            f"{_fmt(r.methods[m].rms_m_s) + ' / ' + _fmt(r.methods[m].p95_range_m_s):>24}" for m in methods
        )
        print(
            f"{r.name:<14} {f'{r.min_nm:g}-{r.max_nm:g}':>11} {r.n_orders:>6} "
            f"{_fmt(r.photon_limited_m_s):>8}  {cells}",
            file=out,
        )
    if budget.nights_start is not None:
        skipped = "" if budget.nights_skipped is None else \
            f"; {budget.nights_skipped} skipped (the target could not be observed)"
        print(f"nights from {budget.nights_start}{skipped}", file=out)
    for w in budget.warnings:
        print(f"warning: {w}", file=out)


def cmd_simulate(args: argparse.Namespace) -> int:
    from engine.data import DataDir, ProductError
    from engine.sim import InputsSource, ResultCache, simulate
    from engine.sim.execution.executors import make_executor
    from engine.stars.marcs import MarcsGridError
    from engine.stars.synthesis import SynthesisUnavailable

    try:
        request = build_request(args)
        plan = plan_budget(request)
    except ValidationError as exc:
        for e in field_errors(exc.errors()):
            print(f"error: {e['field']}: {e['message']}", file=sys.stderr)
        return 2
    except (InvalidRequest, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.workers < 1 or (args.scheduler and args.scheduler != "local" and ":" not in args.scheduler):
        print(f"error: --workers {args.workers} / --scheduler {args.scheduler!r}: need workers >= 1 and "
              "'local' or a Dask scheduler address (tcp://host:8786)", file=sys.stderr)
        return 2
    data = get_data_dir()
    problem = prepare_star(plan.config, data, args.phoenix_url)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 3
    bars = ProgressBars(disable=None)
    try:
        source: InputsSource | DataDir = data
        if args.analytic_inputs:
            from engine.sim.inputs.stars import StarFromProducts
            from service.adapters.analytic import AnalyticInputs

            source = StarFromProducts(AnalyticInputs(), data)
        with make_executor(args.scheduler, max(1, args.workers)) as executor:
            result = simulate(plan.config, source, cache=ResultCache(data.simulations), progress=bars,
                              executor=executor, orders=plan.orders)
    except (ProductError, MarcsGridError, SynthesisUnavailable) as exc:  # data, or a star not synthesisable
        bars.close()
        print(f"error: {exc}", file=sys.stderr)
        return 3
    bars.close()
    budget = budget_response(result, plan)
    if args.json:
        print(budget.model_dump_json(indent=2))
    else:
        print_table(budget)
    return 0
