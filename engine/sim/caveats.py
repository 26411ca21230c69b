"""Caveats of a budget that follow from where the telluric templates come from.

Beyond 1.8 um the products take CH4 and CO2 (and N2O over all of 1.4-2.5 um) from one
NASA PSG per-species transmittance, scaled to each site by a column factor
(:mod:`engine.atmosphere.psg`): ``tau_s^site = k_s^site tau_s^PSG``.  The true
(``site``) and the mismatched (``mismatch_site``, the "K-profile") templates of those
species are therefore the same spectrum times two numbers: no line-shape difference,
only a depth scale ``k^site / k^mismatch``.  The forward model fits one scale per
species (``alpha_s``, for species deeper than ``microtelluric_depth``), which absorbs
that ratio exactly, so ``forward_model_mismatch`` carries no CH4/CO2/N2O mismatch there,
and ``ccf_division_mismatch`` sees only their depth error.  A budget over such ranges
says so in its warnings: the mismatch methods there measure the H2O, O2 and other
species' mismatch, not these three.

Products built on the HITRAN line-by-line route (``telluric-rv data fetch-hitran``;
:mod:`engine.atmosphere.hitran_online`) synthesise those species from their lines at
each site's layers over the fetched range: the result's data provenance then names
the line files (``hitran_lines/<species>/<lo>-<hi>nm``), and the caveat is limited to
what PSG still serves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from engine.atmosphere.hitran_online import parse_line_checksum_key
from engine.atmosphere.psg import PSG_RANGE_NM
from engine.atmosphere.synthesis import PSG_SPECIES

__all__ = ["MISMATCH_METHODS", "dry_species_warnings", "psg_species_ranges"]

#: the methods whose templates come from the mismatch site
MISMATCH_METHODS: tuple[str, ...] = ("ccf_division_mismatch", "forward_model_mismatch")


def psg_species_ranges(data_checksums: Mapping[str, str] | None = None) -> dict[str, tuple[float, float]]:
    """Vacuum nm range over which each species' optical depth is PSG's (scaled per site).

    With ``data_checksums`` naming fetched HITRAN line files (``hitran_lines/...``),
    their ranges are taken out: a species they cover entirely is absent; one covered
    at one end keeps the rest; one covered in the middle keeps its whole range (the
    caveat stays, conservatively).
    """
    lo, hi = PSG_RANGE_NM
    spans = {s: (max(lo, start), hi) for s, start in PSG_SPECIES.items()}
    for key in data_checksums or {}:
        parsed = parse_line_checksum_key(str(key))
        if parsed is None or parsed[0] not in spans:
            continue
        s, a, b = parsed
        p0, p1 = spans[s]
        if a <= p0 and b >= p1:
            del spans[s]
        elif a <= p0 < b:
            spans[s] = (b, p1)
        elif a < p1 <= b:
            spans[s] = (p0, a)
    return spans


def dry_species_warnings(config: Any, ranges: Sequence[Any], *,
                         data_checksums: Mapping[str, str] | None = None,
                         methods: Sequence[str] | None = None) -> tuple[str, ...]:
    """Warnings for the ranges whose CH4/CO2/N2O templates are one PSG spectrum rescaled.

    Parameters
    ----------
    config : SimulationConfig
        ``species``, ``site``, ``mismatch_site``, ``include_tellurics``, ``methods``.
    ranges : sequence of WavelengthRange
        The budget's ranges (``id``, ``min_nm``, ``max_nm``).
    data_checksums : mapping, optional
        The result's data provenance (product id -> sha256).  The caveat is about the
        built telluric products: with other inputs (analytic, user spectra: no
        ``tellurics/...`` product among the checksums) it does not apply.  ``None``
        assumes the products.
    methods : sequence of str, optional
        The methods reported (default ``config.methods``); without a mismatch method
        there is nothing to warn about.

    Returns
    -------
    tuple of str
        One warning per distinct set of affected species, naming its ranges.
    """
    chosen = tuple(methods) if methods is not None else tuple(config.methods)
    mism = [m for m in MISMATCH_METHODS if m in chosen]
    if not mism or not config.include_tellurics or config.site == config.mismatch_site:
        return ()
    if data_checksums is not None and not any(str(k).startswith("tellurics/") for k in data_checksums):
        return ()
    spans = {s: r for s, r in psg_species_ranges(data_checksums).items() if s in config.species}
    groups: dict[tuple[str, ...], list[str]] = {}
    for r in ranges:
        hit = tuple(s for s, (lo, hi) in spans.items() if r.max_nm > lo and r.min_nm < hi)
        if hit:
            groups.setdefault(hit, []).append(str(r.id))
    out = []
    for species, names in groups.items():
        by_onset: dict[float, list[str]] = {}
        for sp in species:
            by_onset.setdefault(spans[sp][0], []).append(sp.upper())
        where = " and ".join(f"{' and '.join(v)} beyond {k:g} nm" for k, v in sorted(by_onset.items(),
                                                                                     reverse=True))
        them = "it" if len(species) == 1 else "them"
        others = [s.upper() for s in config.species if s not in species]
        rest = f", only that of {', '.join(others)}" if others else ""
        parts = []
        if "forward_model_mismatch" in mism:
            parts.append("forward_model_mismatch absorbs that scale exactly in its fitted species scales "
                         "(species deeper than microtelluric_depth)")
        if "ccf_division_mismatch" in mism:
            parts.append("ccf_division_mismatch sees only that depth error")
        out.append(
            f"ranges {', '.join(names)}: {where} {'comes' if len(species) == 1 else 'come'} from one PSG "
            "transmittance scaled per site, so for "
            f"{them} the mismatched templates ({config.mismatch_site}) differ from the true atmosphere "
            f"({config.site}) only by a depth scale: {'; '.join(parts)}. The mismatch budgets there hold no "
            f"line-shape mismatch of {' or '.join(s.upper() for s in species)}{rest}."
        )
    return tuple(out)
