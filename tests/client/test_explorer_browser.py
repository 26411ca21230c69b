"""The budget explorer in a real headless browser against a real ``telluric-rv serve``.

Chromium and chromedriver come from Debian's packages (``apt-get install chromium
chromium-driver``; ``.ci/run`` installs them where it can), Selenium drives them.  The
test skips, saying why, where either is missing.  Selenium Manager never runs: the
driver's path is given explicitly, so nothing is downloaded.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.client.conftest import serve

# Selenium is an optional test dependency (the `test` extra): without it the module skips
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
By = pytest.importorskip("selenium.webdriver.common.by").By
Service = pytest.importorskip("selenium.webdriver.chrome.service").Service
WebDriverWait = pytest.importorskip("selenium.webdriver.support.ui").WebDriverWait
TimeoutException = pytest.importorskip("selenium.common.exceptions").TimeoutException
Select = pytest.importorskip("selenium.webdriver.support.select").Select

pytestmark = pytest.mark.slow

CHROMEDRIVER = Path("/usr/bin/chromedriver")
#: a small design: 4 orders over 1000-1100 nm, 20 nights (seconds once the kernels are compiled)
DESIGN = {"coverage_min_nm": "1000", "coverage_max_nm": "1100", "coverage_n_orders": "4",
          "n_nights": "20", "ranges": "1000-1100, 1000-1050", "resolving_power": "60000"}
REQUEST = {"resolving_power": 60000, "coverage": {"min_nm": 1000, "max_nm": 1100, "n_orders": 4},
           "nights": {"n_nights": 20},
           "ranges": [{"min_nm": 1000, "max_nm": 1100}, {"min_nm": 1000, "max_nm": 1050}]}
#: the first job of a fresh server also loads (or compiles) the numba kernels
FIRST_JOB_S = 300.0
TOKEN = "explorer-browser-token"
#: an uncached design slow enough to hold the one job slot of ``--max-pending-jobs 1``
SLOW = {"coverage": {"min_nm": 1000, "max_nm": 1400, "n_orders": 40}, "nights": {"n_nights": 1000}}


def _browser() -> str | None:
    return next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser")) if p), None)


@pytest.fixture(scope="module")
def driver() -> Iterator[Any]:
    browser = _browser()
    if browser is None or not CHROMEDRIVER.exists():
        pytest.skip("no headless browser: apt-get install -y chromium chromium-driver "
                    f"(chromium: {browser}, {CHROMEDRIVER}: {CHROMEDRIVER.exists()})")
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1280,2000"):
        opts.add_argument(arg)
    drv = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=opts)
    try:
        yield drv
    finally:
        drv.quit()


@pytest.fixture(scope="module")
def explorer_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp = tmp_path_factory.mktemp("explorer-live")
    yield from serve(tmp / "data", tmp / "server.log")


def _serve(tmp: Path, *args: str, env: dict[str, str] | None = None) -> Iterator[str]:
    """``telluric-rv serve *args`` on a fresh data directory while the generator runs."""
    yield from serve(tmp / "data", tmp / "server.log", env, args=args)


@pytest.fixture(scope="module")
def token_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Analytic inputs, a bearer token and one job slot."""
    tmp = tmp_path_factory.mktemp("explorer-token")
    env = {"TELLURIC_RV_API_TOKEN": TOKEN}
    yield from _serve(tmp, "--analytic-inputs", "--max-pending-jobs", "1", env=env)


@pytest.fixture(scope="module")
def bare_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """No analytic inputs and no data products: every uncached budget is a 503."""
    yield from _serve(tmp_path_factory.mktemp("explorer-bare"))


def _by_id(drv: Any, ident: str) -> Any:
    return drv.find_element(By.ID, ident)


def _open(drv: Any, url: str) -> None:
    drv.get(url)
    WebDriverWait(drv, 30).until(lambda d: _by_id(d, "compute").is_enabled())


def _fill(drv: Any, values: dict[str, str]) -> None:
    for ident, value in values.items():
        box = _by_id(drv, ident)
        box.clear()
        box.send_keys(value)


def _until(drv: Any, condition: Any, timeout_s: float) -> None:
    """``WebDriverWait``, whose failure says what the page shows."""
    try:
        WebDriverWait(drv, timeout_s).until(condition)
    except TimeoutException:
        pytest.fail(f"not within {timeout_s} s; job status {_by_id(drv, 'job-status').text!r}, "
                    f"problem {_by_id(drv, 'problem').text!r}")


def _wait_for(drv: Any, section: str, timeout_s: float) -> list[str]:
    """Wait until ``section`` or the problem box shows; returns every job status text seen on the way."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = _by_id(drv, "job-status").text
        if text and (not seen or seen[-1] != text):
            seen.append(text)
        if _by_id(drv, section).is_displayed() or _by_id(drv, "problem").is_displayed():
            return seen
        time.sleep(0.05)
    raise AssertionError(f"#{section} did not show within {timeout_s} s; statuses seen: {seen}")


def test_compute_shows_progress_then_the_budget_table(driver: Any, explorer_server: str) -> None:
    _open(driver, explorer_server)
    _fill(driver, DESIGN)
    _by_id(driver, "compute").click()
    seen = _wait_for(driver, "result", FIRST_JOB_S)
    assert not _by_id(driver, "problem").is_displayed(), _by_id(driver, "problem").text
    # the job was followed: its progress shown while queued/running, then done
    assert any(s.startswith(("queued", "running")) for s in seen), seen
    assert seen[-1].startswith("done"), seen
    assert float(_by_id(driver, "job-progress").get_attribute("value")) == 1.0
    # one cell against the JSON budget of the same request (a cache hit now)
    answer = httpx.post(f"{explorer_server}/v1/budgets", json=REQUEST, timeout=30)
    assert answer.status_code == 200 and answer.headers["x-cache"] == "hit"
    budget = answer.json()
    row = budget["ranges"][0]
    cell = f'td[data-range="{row["name"]}"][data-method='
    rms = driver.find_element(By.CSS_SELECTOR, cell + '"ccf_no_correction"]')
    assert float(rms.text) == pytest.approx(row["methods"]["ccf_no_correction"]["rms_m_s"], rel=5e-3)
    photon = driver.find_element(By.CSS_SELECTOR, cell + '"photon"]')
    assert float(photon.text) == pytest.approx(row["photon_limited_m_s"], rel=5e-3)
    assert budget["simulation_id"] in _by_id(driver, "result-meta").text
    assert len(driver.find_elements(By.CSS_SELECTOR, "#budget-table tbody tr")) == len(budget["ranges"])
    links = {a.text: a.get_attribute("href") for a in driver.find_elements(By.CSS_SELECTOR, "#downloads a")}
    sid = budget["simulation_id"]
    assert links["orders CSV"].endswith(f"/v1/simulations/{sid}/orders?snr=100&format=csv")
    # the nightly RV series, drawn by the page from the nights JSON: one point per night
    WebDriverWait(driver, 60).until(lambda d: "20 nights" in _by_id(d, "series-caption").text)
    assert len(driver.find_elements(By.CSS_SELECTOR, "#series-svg circle")) == 20
    # the figures come from the PNG endpoints (fetched, shown as blob: URLs)
    loaded = "return ['orders-img', 'periodogram-img'].map(i => document.getElementById(i).naturalWidth)"
    WebDriverWait(driver, 120).until(lambda d: min(d.execute_script(loaded)) > 100)
    assert "mimics a planet" in _by_id(driver, "periodogram-text").text
    # the schema's `star` also takes {teff_k, logg, m_h, vsini_km_s}: the parameter inputs are offered
    assert _by_id(driver, "star-params").is_displayed()


#: the issue's must-show target (RA 22 h 03 m, dec -56.8) at Paranal: behind the Sun from January to March
RA22 = {"target_ra_deg": "330.84", "target_dec_deg": "-56.79"}


def _select(drv: Any, ident: str, value: str) -> None:
    Select(_by_id(drv, ident)).select_by_value(value)


def test_a_target_shows_its_season_the_skipped_nights_and_the_exposure_answer(
        driver: Any, explorer_server: str) -> None:
    _open(driver, explorer_server)
    _select(driver, "site", "paranal")
    _fill(driver, {**DESIGN, **RA22, "target_precision_m_s": "3"})
    _by_id(driver, "exposure_on").click()
    _by_id(driver, "compute").click()
    _wait_for(driver, "result", FIRST_JOB_S)
    assert not _by_id(driver, "problem").is_displayed(), _by_id(driver, "problem").text
    request = driver.execute_script("return state.request")
    assert request["nights"]["target"] == {"ra_deg": 330.84, "dec_deg": -56.79}
    assert "start" not in request["nights"] and request["target_precision_m_s"] == 3
    # the same request over HTTP: now a cache hit, the budget the page shows
    budget = httpx.post(f"{explorer_server}/v1/budgets", json=request, timeout=30).json()
    start, skipped = budget["nights_start"], budget["nights_skipped"]
    assert "2023-07-01" <= start <= "2023-08-31"
    meta = _by_id(driver, "nights-meta")
    assert meta.is_displayed() and f"Nights from {start} (the target's season)" in meta.text
    assert f"{skipped} of 20 nights skipped" in meta.text and f"{20 - skipped} observed" in meta.text
    # the inverse question: SNR and exposure time per range and method, as the JSON says
    assert _by_id(driver, "precision-table").is_displayed()
    for r in budget["ranges"]:
        for m, b in r["methods"].items():
            cell = driver.find_element(By.CSS_SELECTOR,
                                       f'#precision-table td[data-range="{r["name"]}"][data-method="{m}"]')
            t = b["for_target"]
            assert cell.get_attribute("data-reachable") == str(t["reachable"]).lower()
            if t["reachable"]:
                snr, exposure = cell.text.removeprefix("SNR ").split(", exposure ")
                assert float(snr) == pytest.approx(t["snr"], rel=6e-3)
                assert float(exposure.removesuffix(" s")) == pytest.approx(t["exposure_s"], rel=6e-3)
            else:
                assert cell.text.startswith("not reachable: telluric floor")
    assert any(b["for_target"]["reachable"] for r in budget["ranges"] for b in r["methods"].values())


def test_an_off_season_start_marks_nights_start(driver: Any, explorer_server: str) -> None:
    _open(driver, explorer_server)
    _select(driver, "site", "paranal")
    _fill(driver, {**DESIGN, **RA22, "n_nights": "60", "nights_start": "2023-01-01"})
    _by_id(driver, "compute").click()
    _wait_for(driver, "result", 60)
    box = _by_id(driver, "problem")
    assert box.is_displayed() and "422" in box.text and "nights.start" in box.text
    assert "0 of the 60 nights" in box.text
    start = _by_id(driver, "nights_start")
    assert start.get_attribute("aria-invalid") == "true"
    assert _by_id(driver, "target_ra_deg").get_attribute("aria-invalid") is None
    assert not _by_id(driver, "job").is_displayed()  # refused when posted: no job to follow


def test_a_422_marks_the_field_it_names(driver: Any, explorer_server: str) -> None:
    _open(driver, explorer_server)
    _fill(driver, {**DESIGN, "n_nights": "2"})
    _by_id(driver, "compute").click()
    _wait_for(driver, "result", 30)
    box = _by_id(driver, "problem")
    assert box.is_displayed() and "422" in box.text and "nights.n_nights" in box.text
    nights = _by_id(driver, "n_nights")
    assert nights.get_attribute("aria-invalid") == "true"
    note = _by_id(driver, nights.get_attribute("aria-describedby"))
    assert note.text.startswith("nights.n_nights:") and "3" in note.text
    assert _by_id(driver, "resolving_power").get_attribute("aria-invalid") is None


def test_a_star_outside_the_grid_marks_its_parameter(driver: Any, explorer_server: str) -> None:
    """A star by its parameters is posted as such; a Teff the synthesis chain cannot compute is
    a 422 naming ``star.teff_k``, marked at that input."""
    _open(driver, explorer_server)
    _fill(driver, {**DESIGN, "teff_k": "20000", "logg": "4.5", "m_h": "0", "vsini_km_s": "2"})
    _by_id(driver, "compute").click()
    _wait_for(driver, "result", 30)
    box = _by_id(driver, "problem")
    assert box.is_displayed() and "422" in box.text and "star.teff_k" in box.text
    assert _by_id(driver, "teff_k").get_attribute("aria-invalid") == "true"
    assert _by_id(driver, "logg").get_attribute("aria-invalid") is None


def test_a_sweep_fills_its_plot_point_by_point(driver: Any, explorer_server: str) -> None:
    _open(driver, explorer_server)
    _fill(driver, {**DESIGN, "sweep_from": "40000", "sweep_to": "60000", "sweep_steps": "2"})
    _by_id(driver, "sweep").click()
    WebDriverWait(driver, FIRST_JOB_S).until(lambda d: _by_id(d, "sweep-status").text.startswith("done"))
    assert "2 of 2 points done" in _by_id(driver, "sweep-status").text
    # five methods and the photon limit, two points each (R = 40000 and 60000)
    groups = driver.find_elements(By.CSS_SELECTOR, "#sweep-svg g[data-series]")
    assert len(groups) == 6
    assert all(len(g.find_elements(By.CSS_SELECTOR, "circle")) == 2 for g in groups)


def test_a_running_job_can_be_cancelled(driver: Any, explorer_server: str) -> None:
    _open(driver, explorer_server)
    _fill(driver, {**DESIGN, "coverage_min_nm": "1000", "coverage_max_nm": "1400", "coverage_n_orders": "40",
                   "n_nights": "1000", "ranges": ""})  # SLOW: minutes of work
    _by_id(driver, "compute").click()
    _until(driver, lambda d: _by_id(d, "job-status").text.startswith(("queued", "running")), 60)
    job_id = driver.execute_script("return state.job && state.job.job_id")
    assert job_id
    _by_id(driver, "cancel").click()
    _until(driver, lambda d: _by_id(d, "job-status").text == "cancelled", 60)
    _until(driver, lambda d: _by_id(d, "compute").is_enabled(), 30)  # once the long poll in flight ends
    assert _by_id(driver, "job-status").text == "cancelled"
    assert not _by_id(driver, "result").is_displayed() and not _by_id(driver, "problem").is_displayed()
    assert httpx.get(f"{explorer_server}/v1/jobs/{job_id}", timeout=10).json()["state"] == "cancelled"


def test_with_a_token_the_page_asks_for_it_once_and_sends_it(driver: Any, token_server: str) -> None:
    driver.get(token_server)
    WebDriverWait(driver, 30).until(lambda d: _by_id(d, "auth").is_displayed())
    assert not _by_id(driver, "compute").is_enabled()  # nothing listed before the token
    assert driver.find_elements(By.CSS_SELECTOR, "#star option") == []
    _by_id(driver, "token").send_keys(TOKEN)
    _by_id(driver, "auth-form").submit()
    WebDriverWait(driver, 30).until(lambda d: _by_id(d, "compute").is_enabled())
    assert not _by_id(driver, "auth").is_displayed()
    assert "M2V" in [o.get_attribute("value") for o in driver.find_elements(By.CSS_SELECTOR, "#star option")]
    _fill(driver, DESIGN)
    _by_id(driver, "compute").click()
    _wait_for(driver, "result", FIRST_JOB_S)
    assert not _by_id(driver, "problem").is_displayed(), _by_id(driver, "problem").text
    assert len(driver.find_elements(By.CSS_SELECTOR, "#budget-table tbody tr")) == 2
    # a reload asks no more: the token is kept for the browser session
    _open(driver, token_server)
    assert not _by_id(driver, "auth").is_displayed()


def test_a_429_says_when_to_retry(driver: Any, token_server: str) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    slow = httpx.post(f"{token_server}/v1/budgets", json=SLOW, headers=auth, timeout=30)
    assert slow.status_code == 202  # holds the only job slot
    try:
        _open(driver, token_server)
        _fill(driver, {**DESIGN, "n_nights": "21"})  # uncached: needs a slot
        _by_id(driver, "compute").click()
        _wait_for(driver, "result", 30)
        box = _by_id(driver, "problem")
        assert box.get_attribute("data-status") == "429"
        assert "Retry in" in box.text and "max_pending_jobs" in box.text
    finally:
        httpx.delete(f"{token_server}/v1/jobs/{slow.json()['job_id']}", headers=auth, timeout=30)


def test_a_503_says_the_data_are_not_built_and_how_to_build_them(driver: Any, bare_server: str) -> None:
    _open(driver, bare_server)
    _fill(driver, DESIGN)
    _by_id(driver, "compute").click()
    _wait_for(driver, "result", 30)
    box = _by_id(driver, "problem")
    assert box.get_attribute("data-status") == "503"
    # each missing product with its state and the command that builds it (the problem's products)
    assert "stars/M2V (missing): telluric-rv data build --only stars" in box.text
