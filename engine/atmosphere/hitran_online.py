"""HITRANonline line lists of the K-band dry species (CH4, CO2, N2O), fetched with HAPI.

The pinned sources hold no CH4/CO2 lines beyond 1.8 um and no N2O lines at all, so by
default those species come from one NASA PSG transmittance scaled per site
(:mod:`engine.atmosphere.psg`).  A user who is online can fetch their HITRAN lines
(every isotopologue of each molecule that HITRANonline serves) through the HITRAN
Application Programming Interface (``hitran-api``, Kochanov et al. 2016, JQSRT 177,
15) into the data directory; the telluric products are then built from them line by
line (:func:`engine.atmosphere.lbl.line_optical_depth`, the code that builds H2O and
O2), and PSG is used for those species only outside the fetched range.

Layout (under the data directory)::

    raw/hitran_online/<TABLE>.data      HAPI's table: 160-character HITRAN records
    raw/hitran_online/<TABLE>.header    HAPI's JSON header
    raw/hitran_online/manifest.json     per species: range, line count, sha256 of both files
    products/tellurics/k_band_route.json  the route the products are built with

Line files are not pinned by the registry (HITRANonline is no package index and its
answers may change with a database update): their sha256 are recorded when they are
fetched and checked before every build; a file that no longer matches is refused
(:class:`HitranLinesError`, saying how to fetch it again).  The line files' sha256 are
part of the telluric products' parameters, so their staleness keys, checksums and the
simulation keys follow the route automatically.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NotRequired, Protocol, TypedDict, cast

from engine.atmosphere.hitran import HITRAN_MOLECULE_IDS, parse_hitran
from engine.atmosphere.psg import PSG_SPECIES
from engine.data.layout import DataDir
from engine.data.store import read_json, sha256_file, write_json_atomic

__all__ = [
    "DEFAULT_MAX_NM",
    "DEFAULT_MIN_NM",
    "FOLDER",
    "K_BAND_SPECIES",
    "LINE_CHECKSUM_PREFIX",
    "ROUTES",
    "FetchedSpecies",
    "HitranFetchError",
    "HitranLinesError",
    "KBandLines",
    "KBandLinesParams",
    "LinesManifest",
    "fetch_hitran_lines",
    "folder",
    "k_band_lines",
    "line_checksum_key",
    "parse_line_checksum_key",
    "read_manifest",
    "select_route",
    "selected_route",
    "verify_lines",
]

#: the species fetched (the PSG species of :mod:`engine.atmosphere.synthesis`)
K_BAND_SPECIES: tuple[str, ...] = ("ch4", "co2", "n2o")
#: folder under ``raw/`` (not a registry source: nothing of it comes from the package index)
FOLDER = "hitran_online"
MANIFEST = "manifest.json"
ROUTE_FILE = "tellurics/k_band_route.json"
#: ``psg``: PSG transmittance scaled per site; ``hitran_lbl``: fetched HITRAN lines, line by line
ROUTES: tuple[str, ...] = ("psg", "hitran_lbl")
#: default fetch range: the PSG file's start to the telluric products' end (vacuum nm)
DEFAULT_MIN_NM = 1400.0
DEFAULT_MAX_NM = 2512.0
#: prefix of the line files' entries in a simulation's data provenance
LINE_CHECKSUM_PREFIX = "hitran_lines/"

Progress = Callable[[float, str], None]


class FetchedSpecies(TypedDict):
    """One species' entry in the manifest: what was fetched, and the sha256 of its files."""

    table: str
    molecule_id: int
    #: HITRAN global isotopologue ids
    iso_ids: list[int]
    min_nm: float
    max_nm: float
    numin_cm: float
    numax_cm: float
    n_lines: int
    #: file name (``<TABLE>.data``, ``<TABLE>.header``) -> sha256
    files: dict[str, str]
    fetched_at: str


class LinesManifest(TypedDict):
    """``raw/hitran_online/manifest.json``: the species fetched, HAPI's version and host."""

    species: dict[str, FetchedSpecies]
    hapi_version: NotRequired[str]
    host: NotRequired[str]


class _RouteChoice(TypedDict):
    """``products/tellurics/k_band_route.json``."""

    route: str


class _Hapi(Protocol):
    """What is used of the ``hapi`` module (HITRANonline's client)."""

    #: global isotopologue id -> [molecule id, local id, name, ...]
    ISO_ID: Mapping[int, Sequence[int | float | str]]
    VARIABLES: Mapping[str, object]
    LOCAL_TABLE_CACHE: MutableMapping[str, object]

    def db_begin(self, db: str, /) -> None: ...

    def fetch_by_ids(self, table: str, iso_ids: list[int], numin: float, numax: float, /) -> None: ...


class HitranFetchError(RuntimeError):
    """HITRANonline did not deliver a species' lines (offline, server error, empty answer)."""

    def __init__(self, species: str, detail: str) -> None:
        super().__init__(
            f"could not fetch the HITRAN lines of {species.upper()} from HITRANonline: {detail}. "
            "Check network access to hitran.org (HAPI's GLOBAL_HOST); offline, the telluric "
            "products keep using the PSG route for CH4/CO2/N2O."
        )
        self.species = species
        self.detail = detail

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return (type(self), (self.species, self.detail))


class HitranLinesError(RuntimeError):
    """Fetched line files are missing or differ from the sha256 recorded when fetched."""

    def __init__(self, message: str, *, species: str = "", path: str = "", expected: str = "",
                 actual: str = "") -> None:
        fix = (f"run `telluric-rv data fetch-hitran --species {species}` to fetch it again"
               if species else "run `telluric-rv data fetch-hitran`")
        super().__init__(
            f"{message}; {fix}, or `telluric-rv data build --k-band-lines psg` to build the "
            "products from PSG instead"
        )
        self.message = message
        self.species = species
        self.path = path
        self.expected = expected
        self.actual = actual

    def __reduce__(self) -> tuple[Callable[[str, str, str, str, str], HitranLinesError],
                                  tuple[str, str, str, str, str]]:  # picklable across builder processes
        return (_rebuild_lines_error, (self.message, self.species, self.path, self.expected, self.actual))


def _rebuild_lines_error(message: str, species: str, path: str, expected: str,
                         actual: str) -> HitranLinesError:
    return HitranLinesError(message, species=species, path=path, expected=expected, actual=actual)


def _psg_onset_nm(species: str) -> float:
    return PSG_SPECIES[species]


def _table(species: str) -> str:
    return species.upper()


def folder(data: DataDir) -> Path:
    """``raw/hitran_online`` of a data directory."""
    return data.raw(FOLDER)


def read_manifest(data: DataDir) -> LinesManifest:
    """The manifest of fetched lines (``{"species": {}}`` when nothing was fetched)."""
    path = folder(data) / MANIFEST
    if not path.exists():
        return {"species": {}}
    doc = cast(LinesManifest, read_json(path))
    doc.setdefault("species", {})
    return doc.copy()


def _hapi(species: str) -> _Hapi:
    try:
        with contextlib.redirect_stdout(sys.stderr):  # HAPI prints a banner on import
            import hapi
    except ImportError as exc:
        raise HitranFetchError(
            species, f"HAPI is not installed ({exc}); install it with `pip install 'telluric-rv[hitran]'` "
            "(hitran-api==1.2.2.0)"
        ) from exc
    module: _Hapi = hapi
    return module


def fetch_hitran_lines(
    data: DataDir,
    species: Iterable[str] = K_BAND_SPECIES,
    *,
    min_nm: float = DEFAULT_MIN_NM,
    max_nm: float = DEFAULT_MAX_NM,
    progress: Progress | None = None,
) -> LinesManifest:
    """Fetch the HITRAN lines of ``species`` over ``[min_nm, max_nm]`` and record their sha256.

    Each species is fetched with ``hapi.fetch_by_ids`` (every HITRAN isotopologue of
    the molecule, abundance-weighted intensities as HITRAN serves them) between
    ``nu = 1e7 / max_nm`` and ``1e7 / max(min_nm, onset)`` cm-1, where ``onset`` is
    where the products use PSG for it (1800 nm for CH4 and CO2, whose shorter
    wavelengths the pinned HITRAN2020 lists serve; 0 for N2O).  The table is written
    into a temporary folder, parsed (:func:`engine.atmosphere.hitran.parse_hitran`:
    160-character records, at least one line), then moved into
    ``raw/hitran_online/`` and the manifest updated atomically; species fetched
    earlier stay in it.

    Returns
    -------
    dict
        The updated manifest.

    Raises
    ------
    HitranFetchError
        When HAPI fails (no network, server error) or serves no line.
    ValueError
        For an unknown species or an empty range.
    """
    rep = progress or (lambda f, m: None)
    todo = list(dict.fromkeys(str(s).lower() for s in species))
    unknown = [s for s in todo if s not in K_BAND_SPECIES]
    if unknown or not todo:
        raise ValueError(f"species must be among {', '.join(K_BAND_SPECIES)}, got {unknown or todo}")
    if not 0.0 < min_nm < max_nm:
        raise ValueError(f"need 0 < min_nm < max_nm, got min_nm={min_nm}, max_nm={max_nm}")
    dest = folder(data)
    dest.mkdir(parents=True, exist_ok=True)
    hapi = _hapi(",".join(todo))
    manifest = read_manifest(data)
    for i, s in enumerate(todo):
        lo_nm = max(float(min_nm), _psg_onset_nm(s))
        if lo_nm >= max_nm:
            raise ValueError(f"{s}: nothing to fetch above {lo_nm:g} nm with max_nm={max_nm:g}")
        numin, numax = 1e7 / float(max_nm), 1e7 / lo_nm
        mol = HITRAN_MOLECULE_IDS[s]
        ids = sorted(int(g) for g, v in hapi.ISO_ID.items() if int(v[0]) == mol)
        table = _table(s)
        rep(i / len(todo), f"fetching {s.upper()} {numin:.1f}-{numax:.1f} cm-1 ({len(ids)} isotopologues)")
        n_lines, sums = _fetch_table(hapi, dest, s, table, ids, numin, numax)
        manifest["species"][s] = {
            "table": table,
            "molecule_id": mol,
            "iso_ids": ids,
            "min_nm": lo_nm,
            "max_nm": float(max_nm),
            "numin_cm": numin,
            "numax_cm": numax,
            "n_lines": n_lines,
            "files": sums,
            "fetched_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        manifest["hapi_version"] = str(getattr(hapi, "HAPI_VERSION", "unknown"))
        manifest["host"] = str(hapi.VARIABLES.get("GLOBAL_HOST", ""))
        write_json_atomic(dest / MANIFEST, manifest)
        rep((i + 1) / len(todo), f"{s.upper()}: {n_lines} lines")
    return manifest


def _fetch_table(hapi: _Hapi, dest: Path, s: str, table: str, ids: list[int], numin: float, numax: float
                 ) -> tuple[int, dict[str, str]]:
    """One species' table fetched by HAPI into a temporary folder, parsed, moved into ``dest``.

    Returns the number of lines and the sha256 of the ``.data`` and ``.header`` files.
    """
    with tempfile.TemporaryDirectory(dir=dest, prefix=".fetch-") as tmp:
        with contextlib.redirect_stdout(sys.stderr):
            try:
                hapi.db_begin(tmp)
                hapi.fetch_by_ids(table, ids, numin, numax)
            except Exception as exc:  # HAPI raises bare Exception for HTTP/URL errors
                raise HitranFetchError(s, str(exc) or type(exc).__name__) from exc
            finally:
                hapi.LOCAL_TABLE_CACHE.pop(table, None)
        files = {ext: Path(tmp) / f"{table}.{ext}" for ext in ("data", "header")}
        missing = [p.name for p in files.values() if not p.exists()]
        if missing:
            raise HitranFetchError(s, f"HAPI wrote no {', '.join(missing)}")
        try:
            lines = parse_hitran(files["data"])
        except ValueError as exc:
            raise HitranFetchError(s, f"the served table is not HITRAN records ({exc})") from exc
        if len(lines) == 0:
            raise HitranFetchError(s, f"no line between {numin:.1f} and {numax:.1f} cm-1")
        sums = {p.name: sha256_file(p) for p in files.values()}
        for p in files.values():
            os.replace(p, dest / p.name)
    return len(lines), sums


def verify_lines(data: DataDir, species: Iterable[str] | None = None,
                 expected: Mapping[str, str] | None = None) -> LinesManifest:
    """Re-hash the fetched files against the manifest (or ``expected``: species -> data sha256).

    Returns
    -------
    dict
        The manifest.

    Raises
    ------
    HitranLinesError
        When a species is not fetched, a file is missing, or its sha256 differs.
    """
    manifest = read_manifest(data)
    names = list(species) if species is not None else list(manifest["species"])
    for s in names:
        entry = manifest["species"].get(s)
        if entry is None:
            raise HitranLinesError(f"no HITRAN lines of {s.upper()} under {folder(data)}", species=s)
        for name, digest in entry["files"].items():
            want = digest
            if expected is not None and name.endswith(".data"):
                want = expected.get(s, digest)
            path = folder(data) / name
            if not path.exists():
                raise HitranLinesError(f"HITRAN line file {path} is missing", species=s, path=str(path))
            actual = sha256_file(path)
            if actual != want:
                raise HitranLinesError(
                    f"HITRAN line file {path} does not match its recorded sha256 (expected {want}, got "
                    f"{actual}): it was modified or truncated after it was fetched",
                    species=s, path=str(path), expected=want, actual=actual,
                )
    return manifest


def selected_route(data: DataDir) -> str:
    """The route the telluric products of ``data`` are built with (``psg`` unless chosen)."""
    path = data.product(ROUTE_FILE)
    if not path.exists():
        return "psg"
    route = str(cast(_RouteChoice, read_json(path)).get("route", "psg"))
    return route if route in ROUTES else "psg"


def select_route(data: DataDir, route: str) -> None:
    """Record the route of the telluric products (``data build --k-band-lines``).

    Choosing ``hitran_lbl`` requires fetched, intact line files (:func:`verify_lines`).
    """
    if route not in ROUTES:
        raise ValueError(f"route must be one of {ROUTES}, got {route!r}")
    if route == "hitran_lbl":
        manifest = verify_lines(data)
        if not manifest["species"]:
            raise HitranLinesError(f"no HITRAN lines fetched under {folder(data)}")
    choice: _RouteChoice = {"route": route}
    write_json_atomic(data.product(ROUTE_FILE), choice)


class _SpeciesLines(TypedDict):
    file: str
    min_nm: float
    max_nm: float
    sha256: str


class KBandLinesParams(TypedDict):
    """:class:`KBandLines` in a product's parameters (``k_band_lines``): JSON, part of its key."""

    route: str
    species: dict[str, _SpeciesLines]


@dataclass(frozen=True)
class KBandLines:
    """The fetched lines a product is built from.

    Attributes
    ----------
    ranges_nm : mapping
        species -> (min_nm, max_nm): where the species is synthesised from these lines
        (PSG is used only outside).
    files : mapping
        species -> file name under ``raw/hitran_online``.
    sha256 : mapping
        species -> sha256 of that file (as recorded in the product's parameters).
    """

    ranges_nm: Mapping[str, tuple[float, float]]
    files: Mapping[str, str]
    sha256: Mapping[str, str]

    def to_params(self) -> KBandLinesParams:
        """JSON form stored in a product's parameters (part of its staleness key)."""
        return {
            "route": "hitran_lbl",
            "species": {
                s: {"file": self.files[s], "min_nm": lo, "max_nm": hi, "sha256": self.sha256[s]}
                for s, (lo, hi) in sorted(self.ranges_nm.items())
            },
        }

    @staticmethod
    def from_params(params: KBandLinesParams) -> KBandLines:
        sp = params["species"]
        return KBandLines(
            ranges_nm={s: (float(v["min_nm"]), float(v["max_nm"])) for s, v in sp.items()},
            files={s: str(v["file"]) for s, v in sp.items()},
            sha256={s: str(v["sha256"]) for s, v in sp.items()},
        )

    def line_sources(self) -> dict[str, tuple[tuple[str, str, float, float, str], ...]]:
        """Entries in the form of :data:`engine.atmosphere.synthesis.LINE_SOURCES`."""
        return {
            s: ((FOLDER, self.files[s], 1e7 / hi, 1e7 / lo, "all"),)
            for s, (lo, hi) in self.ranges_nm.items()
        }


def k_band_lines(data: DataDir) -> KBandLines | None:
    """The fetched lines of ``data`` when its route is ``hitran_lbl`` (from the manifest), else None."""
    if selected_route(data) != "hitran_lbl":
        return None
    sp = read_manifest(data)["species"]
    if not sp:
        return None
    return KBandLines(
        ranges_nm={s: (float(v["min_nm"]), float(v["max_nm"])) for s, v in sp.items()},
        files={s: f"{v['table']}.data" for s, v in sp.items()},
        sha256={s: str(v["files"][f"{v['table']}.data"]) for s, v in sp.items()},
    )


def line_checksum_key(species: str, min_nm: float, max_nm: float) -> str:
    """Key of a line file in a simulation's data provenance: ``hitran_lines/ch4/1800-2512nm``."""
    return f"{LINE_CHECKSUM_PREFIX}{species}/{min_nm:g}-{max_nm:g}nm"


def parse_line_checksum_key(key: str) -> tuple[str, float, float] | None:
    """Inverse of :func:`line_checksum_key` (None for other keys)."""
    if not key.startswith(LINE_CHECKSUM_PREFIX):
        return None
    try:
        species, span = key[len(LINE_CHECKSUM_PREFIX):].split("/")
        lo, hi = span.removesuffix("nm").split("-")
        return species, float(lo), float(hi)
    except ValueError:
        return None

