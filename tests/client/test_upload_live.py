"""The clients' ``upload_star`` against a real ``telluric-rv serve --analytic-inputs``.

Analytic mode stores uploads and runs a budget of ``{"upload": id}`` on the uploaded
spectrum itself (with the analytic tellurics), so the whole client path is exercised:
a file and arrays uploaded, the id used as the star of a budget (with an exposure and
the upload's Teff) and of a sweep, and the errors, found locally or answered by the server.
"""

from __future__ import annotations

import asyncio
import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from astropy.io import fits
from pydantic import ValidationError

from api_schemas import BudgetResponse, StarUploadOut
from client import ApiError, AsyncTelluricRVClient, TelluricRVClient
from tests.service.test_star_uploads import spectrum

pytestmark = pytest.mark.slow

BODY: dict[str, Any] = {"nights": {"n_nights": 3, "seed": 11}, "methods": ["ccf_division"],
                        "resolving_power": 50000.0,
                        "coverage": {"min_nm": 1040.0, "max_nm": 1060.0, "n_orders": 2}}


def _csv(path: Path, wave: np.ndarray, flux: np.ndarray) -> Path:
    np.savetxt(path, np.column_stack([wave, flux]), delimiter=",", header="wavelength,flux", comments="",
               fmt="%.12g")
    return path


def test_upload_a_file_and_arrays_then_budget_them(live_server: str, tmp_path: Path) -> None:
    wave, flux = spectrum(depth=0.5, seed=21)
    with TelluricRVClient(live_server, timeout=60.0) as c:
        csv = _csv(tmp_path / "star.csv", wave, flux)
        from_file = c.upload_star(csv, wavelength_unit="nm", frame="vacuum", name="csv star")
        assert from_file.startswith("upload-") and len(from_file) == len("upload-") + 12
        stored = c.uploaded_star(from_file)
        assert isinstance(stored, StarUploadOut) and stored.name == "csv star"
        assert stored.n_samples == wave.size
        # numpy arrays, in Angstrom: the same spectrum twice is the same id
        arrays = c.upload_star(wavelength=wave * 10.0, flux=flux, wavelength_unit="Angstrom", frame="vacuum")
        assert c.upload_star(wavelength=list(wave * 10.0), flux=list(flux), wavelength_unit="Angstrom",
                             frame="vacuum") == arrays
        assert c.uploaded_star(arrays).min_nm == pytest.approx(wave[0], rel=1e-12)
        # a FITS binary table in um
        hdu = fits.BinTableHDU.from_columns([fits.Column(name="wavelength", format="D", unit="um",
                                                         array=wave / 1e3),
                                             fits.Column(name="flux", format="D", array=flux)])
        buf = io.BytesIO()
        fits.HDUList([fits.PrimaryHDU(), hdu]).writeto(buf)
        (tmp_path / "star.fits").write_bytes(buf.getvalue())
        in_um = c.upload_star(tmp_path / "star.fits", wavelength_unit="um", frame="vacuum")
        assert in_um.startswith("upload-")
        assert arrays in {s.id for s in c.stars() if s.kind == "upload"}

        b = c.budget(BODY, star={"upload": arrays}, timeout=300)
        assert isinstance(b, BudgetResponse)
        assert b.provenance.data[f"stars/uploads/{arrays}"] == c.uploaded_star(arrays).sha256
        # the stored description itself is a star too, and the same simulation
        again = c.submit_budget(BODY, star=c.uploaded_star(arrays))
        assert isinstance(again, BudgetResponse) and again.simulation_id == b.simulation_id
        # an exposure with the upload's Teff (docs/stars.md): an SNR from the photon model
        exposed = c.budget(BODY, star={"upload": arrays, "teff_k": 3600.0},
                           exposure={"magnitude": 9.0, "band": "J"}, timeout=300)
        assert exposed.simulation_id == b.simulation_id
        assert exposed.ranges[0].photon_limited_m_s != b.ranges[0].photon_limited_m_s
        with pytest.raises(ApiError) as info:  # without it: the server says which field to give
            c.submit_budget(BODY, star={"upload": arrays}, exposure={"magnitude": 9.0, "band": "J"})
        assert info.value.status == 422
        assert [e.field for e in info.value.problem.errors or []] == ["star.teff_k"]
        # a sweep of the upload over R, the star given as its stored description
        sweep = c.sweep({**BODY, "star": c.uploaded_star(arrays)}, resolving_power=[40000.0, 50000.0],
                        timeout=300)
        assert sweep.state == "done" and sweep.points_total == 2


def test_upload_errors_are_local_or_name_the_field(live_server: str, tmp_path: Path) -> None:
    wave, flux = spectrum(seed=22)
    with TelluricRVClient(live_server, timeout=60.0) as c:
        with pytest.raises(TypeError, match="not both"):
            c.upload_star(tmp_path / "x.csv", wavelength=wave, flux=flux, wavelength_unit="nm",
                          frame="vacuum")
        with pytest.raises(TypeError, match="both wavelength and flux"):
            c.upload_star(wavelength=wave, wavelength_unit="nm", frame="vacuum")
        with pytest.raises(ValidationError):  # the frame is checked before sending
            c.upload_star(wavelength=wave, flux=flux, wavelength_unit="nm", frame="barycentric")
        with pytest.raises(ApiError) as info:  # sorted order is the server's check: 422 naming the field
            c.upload_star(wavelength=wave[::-1], flux=flux, wavelength_unit="nm", frame="vacuum")
        assert info.value.status == 422 and info.value.problem.errors[0].field == "wavelength"  # type: ignore[index]
        with pytest.raises(ApiError) as info:
            c.upload_star(_csv(tmp_path / "star.txt", wave, flux), wavelength_unit="nm", frame="vacuum")
        assert info.value.problem.errors[0].field == "file"  # type: ignore[index]
        with pytest.raises(ApiError) as info:
            c.submit_budget(BODY, star={"upload": "upload-000000000000"})
        assert info.value.problem.errors[0].field == "star.upload"  # type: ignore[index]


def test_async_client_uploads_and_is_ready(live_server: str) -> None:
    wave, flux = spectrum(depth=0.4, seed=23)

    async def go() -> tuple[bool, str, BudgetResponse]:
        async with AsyncTelluricRVClient(live_server, timeout=60.0) as c:
            ready = await c.ready()
            sid = await c.upload_star(wavelength=wave, flux=flux, wavelength_unit="nm", frame="air")
            assert (await c.uploaded_star(sid)).frame == "air"
            return ready, sid, await c.budget(BODY, star={"upload": sid}, timeout=300)

    ready, sid, b = asyncio.run(go())
    assert ready is True  # it awaited the probe's answer before reading its status
    assert f"stars/uploads/{sid}" in b.provenance.data
