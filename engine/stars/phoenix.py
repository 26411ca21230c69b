"""PHOENIX-ACES HiRes spectra (Husser et al. 2013, A&A 553, A6) from the official server.

For online users: spectra are fetched from the Goettingen server (``base_url``),
cached under ``cache_dir`` and checksummed, then interpolated in (Teff, log g, [M/H]).

Layout of the server (``HiResFITS``)::

    {base}/HiResFITS/WAVE_PHOENIX-ACES-AGSS-COND-2011.fits            wavelengths, vacuum A
    {base}/HiResFITS/PHOENIX-ACES-AGSS-COND-2011/Z-0.5/
        lte03500-4.50-0.5.PHOENIX-ACES-AGSS-COND-2011-HiRes.fits      flux, erg/s/cm^2/cm

(primary HDU arrays; headers carry ``PHXTEFF``, ``PHXLOGG``, ``PHXM_H``).  The grid
steps are 100 K (2300-7000 K) then 200 K, 0.5 dex in log g, and [M/H] in
{-4, -3, -2, -1.5, -1, -0.5, 0, +0.5, +1}; zero metallicity is written ``-0.0``.

Checksums: the server publishes none, so a file's sha256 is recorded in
``cache_dir/checksums.json`` when first downloaded (or taken from the caller's
``checksums`` mapping, which wins) and verified at every later use; a mismatch
deletes the file and fetches it once more, then raises :class:`PhoenixChecksumError`.

Interpolation: trilinear in (Teff, log g, [M/H]) of the *flux* on the common wave
grid (every PHOENIX HiRes file shares it), the standard scheme for model-spectrum
grids (e.g. Starfish's linear option); the atmosphere code itself is not available
here, so spectrum interpolation is the only choice for this source.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from engine.data.store import atomic_path, sha256_file, write_json_atomic
from engine.grid import LogGrid

__all__ = [
    "PHOENIX_URL",
    "PhoenixChecksumError",
    "PhoenixError",
    "PhoenixGrid",
    "phoenix_filename",
]

PHOENIX_URL = "https://phoenix.astro.physik.uni-goettingen.de/data"
_LIB = "PHOENIX-ACES-AGSS-COND-2011"
_TEFF = np.concatenate([np.arange(2300, 7000, 100), np.arange(7000, 12001, 200)]).astype(np.float64)
_LOGG = np.arange(0.0, 6.01, 0.5)
_MH = np.array([-4.0, -3.0, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0])


class PhoenixError(RuntimeError):
    """A PHOENIX file could not be obtained or read; names the URL and the cause."""

    def __init__(self, message: str, *, url: str = "") -> None:
        super().__init__(message)
        self.url = url


class PhoenixChecksumError(PhoenixError):
    """A cached or downloaded file does not match its recorded sha256."""

    def __init__(self, path: Path, expected: str, actual: str) -> None:
        super().__init__(f"sha256 of {path.name} is {actual}, expected {expected}; the file was removed. "
                         "Delete the entry in checksums.json if the server legitimately changed it.")
        self.path, self.expected, self.actual = path, expected, actual


def _z_text(mh: float) -> str:
    return "-0.0" if mh == 0 else f"{mh:+.1f}"


def phoenix_filename(teff: float, logg: float, mh: float) -> str:
    """Relative path of one HiRes file under ``{base}/HiResFITS/``.

    Examples
    --------
    >>> phoenix_filename(3500, 4.5, 0.0)
    'PHOENIX-ACES-AGSS-COND-2011/Z-0.0/lte03500-4.50-0.0.PHOENIX-ACES-AGSS-COND-2011-HiRes.fits'
    """
    z = _z_text(mh)
    return f"{_LIB}/Z{z}/lte{round(teff):05d}-{logg:.2f}{z}.{_LIB}-HiRes.fits"


class PhoenixGrid:
    """Download-on-demand access to the PHOENIX-ACES HiRes grid.

    Parameters
    ----------
    cache_dir : Path
        Where files and ``checksums.json`` are kept (inside the data directory).
    base_url : str
        Server root (tests point it at a local server).
    checksums : mapping, optional
        Known sha256 per relative path; they take precedence over recorded ones.
    timeout_s : float
        Network timeout per request.
    """

    def __init__(self, cache_dir: Path, base_url: str = PHOENIX_URL, *,
                 checksums: Mapping[str, str] | None = None, timeout_s: float = 60.0) -> None:
        self.cache_dir = Path(cache_dir)
        self.base_url = base_url.rstrip("/")
        self.checksums = dict(checksums or {})
        self.timeout_s = timeout_s

    # -------------------------------------------------------------- files
    def _manifest_path(self) -> Path:
        return self.cache_dir / "checksums.json"

    def _manifest(self) -> dict[str, str]:
        p = self._manifest_path()
        return json.loads(p.read_text()) if p.exists() else {}

    def fetch(self, relpath: str, progress: Callable[[float, str], None] | None = None) -> Path:
        """Local path of ``HiResFITS/<relpath>``, downloading and verifying as needed."""
        local = self.cache_dir / relpath
        for attempt in range(2):
            if not local.exists():
                self._download(relpath, local, progress)
            recorded = self._manifest()
            expected = self.checksums.get(relpath) or recorded.get(relpath)
            actual = sha256_file(local)
            if expected is None:
                recorded[relpath] = actual
                write_json_atomic(self._manifest_path(), recorded)
                return local
            if actual == expected:
                return local
            local.unlink()
            if attempt == 1:
                raise PhoenixChecksumError(local, expected, actual)
        raise AssertionError("unreachable")

    def _download(self, relpath: str, local: Path, progress: Callable[[float, str], None] | None) -> None:
        url = f"{self.base_url}/HiResFITS/{relpath}"
        if progress:
            progress(0.0, f"downloading {url}")
        try:
            with urllib.request.urlopen(url, timeout=self.timeout_s) as resp, \
                    atomic_path(local, suffix=".fits") as tmp:
                h = hashlib.sha256()
                with open(tmp, "wb") as fh:
                    while block := resp.read(1 << 20):
                        fh.write(block)
                        h.update(block)
        except (urllib.error.URLError, OSError) as exc:
            raise PhoenixError(f"could not download {url}: {exc}. PHOENIX needs network access to "
                               "the server; offline, use the synthesis or user-file sources.",
                               url=url) from exc

    def _read_primary(self, relpath: str) -> NDArray[np.float64]:
        """The primary HDU of ``HiResFITS/<relpath>`` as float64 (fetched as needed).

        A file that is not a FITS image (a mirror answering an error page with status 200,
        say) is removed with its recorded checksum, so the next call fetches it again, and
        reported as a :class:`PhoenixError` naming its URL.
        """
        from astropy.io import fits

        path = self.fetch(relpath)
        try:
            with fits.open(path) as hdul:
                data = hdul[0].data
                if data is None or np.ndim(data) != 1:
                    raise ValueError(f"primary HDU holds {None if data is None else np.shape(data)}, "
                                     "not a 1-D array")
                return np.asarray(data, dtype=np.float64)
        except (OSError, ValueError, TypeError) as exc:
            path.unlink(missing_ok=True)
            recorded = self._manifest()
            if recorded.pop(relpath, None) is not None:
                write_json_atomic(self._manifest_path(), recorded)
            url = f"{self.base_url}/HiResFITS/{relpath}"
            raise PhoenixError(f"{url} is not a PHOENIX FITS file ({exc}); check that the server or "
                               "mirror holds the HiResFITS/ layout", url=url) from exc

    # -------------------------------------------------------------- spectra
    def wavelength_nm(self) -> NDArray[np.float64]:
        """The grid's vacuum wavelengths, nm."""
        return self._read_primary(f"WAVE_{_LIB}.fits") / 10.0

    def read_flux(self, teff: float, logg: float, mh: float) -> NDArray[np.float64]:
        """Flux (erg/s/cm^2/cm) of one grid point."""
        return self._read_primary(phoenix_filename(teff, logg, mh))

    @staticmethod
    def bracket(teff: float, logg: float, mh: float) -> list[tuple[tuple[float, float, float], float]]:
        """Grid points and trilinear weights around (teff, logg, mh).

        Raises
        ------
        PhoenixError
            Outside the grid.
        """
        axes: list[tuple[tuple[float, float], ...]] = []  # per axis: (node, weight) pairs
        for name, v, ax in (("teff", teff, _TEFF), ("logg", logg, _LOGG), ("mh", mh, _MH)):
            if not ax[0] <= v <= ax[-1]:
                raise PhoenixError(f"{name}={v} outside the PHOENIX grid [{ax[0]}, {ax[-1]}]")
            k = int(np.searchsorted(ax, v))
            if math.isclose(ax[min(k, ax.size - 1)], v):
                axes.append(((float(ax[min(k, ax.size - 1)]), 1.0),))
            else:
                lo, hi = float(ax[k - 1]), float(ax[k])
                w = (v - lo) / (hi - lo)
                axes.append(((lo, 1.0 - w), (hi, w)))
        return [((t, g, z), wt * wg * wz) for (t, wt), (g, wg), (z, wz) in itertools.product(*axes)]

    def spectrum(self, teff: float, logg: float, mh: float, min_nm: float, max_nm: float,
                 *, step: float = 2e-6) -> tuple[LogGrid, NDArray[np.float64]]:
        """Interpolated flux on an anchored log grid of ``step`` covering ``[min_nm, max_nm]``."""
        wave = self.wavelength_nm()
        if not (wave[0] <= min_nm and max_nm <= wave[-1]):
            raise PhoenixError(
                f"{min_nm}-{max_nm} nm outside the PHOENIX range {wave[0]:.1f}-{wave[-1]:.1f} nm"
            )
        flux = np.zeros_like(wave)
        for (t, g, z), w in self.bracket(teff, logg, mh):
            flux += w * self.read_flux(t, g, z)
        grid = LogGrid.covering(min_nm, max_nm, step)
        grid = grid.sub(max(min_nm, wave[0]), min(max_nm, wave[-1]))
        cut_lo = 1 if grid.min_nm < wave[0] else 0
        cut_hi = 1 if grid.max_nm > wave[-1] else 0
        inside = LogGrid(start=grid.start + cut_lo, n=grid.n - cut_lo - cut_hi, step=step)
        return inside, np.interp(inside.wavelength_nm(), wave, flux)
