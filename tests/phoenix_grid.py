"""A tiny fake PHOENIX-ACES HiRes grid for tests, and a local HTTP server for it.

:func:`write_grid` writes, in the server's ``HiResFITS`` layout and naming
(:func:`engine.stars.phoenix.phoenix_filename`), the wavelength file and the grid nodes
that bracket the given presets, over a small wavelength range: blackbody fluxes with
Gaussian absorption lines whose depths change with Teff, log g and [M/H] (so the
interpolation matters).  :func:`serve` serves a folder with ``http.server`` in a thread
and records every request path (a cached second run fetches nothing).
"""

from __future__ import annotations

import functools
import http.server
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from astropy.io import fits

from engine.stars.normalize import planck_lambda
from engine.stars.phoenix import PhoenixGrid, phoenix_filename
from engine.stars.presets import STARS

LIBRARY = "PHOENIX-ACES-AGSS-COND-2011"


def node_flux(wave_a: np.ndarray, teff: float, logg: float, mh: float, *, n_lines: int = 300,
              seed: int = 7) -> np.ndarray:
    """Flux (arbitrary units, float32) of one fake node: blackbody times Gaussian lines."""
    w = wave_a / 10.0
    rng = np.random.default_rng(seed)  # the same line positions at every node
    centres = rng.uniform(w[0], w[-1], n_lines)
    depth = rng.uniform(0.05, 0.6, n_lines) * (1.0 - (teff - 3500.0) / 4000.0) * (1.0 + 0.1 * mh) \
        * (1.0 + 0.02 * (logg - 4.5))
    width = 0.012 * (1.0 + 0.05 * (logg - 4.5))  # nm
    tau = np.zeros_like(w)
    for c, d in zip(centres, depth, strict=True):
        near = np.abs(w - c) < 8 * width
        tau[near] += -np.log1p(-min(d, 0.95)) * np.exp(-0.5 * ((w[near] - c) / width) ** 2)
    return (planck_lambda(w, teff) * 1e-12 * np.exp(-tau)).astype(np.float32)


def write_grid(root: Path, *, min_nm: float = 985.0, max_nm: float = 1025.0, step_a: float = 0.01,
               stars: Iterable[str] = ("M2V",)) -> list[str]:
    """Write the fake grid under ``root/HiResFITS``; returns the node files' relative paths."""
    hires = root / "HiResFITS"
    hires.mkdir(parents=True, exist_ok=True)
    n = round((max_nm - min_nm) * 10.0 / step_a) + 1
    wave = np.linspace(min_nm * 10.0, max_nm * 10.0, n)  # vacuum Angstrom, as the WAVE file
    fits.PrimaryHDU(wave, header=fits.Header({"UNIT": "Angstrom"})).writeto(hires / f"WAVE_{LIBRARY}.fits",
                                                                         overwrite=True)
    written = []
    for sid in stars:
        p = STARS[sid]
        for (teff, logg, mh), _ in PhoenixGrid.bracket(p.teff_k, p.logg, p.mh):
            rel = phoenix_filename(teff, logg, mh)
            path = hires / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            hdr = fits.Header({"PHXTEFF": teff, "PHXLOGG": logg, "PHXM_H": mh, "PHXALPHA": 0.0,
                               "BUNIT": "erg/s/cm^2/cm"})
            fits.PrimaryHDU(node_flux(wave, teff, logg, mh), header=hdr).writeto(path, overwrite=True)
            written.append(rel)
    return written


@contextmanager
def serve(root: Path) -> Iterator[tuple[str, list[str]]]:
    """Serve ``root`` on a free loopback port: yields (base URL, list of requested paths)."""
    requests: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            requests.append(self.path)

    handler = functools.partial(Handler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", requests
    finally:
        server.shutdown()
        server.server_close()
