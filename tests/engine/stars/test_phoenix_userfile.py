"""PHOENIX source against a local HTTP server; user spectrum files (FITS/CSV/ECSV)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table

from engine.stars.airvac import air_to_vacuum_nm
from engine.stars.normalize import planck_lambda
from engine.stars.phoenix import PhoenixChecksumError, PhoenixError, PhoenixGrid, phoenix_filename
from engine.stars.presets import StarPreset
from engine.stars.sources import PhoenixSource, StellarSource, SynthesisSource, UserFileSource
from engine.stars.userfile import UserSpectrumError, read_spectrum_file
from tests.phoenix_grid import serve

LINE_NM = 1000.5  # vacuum


def _phoenix_flux(wave_a: np.ndarray, teff: float) -> np.ndarray:
    w = wave_a / 10.0
    depth = 0.5 + (teff - 3500.0) / 1000.0  # line depth varies linearly with Teff
    line = 1 - depth * np.exp(-0.5 * ((w - LINE_NM) / 0.004) ** 2)
    return (planck_lambda(w, teff) * 1e-12 * line).astype(np.float32)


@pytest.fixture()
def phoenix_server(tmp_path: Path) -> Iterator[tuple[str, Path, list[str]]]:
    """A local server with the HiResFITS layout: WAVE file and two Teff grid points."""
    root = tmp_path / "server"
    hires = root / "HiResFITS"
    wave = np.linspace(9990.0, 10020.0, 6001)  # vacuum Angstrom, as in the WAVE file
    (hires / "PHOENIX-ACES-AGSS-COND-2011" / "Z-0.0").mkdir(parents=True)
    h = fits.Header({"UNIT": "Angstrom"})
    fits.PrimaryHDU(wave, header=h).writeto(hires / "WAVE_PHOENIX-ACES-AGSS-COND-2011.fits")
    for teff in (3500.0, 3600.0):
        hdr = fits.Header({"PHXTEFF": teff, "PHXLOGG": 4.5, "PHXM_H": 0.0, "PHXALPHA": 0.0,
                           "BUNIT": "erg/s/cm^2/cm"})
        fits.PrimaryHDU(_phoenix_flux(wave, teff), header=hdr).writeto(
            hires / phoenix_filename(teff, 4.5, 0.0))
    with serve(root) as (url, requests):
        yield url, tmp_path / "cache", requests


def test_phoenix_download_cache_checksum_interpolate(phoenix_server) -> None:  # type: ignore[no-untyped-def]
    url, cache, requests = phoenix_server
    grid = PhoenixGrid(cache, url)
    g, flux = grid.spectrum(3550.0, 4.5, 0.0, 999.5, 1001.5)
    n_first = len(requests)
    assert n_first == 3  # WAVE + two Teff nodes
    w = g.wavelength_nm()
    # linear interpolation halfway: exactly the mean of the two nodes
    exp = 0.5 * (_phoenix_flux(w * 10, 3500.0).astype(float) + _phoenix_flux(w * 10, 3600.0).astype(float))
    ref = np.interp(w, w, exp)
    assert np.allclose(flux, ref, rtol=2e-3)
    grid.spectrum(3550.0, 4.5, 0.0, 999.5, 1001.5)
    assert len(requests) == n_first  # cached, no new request
    # corrupt the cached file: it is detected, re-fetched, and verified again
    f = cache / phoenix_filename(3500.0, 4.5, 0.0)
    f.write_bytes(f.read_bytes()[:-10] + b"0123456789")
    grid.read_flux(3500.0, 4.5, 0.0)
    assert len(requests) == n_first + 1
    # a wrong pinned checksum fails loudly after one retry
    bad = PhoenixGrid(cache, url, checksums={phoenix_filename(3600.0, 4.5, 0.0): "0" * 64})
    with pytest.raises(PhoenixChecksumError, match="expected"):
        bad.read_flux(3600.0, 4.5, 0.0)
    with pytest.raises(PhoenixError, match="outside the PHOENIX grid"):
        PhoenixGrid.bracket(1000.0, 4.5, 0.0)
    with pytest.raises(PhoenixError, match="could not download"):
        PhoenixGrid(cache, url).read_flux(3700.0, 4.5, 0.0)


def test_phoenix_source_normalised_broadened(phoenix_server) -> None:  # type: ignore[no-untyped-def]
    url, cache, _ = phoenix_server
    star = StarPreset("test", 3500.0, 4.5, 0.0, vsini_km_s=2.0)
    src = PhoenixSource(cache, url)
    assert isinstance(src, StellarSource)
    spec = src.spectrum(star, 1000.0, 1001.0)
    w = spec.wavelength_nm()
    assert np.median(spec.flux) == pytest.approx(1.0, abs=2e-3)
    assert abs(w[np.argmin(spec.flux)] - LINE_NM) < 2e-3  # vacuum, unshifted
    assert spec.flux.min() > 0.5  # depth 0.5 line, shallower after 2 km/s rotation
    assert spec.meta["source"] == "phoenix"


def _write_all(tmp_path: Path, wave_a_air: np.ndarray, flux: np.ndarray) -> dict[str, Path]:
    t = Table({"wavelength": wave_a_air, "flux": flux})
    paths = {"csv": tmp_path / "s.csv", "ecsv": tmp_path / "s.ecsv", "fits": tmp_path / "s.fits",
             "img": tmp_path / "img.fits"}
    t.write(paths["csv"], format="ascii.csv")
    t2 = t.copy()
    t2["wavelength"].unit = "Angstrom"
    t2.write(paths["ecsv"], format="ascii.ecsv")
    t2.write(paths["fits"], format="fits")
    hdr = fits.Header({"CRVAL1": wave_a_air[0], "CDELT1": wave_a_air[1] - wave_a_air[0], "CRPIX1": 1.0,
                       "CUNIT1": "Angstrom"})
    fits.PrimaryHDU(flux, header=hdr).writeto(paths["img"])
    return paths


def test_user_files_air_to_vacuum_all_formats(tmp_path: Path) -> None:
    wave = np.linspace(6000.0, 6010.0, 2001)  # air, Angstrom
    flux = 1 - 0.6 * np.exp(-0.5 * ((wave - 6005.0) / 0.05) ** 2)
    paths = _write_all(tmp_path, wave, flux)
    line_vac = float(air_to_vacuum_nm(600.5))
    for kind, p in paths.items():
        w, f = read_spectrum_file(p, wavelength_unit="Angstrom", frame="air")
        assert w[np.argmin(f)] == pytest.approx(line_vac, abs=1e-4), kind
        assert w[0] == pytest.approx(float(air_to_vacuum_nm(600.0)), abs=1e-6)
    wv, _ = read_spectrum_file(paths["csv"], wavelength_unit="Angstrom", frame="vacuum")
    assert wv[0] == pytest.approx(600.0)
    with pytest.raises(UserSpectrumError, match="declares wavelength unit"):
        read_spectrum_file(paths["ecsv"], wavelength_unit="nm", frame="air")
    with pytest.raises(UserSpectrumError, match="frame"):
        read_spectrum_file(paths["csv"], wavelength_unit="Angstrom", frame="guess")
    with pytest.raises(UserSpectrumError, match="length unit"):
        read_spectrum_file(paths["csv"], wavelength_unit="kg", frame="air")
    with pytest.raises(UserSpectrumError, match="no flux column"):
        read_spectrum_file(paths["csv"], wavelength_unit="Angstrom", frame="air", flux_column="F")


def test_user_file_source(tmp_path: Path) -> None:
    wave = np.linspace(6000.0, 6010.0, 4001)
    flux = 1 - 0.6 * np.exp(-0.5 * ((wave - 6005.0) / 0.05) ** 2)
    p = _write_all(tmp_path, wave, flux)["ecsv"]
    star = StarPreset("user", 5772.0, 4.44, 0.0, vsini_km_s=0.0)
    spec = UserFileSource(p, "Angstrom", "air", normalised=True).spectrum(star, 600.3, 600.8)
    assert spec.grid.step == 1e-6
    line_vac = float(air_to_vacuum_nm(600.5))
    assert spec.wavelength_nm()[np.argmin(spec.flux)] == pytest.approx(line_vac, abs=3e-4)
    assert spec.flux.min() == pytest.approx(0.4, abs=5e-3)
    with pytest.raises(ValueError, match="covers"):
        UserFileSource(p, "Angstrom", "air").spectrum(star, 700.0, 701.0)
    assert isinstance(SynthesisSource(data=None), StellarSource)  # type: ignore[arg-type]
