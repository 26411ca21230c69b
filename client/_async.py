"""Asynchronous client (httpx.AsyncClient); same methods as :class:`TelluricRVClient`, awaited."""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Mapping, Sequence
from types import TracebackType
from typing import Any

import httpx

from api_schemas import (
    BudgetRequest,
    BudgetResponse,
    CrxOut,
    InstrumentOut,
    JobOut,
    MethodOut,
    NightsOut,
    OrderSelectionOut,
    OrdersOut,
    PeriodogramOut,
    SensitivityOut,
    SimulationOut,
    SiteOut,
    StarOut,
    StarUploadOut,
    SweepOut,
    ValidationOut,
    WavelengthRangeOut,
)
from client._base import (
    DEFAULT_URL,
    Progress,
    analysis_params,
    as_request,
    as_sweep,
    check,
    finished,
    long_poll_s,
    next_interval,
    parse,
    parse_budget_or_job,
    sweep_finished,
    upload_request,
)
from client._errors import JobTimeout

__all__ = ["AsyncTelluricRVClient"]


class AsyncTelluricRVClient:
    """Typed asyncio client of the telluric-RV budget service.

    Parameters
    ----------
    base_url : str
        Service root, e.g. ``http://127.0.0.1:8000``.
    timeout : float
        Per-request timeout, s (following a job has its own ``timeout``).
    http : httpx.Client, optional
        A pre-configured async client (transport, auth, a FastAPI TestClient); not closed by us.

    Examples
    --------
    >>> async with AsyncTelluricRVClient("http://127.0.0.1:8000") as c:   # doctest: +SKIP
    ...     b = await c.budget(star="M2V", ranges=[{"preset": "NEID"}], progress=print)
    ...     b.ranges[0].methods["ccf_division"].rms_m_s
    """

    def __init__(
        self, base_url: str = DEFAULT_URL, *, timeout: float = 30.0, http: httpx.AsyncClient | None = None
    ) -> None:
        self._own = http is None
        self._http = http if http is not None else httpx.AsyncClient(base_url=base_url, timeout=timeout)

    async def aclose(self) -> None:
        if self._own:
            await self._http.aclose()

    async def __aenter__(self) -> AsyncTelluricRVClient:
        return self

    async def __aexit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()

    # presets and probes
    async def instruments(self) -> list[InstrumentOut]:
        return parse(await self._http.get("/v1/instruments"), list[InstrumentOut])

    async def bands(self) -> list[WavelengthRangeOut]:
        return parse(await self._http.get("/v1/bands"), list[WavelengthRangeOut])

    async def stars(self) -> list[StarOut]:
        return parse(await self._http.get("/v1/stars"), list[StarOut])

    async def upload_star(
        self,
        path: str | os.PathLike[str] | None = None,
        *,
        wavelength: Sequence[float] | None = None,
        flux: Sequence[float] | None = None,
        wavelength_unit: str,
        frame: str,
        name: str | None = None,
    ) -> str:
        """Upload a spectrum (``POST /v1/stars``): :meth:`client.TelluricRVClient.upload_star`, awaited."""
        parts = upload_request(path, wavelength, flux, wavelength_unit=wavelength_unit, frame=frame,
                               name=name)
        return parse(await self._http.post("/v1/stars", **parts), StarUploadOut).id

    async def uploaded_star(self, star_id: str) -> StarUploadOut:
        """The stored description of an upload (``GET /v1/stars/{id}``): range, sampling, sha256."""
        return parse(await self._http.get(f"/v1/stars/{star_id}"), StarUploadOut)

    async def sites(self) -> list[SiteOut]:
        return parse(await self._http.get("/v1/sites"), list[SiteOut])

    async def methods(self) -> list[MethodOut]:
        return parse(await self._http.get("/v1/methods"), list[MethodOut])

    async def healthz(self) -> dict[str, Any]:
        return parse(await self._http.get("/healthz"), dict[str, Any])

    async def ready(self) -> bool:
        """True when ``/readyz`` answers 200 (the job store and the cache answer; budgets are admitted
        or refused by the products each reads)."""
        return (await self._http.get("/readyz")).status_code == 200

    # budgets and jobs
    async def submit_budget(
        self, request: BudgetRequest | Mapping[str, Any] | None = None, **fields: Any
    ) -> BudgetResponse | JobOut:
        """POST the budget: the budget itself (cached) or the job computing it (202)."""
        body = as_request(request, fields).model_dump(mode="json", exclude_unset=True)
        return parse_budget_or_job(await self._http.post("/v1/budgets", json=body))

    async def job(self, job_id: str, *, wait: float = 0.0) -> JobOut:
        """The job's state; ``wait > 0``: a long poll, answered once it finishes or after ``wait`` s."""
        params = {"wait": round(wait, 3)} if wait > 0 else None
        return parse(await self._http.get(f"/v1/jobs/{job_id}", params=params), JobOut)

    async def cancel(self, job_id: str) -> JobOut:
        return parse(await self._http.delete(f"/v1/jobs/{job_id}"), JobOut)

    async def job_result(self, job_id: str) -> BudgetResponse:
        return parse(await self._http.get(f"/v1/jobs/{job_id}/result"), BudgetResponse)

    async def wait(
        self,
        job_id: str,
        *,
        timeout: float = 3600.0,
        poll_interval: float = 0.1,
        max_interval: float = 2.0,
        progress: Progress | None = None,
        long_poll: float = 5.0,
    ) -> JobOut:
        """Follow a job until done; raises :class:`~client.JobFailed` or :class:`~client.JobTimeout`.

        Long polls (``GET /v1/jobs/{id}?wait=``, at most ``long_poll`` s each): the end
        of the job is seen within ~20 ms.  A server that answers at once (no long poll)
        is polled with a back-off from ``poll_interval`` to ``max_interval``.
        """
        deadline = time.monotonic() + timeout
        interval = poll_interval
        while True:
            asked = time.monotonic()
            wait = long_poll_s(long_poll, deadline - asked, self._http)
            job = await self.job(job_id, wait=wait)
            if progress is not None:
                progress(job.stage, job.progress, job.message)
            if finished(job):
                return job
            if time.monotonic() + interval > deadline:
                raise JobTimeout(job, timeout)
            if time.monotonic() - asked < 0.5 * wait or wait == 0:  # not long-polled: back off
                await asyncio.sleep(interval)
                interval = next_interval(interval, max_interval)

    async def budget(
        self,
        request: BudgetRequest | Mapping[str, Any] | None = None,
        *,
        timeout: float = 3600.0,
        poll_interval: float = 0.1,
        progress: Progress | None = None,
        **fields: Any,
    ) -> BudgetResponse:
        """The budget, following a 202 job to completion (``progress(stage, fraction, message)``)."""
        answer = await self.submit_budget(request, **fields)
        if isinstance(answer, BudgetResponse):
            if progress is not None:
                progress("cached", 1.0, "served from cache")
            return answer
        await self.wait(answer.job_id, timeout=timeout, poll_interval=poll_interval, progress=progress)
        return await self.job_result(answer.job_id)

    # simulations
    async def simulation(self, simulation_id: str) -> SimulationOut:
        return parse(await self._http.get(f"/v1/simulations/{simulation_id}"), SimulationOut)

    async def orders(self, simulation_id: str, *, snr: float = 100.0) -> OrdersOut:
        return parse(
            await self._http.get(f"/v1/simulations/{simulation_id}/orders", params={"snr": snr}), OrdersOut
        )

    async def nights(
        self, simulation_id: str, *, range: str | None = None, order: int | None = None
    ) -> NightsOut:
        params = {k: v for k, v in {"range": range, "order": order}.items() if v is not None}
        return parse(
            await self._http.get(f"/v1/simulations/{simulation_id}/nights", params=params), NightsOut
        )

    async def table_csv(self, simulation_id: str, table: str, **params: Any) -> str:
        """``orders`` or ``nights`` as CSV text."""
        r = check(
            await self._http.get(
                f"/v1/simulations/{simulation_id}/{table}", params=params, headers={"Accept": "text/csv"}
            )
        )
        return r.text

    async def figure(self, simulation_id: str, name: str) -> bytes:
        """PNG bytes of one per-simulation figure."""
        return check(await self._http.get(f"/v1/simulations/{simulation_id}/figures/{name}.png")).content

    # what the telluric error looks like (docs/analysis.md)
    async def periodogram(self, simulation_id: str, *, range: str | None = None,
                    method: str = "ccf_no_correction") -> PeriodogramOut:
        """Lomb-Scargle periodogram of a range's nightly RV: strongest peak, 1 yr and harmonics."""
        r = await self._http.get(f"/v1/simulations/{simulation_id}/periodogram",
                               params=analysis_params(range, method))
        return parse(r, PeriodogramOut)

    async def sensitivity(self, simulation_id: str, *, range: str | None = None,
                    method: str = "ccf_no_correction", pwv_scale: float = 0.5) -> SensitivityOut:
        """RMS per PWV and airmass tercile, slopes, and a site with ``pwv_scale`` x the PWV."""
        r = await self._http.get(f"/v1/simulations/{simulation_id}/sensitivity",
                               params=analysis_params(range, method, pwv_scale=pwv_scale))
        return parse(r, SensitivityOut)

    async def crx(self, simulation_id: str, *, range: str | None = None,
            method: str = "ccf_no_correction") -> CrxOut:
        """Per-night chromatic index and whether it flags the telluric error."""
        r = await self._http.get(f"/v1/simulations/{simulation_id}/crx",
                               params=analysis_params(range, method))
        return parse(r, CrxOut)

    async def analysis_figure(self, simulation_id: str, kind: str, *, range: str | None = None,
                        methods: list[str] | None = None) -> bytes:
        """PNG of ``periodogram``, ``sensitivity`` or ``crx`` (methods: default all; crx takes one)."""
        params: dict[str, Any] = analysis_params(range, None)
        if methods:
            params["method"] = list(methods)
        r = await self._http.get(f"/v1/simulations/{simulation_id}/{kind}.png", params=params)
        return check(r).content

    async def validation(self) -> ValidationOut:
        """The re-runnable validation checks (control, photon anchors, telluric reference spectra)."""
        return parse(await self._http.get("/v1/validation"), ValidationOut)

    # trade studies
    async def add_instrument(self, **fields: Any) -> InstrumentOut:
        """POST a user instrument arm (id, min_nm, max_nm, resolving_power, sampling_px_per_resel, ...)."""
        return parse(await self._http.post("/v1/instruments", json=fields), InstrumentOut)

    async def submit_sweep(
        self, base: BudgetRequest | Mapping[str, Any] | None = None, **axes: Any
    ) -> SweepOut:
        """POST /v1/sweeps: ``axes`` are lists per axis (``resolving_power=[6e4, 1e5]``)."""
        return parse(await self._http.post("/v1/sweeps", json=as_sweep(base, axes)), SweepOut)

    async def get_sweep(self, sweep_id: str) -> SweepOut:
        return parse(await self._http.get(f"/v1/sweeps/{sweep_id}"), SweepOut)

    async def sweep(
        self,
        base: BudgetRequest | Mapping[str, Any] | None = None,
        *,
        timeout: float = 3600.0,
        poll_interval: float = 0.1,
        max_interval: float = 2.0,
        progress: Progress | None = None,
        **axes: Any,
    ) -> SweepOut:
        """Run a sweep to completion: one row per grid point, each the budget object.

        ``progress("sweep", points done / total, message)`` after each poll.
        """
        sweep = await self.submit_sweep(base, **axes)
        deadline = time.monotonic() + timeout
        interval = poll_interval
        while True:
            if progress is not None:
                progress("sweep", sweep.progress, f"{sweep.points_done}/{sweep.points_total} points")
            if sweep_finished(sweep):
                return sweep
            if time.monotonic() + interval > deadline:
                raise TimeoutError(f"sweep {sweep.sweep_id} not done after {timeout} s")
            await asyncio.sleep(interval)
            interval = next_interval(interval, max_interval)
            sweep = await self.get_sweep(sweep.sweep_id)

    async def sweep_csv(self, sweep_id: str) -> str:
        return check(await self._http.get(f"/v1/sweeps/{sweep_id}", params={"format": "csv"})).text

    async def order_selection(
        self, simulation_id: str, method: str, *, range: str | None = None, snr: float = 400.0,
        **exposure: Any,
    ) -> OrderSelectionOut:
        """Orders minimising the combined nightly error (``magnitude=...`` etc. for the photon model)."""
        params = {"method": method, "snr": snr, **exposure}
        if range is not None:
            params["range"] = range
        return parse(await self._http.get(f"/v1/simulations/{simulation_id}/order-selection", params=params),
                     OrderSelectionOut)
