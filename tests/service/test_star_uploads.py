"""User spectra over HTTP: ``POST /v1/stars`` against a real ``telluric-rv serve --analytic-inputs``.

Analytic mode accepts and stores uploads, and a budget of ``{"upload": id}`` runs on the
uploaded spectrum itself (with the analytic tellurics), so the whole path is exercised:
upload, listing, the use checks (coverage, sampling) and the simulation key.
"""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from astropy import units as u
from astropy.io import fits
from astropy.table import Table

from tests.client.conftest import serve

MAX_UPLOAD = 4_000_000
DLN = 4e-6  # sampling: resolving power 250,000, so R <= 125,000 passes the 2-samples rule


def spectrum(depth: float = 0.5, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian lines (sigma 0.01 nm) on a power-law continuum over 1000-1100 nm, d ln(lambda) = 4e-6."""
    wave = np.exp(np.arange(np.log(1000.0), np.log(1100.0), DLN))
    centres = np.random.default_rng(seed).uniform(1001.0, 1099.0, 200)
    tau = np.zeros_like(wave)
    for c in centres:
        tau += -np.log1p(-depth) * np.exp(-0.5 * ((wave - c) / 0.01) ** 2)
    return wave, 3e-3 * (wave / 1000.0) ** -3 * np.exp(-tau)


@pytest.fixture(scope="module")
def url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp: Path = tmp_path_factory.mktemp("uploads")
    yield from serve(tmp / "data", tmp / "server.log",
                     args=("--analytic-inputs", "--max-upload-bytes", str(MAX_UPLOAD)))


def _file(url: str, filename: str, content: bytes, unit: str = "nm", frame: str = "vacuum",
          **extra: str) -> httpx.Response:
    return httpx.post(f"{url}/v1/stars", files={"file": (filename, content)},
                      data={"wavelength_unit": unit, "frame": frame, **extra}, timeout=60.0)


def _csv(wave: np.ndarray, flux: np.ndarray) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([wave, flux]), delimiter=",", header="wavelength,flux", comments="",
               fmt="%.10g")
    return buf.getvalue().encode()


def _arrays(url: str, wave: Any, flux: Any, unit: str = "nm", frame: str = "vacuum") -> httpx.Response:
    body = {"wavelength": list(map(float, wave)), "flux": list(map(float, flux)), "wavelength_unit": unit,
            "frame": frame, "name": "synthetic"}
    return httpx.post(f"{url}/v1/stars", json=body, timeout=60.0)


def _fields(r: httpx.Response) -> list[str]:
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    return [e["field"] for e in r.json()["errors"]]


def _created(r: httpx.Response) -> dict[str, Any]:
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    assert r.headers["location"] == f"/v1/stars/{out['id']}"
    return out


def test_csv_upload_is_stored_content_addressed_and_listed(url: str) -> None:
    wave, flux = spectrum()
    first = _created(_file(url, "star.csv", _csv(wave, flux), name="my star"))
    assert first["id"] == "upload-" + first["sha256"][:12]
    assert first["n_samples"] == wave.size
    assert first["min_nm"] == pytest.approx(1000.0, abs=1e-6)
    assert first["max_nm"] == pytest.approx(wave[-1], rel=1e-9)
    assert first["median_resolving_power_of_sampling"] == pytest.approx(1 / DLN, rel=1e-3)
    again = _created(_file(url, "renamed.csv", _csv(wave, flux)))
    assert again["id"] == first["id"] and again["uploaded_at"] == first["uploaded_at"]
    listed = {s["id"]: s for s in httpx.get(f"{url}/v1/stars", timeout=10.0).json()}
    assert listed[first["id"]]["kind"] == "upload"
    assert listed[first["id"]]["n_samples"] == wave.size
    assert "M2V" in listed  # the presets are still listed
    assert httpx.get(f"{url}/v1/stars/{first['id']}", timeout=10.0).json()["sha256"] == first["sha256"]
    assert httpx.get(f"{url}/v1/stars/upload-000000000000", timeout=10.0).status_code == 404


def test_ecsv_fits_and_json_uploads(url: str) -> None:
    wave, flux = spectrum()
    ecsv = io.StringIO()
    Table({"wavelength": wave * 10.0 * u.AA, "flux": flux}).write(ecsv, format="ascii.ecsv")
    in_angstrom = _created(_file(url, "star.ecsv", ecsv.getvalue().encode(), unit="Angstrom"))
    assert in_angstrom["min_nm"] == pytest.approx(1000.0, rel=1e-12)
    assert in_angstrom["wavelength_unit"] == "Angstrom"

    hdu = fits.BinTableHDU.from_columns([fits.Column(name="wavelength", format="D", unit="um",
                                                     array=wave / 1e3),
                                         fits.Column(name="flux", format="D", array=flux)])
    buf = io.BytesIO()
    fits.HDUList([fits.PrimaryHDU(), hdu]).writeto(buf)
    in_um = _created(_file(url, "star.fits", buf.getvalue(), unit="um"))
    assert in_um["max_nm"] == pytest.approx(wave[-1], rel=1e-12)
    # the file's declared unit must be the stated one
    assert _fields(_file(url, "star.fits", buf.getvalue(), unit="nm")) == ["wavelength_unit"]

    vac = _created(_arrays(url, wave, flux))
    air = _created(_arrays(url, wave, flux, frame="air"))
    # Morton (2000): n - 1 = 2.74e-4 at 1 um, so air 1000 nm is vacuum 1000.274 nm
    assert air["min_nm"] - vac["min_nm"] == pytest.approx(0.274, abs=0.002)
    assert air["id"] != vac["id"]


@pytest.mark.parametrize(("name", "content", "unit", "frame", "field"), [
    ("star.txt", b"wavelength,flux\n1,2\n", "nm", "vacuum", "file"),
    ("star.fits", b"not a fits file at all" * 200, "nm", "vacuum", "file"),
    ("star.csv", b"wavelength,flux\n1000,1\n1001,1\n", "kg", "vacuum", "wavelength_unit"),
    ("star.csv", b"wavelength,flux\n1000,1\n1001,1\n", "nm", "barycentric", "frame"),
])
def test_bad_files_are_422_naming_the_field(url: str, name: str, content: bytes, unit: str, frame: str,
                                            field: str) -> None:
    assert _fields(_file(url, name, content, unit=unit, frame=frame)) == [field]


def test_missing_form_fields_are_422(url: str) -> None:
    r = httpx.post(f"{url}/v1/stars", files={"file": ("s.csv", b"a,b\n")}, data={"frame": "air"},
                   timeout=10.0)
    assert _fields(r) == ["wavelength_unit"]
    r = httpx.post(f"{url}/v1/stars", data={"wavelength_unit": "nm", "frame": "air"},
                   files={"other": ("s.csv", b"a,b\n")}, timeout=10.0)
    assert _fields(r) == ["file"]


def test_bad_arrays_are_422_naming_the_field(url: str) -> None:
    wave, flux = spectrum()
    assert _fields(_arrays(url, wave[::-1], flux)) == ["wavelength"]
    assert _fields(_arrays(url, wave[:10], flux[:10])) == ["wavelength"]
    bad = flux.copy()
    bad[100] = -1.0
    r = _arrays(url, wave, bad)
    assert _fields(r) == ["flux"] and "> 0" in r.json()["errors"][0]["message"]
    assert _fields(_arrays(url, wave, flux[:-1])) == ["flux"]
    assert _fields(_arrays(url, wave, flux, unit="s")) == ["wavelength_unit"]
    assert _fields(_arrays(url, wave, flux, frame="topocentric")) == ["frame"]
    # a file's rows are sorted by the reader, but repeated wavelengths are refused
    assert _fields(_file(url, "rep.csv", _csv(np.repeat(wave[:100], 2), np.repeat(flux[:100], 2)))) == [
        "wavelength"]


def test_too_large_a_body_is_413(url: str) -> None:
    r = _file(url, "big.csv", b"0" * (MAX_UPLOAD + 1000))
    assert r.status_code == 413, r.text
    limit = r.json()["limit"]
    assert (limit["name"], limit["limit"]) == ("max_upload_bytes", MAX_UPLOAD)
    # other routes keep the small default limit
    big = httpx.post(f"{url}/v1/budgets", content=b"{" + b" " * 100_000 + b"}",
                     headers={"content-type": "application/json"}, timeout=10.0)
    assert big.status_code == 413 and big.json()["limit"]["name"] == "max_body_bytes"


BODY: dict[str, Any] = {"nights": {"n_nights": 3, "seed": 5}, "methods": ["ccf_division"],
                        "resolving_power": 50000.0,
                        "coverage": {"min_nm": 1040.0, "max_nm": 1060.0, "n_orders": 2}}


def _budget(url: str, body: dict[str, Any]) -> httpx.Response:
    r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0)
    if r.status_code == 202:
        deadline = time.monotonic() + 300.0
        while (job := httpx.get(f"{url}{r.headers['Location']}", timeout=30.0).json())["state"] in (
                "queued", "running"):
            assert time.monotonic() < deadline, job
            time.sleep(0.2)
        assert job["state"] == "done", job
        r = httpx.post(f"{url}/v1/budgets", json=body, timeout=30.0)
    return r


def test_budget_of_an_uploaded_star(url: str) -> None:
    shallow = _created(_arrays(url, *spectrum(depth=0.2)))
    deep = _created(_arrays(url, *spectrum(depth=0.6)))
    a = _budget(url, {**BODY, "star": {"upload": shallow["id"]}})
    b = _budget(url, {**BODY, "star": {"upload": deep["id"]}})
    preset = _budget(url, {**BODY, "star": "M2V"})
    assert a.status_code == b.status_code == preset.status_code == 200, (a.text, b.text)
    ids = {r.json()["simulation_id"] for r in (a, b, preset)}
    assert len(ids) == 3  # two uploads never share a cache entry, nor with the analytic preset star
    assert a.json()["provenance"]["data"][f"stars/uploads/{shallow['id']}"] == shallow["sha256"]
    pa = a.json()["ranges"][0]["photon_limited_m_s"]
    pb = b.json()["ranges"][0]["photon_limited_m_s"]
    # the same 200 lines three times deeper carry more RV information: a lower photon limit
    assert 0 < pb < pa
    assert pb != preset.json()["ranges"][0]["photon_limited_m_s"]
    spun = _budget(url, {**BODY, "star": {"upload": deep["id"], "vsini_km_s": 20.0}})
    assert spun.status_code == 200, spun.text
    assert spun.json()["simulation_id"] not in ids
    unspun = httpx.post(f"{url}/v1/budgets", json={**BODY, "star": {"upload": deep["id"], "vsini_km_s": 0.0}},
                        timeout=30.0)
    assert unspun.json()["simulation_id"] == b.json()["simulation_id"]  # v sin i 0: the upload as given
    # the rotation washes out the 3 km/s lines: less RV information, a higher photon limit
    assert spun.json()["ranges"][0]["photon_limited_m_s"] > pb
    # an exposure needs a Teff, which a normalised upload has not: 422s naming where to give it
    r = httpx.post(f"{url}/v1/budgets", json={**BODY, "star": {"upload": deep["id"]},
                                              "exposure": {"magnitude": 8.0}}, timeout=30.0)
    assert _fields(r) == ["star.teff_k"]
    sel = httpx.get(f"{url}/v1/simulations/{b.json()['simulation_id']}/order-selection",
                    params={"method": "ccf_division", "magnitude": 8.0}, timeout=30.0)
    assert _fields(sel) == ["teff_k"]


def test_an_exposure_of_an_uploaded_star_takes_its_teff(url: str) -> None:
    up = _created(_arrays(url, *spectrum(depth=0.6)))
    exposure = {"magnitude": 8.0, "band": "V", "aperture_m": 4.0, "throughput": 0.1, "exposure_s": 600.0}
    star = {"upload": up["id"]}
    without = httpx.post(f"{url}/v1/budgets", json={**BODY, "star": star, "exposure": exposure}, timeout=30.0)
    assert _fields(without) == ["star.teff_k"]
    message = without.json()["errors"][0]["message"]
    assert f'"upload": "{up["id"]}", "teff_k"' in message and "K blackbody" in message  # how, and a guide
    for bad in (100.0, 1e6):
        r = httpx.post(f"{url}/v1/budgets", json={**BODY, "star": {"upload": up["id"], "teff_k": bad},
                                                  "exposure": exposure}, timeout=30.0)
        assert _fields(r) == ["star.teff_k"]
    cool = _budget(url, {**BODY, "star": {"upload": up["id"], "teff_k": 3500.0}, "exposure": exposure})
    hot = _budget(url, {**BODY, "star": {"upload": up["id"], "teff_k": 9000.0}, "exposure": exposure})
    assert cool.status_code == hot.status_code == 200, (cool.text, hot.text)
    assert cool.json()["simulation_id"] == hot.json()["simulation_id"]  # one spectrum: one simulation
    # at the same V magnitude a cool star gives more photons at 1050 nm: a lower photon limit
    p_cool = cool.json()["ranges"][0]["photon_limited_m_s"]
    p_hot = hot.json()["ranges"][0]["photon_limited_m_s"]
    assert 0 < p_cool < p_hot
    # the inverse question: the exposure time that reaches a target, with the upload's Teff
    target = _budget(url, {**BODY, "star": {"upload": up["id"], "teff_k": 3500.0}, "exposure": exposure,
                           "target_precision_m_s": 50.0})
    assert target.status_code == 200, target.text
    answer = target.json()["ranges"][0]["methods"]["ccf_division"]["for_target"]
    assert answer["target_m_s"] == 50.0
    assert answer["reachable"], answer
    # photon-limited (no read noise): sigma ~ 1/sqrt(t), so t = 600 s (p(600 s) / photon term)^2
    assert answer["exposure_s"] == pytest.approx(600.0 * (p_cool / answer["photon_m_s"]) ** 2, rel=1e-3)
    # the order selection of the upload's simulation takes the Teff as a query parameter
    sid = cool.json()["simulation_id"]
    sel = httpx.get(f"{url}/v1/simulations/{sid}/order-selection",
                    params={"method": "ccf_division", "magnitude": 8.0, "teff_k": 3500.0}, timeout=30.0)
    assert sel.status_code == 200, sel.text
    preset = _budget(url, {**BODY, "star": "M2V"}).json()["simulation_id"]
    sel = httpx.get(f"{url}/v1/simulations/{preset}/order-selection",
                    params={"method": "ccf_division", "magnitude": 8.0, "teff_k": 3500.0}, timeout=30.0)
    assert _fields(sel) == ["teff_k"]  # a preset's Teff is its own


def test_budget_refusals_name_star_upload(url: str) -> None:
    up = _created(_arrays(url, *spectrum()))
    star = {"upload": up["id"]}
    unknown = {**BODY, "star": {"upload": "upload-000000000000"}}
    r = httpx.post(f"{url}/v1/budgets", json=unknown, timeout=30.0)
    assert _fields(r) == ["star.upload"] and "POST /v1/stars" in r.json()["errors"][0]["message"]
    assert _fields(httpx.post(f"{url}/v1/budgets", json={**BODY, "star": {"upload": "M2V"}},
                              timeout=30.0)) == ["star.upload"]
    wide = {**BODY, "star": star, "coverage": {"min_nm": 1090.0, "max_nm": 1110.0, "n_orders": 2}}
    r = httpx.post(f"{url}/v1/budgets", json=wide, timeout=30.0)
    assert _fields(r) == ["star.upload"] and "covers 1000.000-1099.99" in r.json()["errors"][0]["message"]
    fine = {**BODY, "star": star, "resolving_power": 150000.0}
    r = httpx.post(f"{url}/v1/budgets", json=fine, timeout=30.0)
    assert _fields(r) == ["star.upload"]
    assert "125000" in r.json()["errors"][0]["message"]  # the highest R it samples: 1 / (2 x 4e-6)
    r = httpx.post(f"{url}/v1/budgets", json={**BODY, "star": star, "star_source": "phoenix"}, timeout=30.0)
    assert _fields(r) == ["star_source"]
