"""Small HITRAN line files written by the tests, and a stand-in for HITRANonline's HTTP API.

``record`` writes one 160-character HITRAN2004 record (the format HAPI stores in
``<table>.data``); ``FakeHitranOnline`` answers HAPI's ``/lbl/api?iso_ids_list=..&numin=
..&numax=..`` query (HAPI's own ``queryHITRAN`` runs; only ``urlopen`` is replaced) with
the lines of a small in-memory table that fall in the requested isotopologues and range.
"""

from __future__ import annotations

import io
import urllib.parse
from dataclasses import dataclass, field


def _fixed(value: float, width: int, decimals: int) -> str:
    """Fortran F``width``.``decimals`` as HITRAN writes it (leading zero dropped: ``.0700``)."""
    text = f"{value:{width + 1}.{decimals}f}"
    if len(text) > width:
        text = text.replace("0.", ".", 1)
    assert len(text) == width, text
    return text


def record(mol: int, iso: int, nu: float, sw: float, *, gamma_air: float = 0.07, gamma_self: float = 0.09,
           elower: float = 100.0, n_air: float = 0.75, delta_air: float = -0.002) -> str:
    """One HITRAN 160-character line record (no newline)."""
    rec = (
        f"{mol:2d}{iso % 10:1d}{nu:12.6f}{sw:10.3E}{1.0:10.3E}{_fixed(gamma_air, 5, 4)}"
        f"{_fixed(gamma_self, 5, 3)}{elower:10.4f}{n_air:4.2f}{_fixed(delta_air, 8, 6)}"
        + " " * 60 + "000000" + " " * 12 + " " + f"{1.0:7.1f}{1.0:7.1f}"
    )
    assert len(rec) == 160, len(rec)
    return rec


#: a few lines per K-band species (HITRAN molecule, isotopologue, nu cm-1, S cm/molecule)
K_BAND_LINES: tuple[tuple[int, int, float, float], ...] = (
    (6, 1, 4340.0, 2.0e-21),  # CH4, 2304.1 nm
    (6, 1, 4341.5, 1.0e-21),
    (6, 2, 4342.2, 3.0e-22),
    (2, 1, 4345.0, 1.0e-22),  # CO2, 2301.5 nm
    (2, 2, 4346.0, 5.0e-23),
    (4, 1, 4343.0, 4.0e-21),  # N2O, 2302.6 nm
    (4, 1, 6500.0, 1.0e-22),  # N2O, 1538 nm (below 1.8 um: N2O is fetched from 1400 nm)
    (6, 1, 6000.0, 1.0e-21),  # CH4 at 1667 nm: not requested (CH4 starts at 1800 nm)
)


@dataclass
class FakeHitranOnline:
    """``urlopen`` stand-in serving :data:`K_BAND_LINES` (records the URLs asked)."""

    lines: tuple[tuple[int, int, float, float], ...] = K_BAND_LINES
    urls: list[str] = field(default_factory=list)

    def __call__(self, url: str) -> io.BytesIO:
        import hapi

        self.urls.append(url)
        q = urllib.parse.parse_qs(urllib.parse.urlparse(url).query)
        ids = {int(i) for i in q["iso_ids_list"][0].split(",")}
        numin, numax = float(q["numin"][0]), float(q["numax"][0])
        keep = [
            record(m, i, nu, sw)
            for m, i, nu, sw in sorted(self.lines, key=lambda x: x[2])
            if hapi.ISO[(m, i)][0] in ids and numin <= nu <= numax
        ]
        return io.BytesIO("".join(r + "\n" for r in keep).encode())
