"""Schemathesis against a real server on the real data products: the 202 job path and figures too.

``tests/service/test_openapi.py`` is the bounded version CI runs (analytic inputs, 25
cases per operation).  This script fuzzes a real ``telluric-rv serve`` (no analytic
inputs) over loopback on the built data products, so accepted budgets queue real jobs
(202), and it seeds one real simulation and one job whose ids replace the generated
path parameters in most cases, so the simulation, table, figure and job routes answer
for real ids too.  The data directory is a throw-away folder whose ``products``,
``raw`` and ``downloads`` link to the real ones (the real cache and job store are not
touched).

    .venv/bin/python bench/bench_fuzz.py [--examples 200] [--data ~/.cache/telluric-rv]

Prints the cases per operation and mode, the status counts, the 5xx count and every
failed check (a 5xx, an undocumented status or content type, a body off its schema).
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

REPO = Path(__file__).resolve().parents[1]
SEED_BODY = {
    "star": "M2V",
    "resolving_power": 30_000,
    "nights": {"n_nights": 20},
    "coverage": {"min_nm": 1000.0, "max_nm": 1060.0, "n_orders": 3},
    "ranges": [{"min_nm": 1000.0, "max_nm": 1060.0, "name": "all"}],
}
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


def _phoenix_unreachable(response: Any) -> bool:
    """A 503 ``star-source-unavailable`` problem (``star_source: "phoenix"``, server unreachable)."""
    if response.status_code != 503:
        return False
    try:
        return str(response.json().get("type", "")).endswith("/star-source-unavailable")
    except ValueError:
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _linked_data_dir(real: Path, tmp: Path) -> Path:
    data = tmp / "data"
    data.mkdir()
    for name in ("products", "raw", "downloads"):
        if (real / name).exists():
            (data / name).symlink_to((real / name).resolve(), target_is_directory=True)
    return data


def main() -> int:
    from service.config import default_data_root

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=200, help="cases per operation and mode")
    ap.add_argument("--data", type=Path, default=default_data_root())
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--analytic-inputs", action="store_true",
                    help="analytic spectra, no data products (a dry run of this script)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        data = _linked_data_dir(args.data.expanduser(), Path(tmp))
        port = _free_port()
        env = {**os.environ, "TELLURIC_RV_DATA": str(data), "MPLBACKEND": "Agg",
               # star_source "phoenix" uses PHOENIX products already built in the data, never the network
               "TELLURIC_RV_PHOENIX_URL": (Path(tmp) / "no-phoenix-mirror").as_uri()}
        env.pop("TELLURIC_RV_API_TOKEN", None)
        log = open(Path(tmp) / "server.log", "wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--log-level", "warning",
             "--max-pending-jobs", "4", "--max-job-seconds", "60",
             *(["--analytic-inputs"] if args.analytic_inputs else [])],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
        )
        url = f"http://127.0.0.1:{port}"
        try:
            return _fuzz(url, args.examples, rng, proc)
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()
            text = (Path(tmp) / "server.log").read_text(errors="replace")
            print(f"server log: {text.count('Traceback')} traceback(s), "
                  f"{text.count('unhandled error')} unhandled error(s)")


def _fuzz(url: str, examples: int, rng: random.Random, proc: subprocess.Popen[bytes]) -> int:
    deadline = time.monotonic() + 120
    while True:
        try:
            ready = httpx.get(f"{url}/readyz", timeout=2)
            if ready.status_code == 200:
                break
            if time.monotonic() > deadline:
                print(f"not ready: {ready.text}")
                return 2
        except httpx.TransportError:
            if proc.poll() is not None or time.monotonic() > deadline:
                print("server did not start")
                return 2
        time.sleep(0.5)
    with httpx.Client(base_url=url, timeout=600) as c:
        t0 = time.monotonic()
        r = c.post("/v1/budgets", json=SEED_BODY)
        job_id, sim = r.json()["job_id"] if r.status_code == 202 else None, r.json()["simulation_id"]
        while job_id and c.get(f"/v1/jobs/{job_id}").json()["state"] in ("queued", "running"):
            time.sleep(0.5)
        print(f"seed simulation {sim} computed in {time.monotonic() - t0:.1f} s")
    real = {"simulation_id": sim, "job_id": job_id}
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    statuses: Counter[int] = Counter()
    per_op: Counter[str] = Counter()
    failures: list[str] = []
    unreachable = [0]  # 503 star-source-unavailable: documented, and expected without network

    def _one(case: Any, op: Any, mode: GenerationMode) -> None:
        for name, value in real.items():  # real ids in most positive cases
            if value and mode is GenerationMode.POSITIVE and name in (case.path_parameters or {}):
                if rng.random() < 0.7:
                    case.path_parameters[name] = value
        response = case.call(timeout=120)
        statuses[response.status_code] += 1
        per_op[f"{op.label} [{mode.value}]"] += 1
        checks = CHECKS
        if _phoenix_unreachable(response):  # star_source "phoenix" with no PHOENIX server reachable
            unreachable[0] += 1
            checks = [c for c in CHECKS if c is not not_a_server_error]
        try:
            case.validate_response(response, checks=checks)
        except Exception as exc:  # a failed check: record it, keep fuzzing
            failures.append(f"{op.label} [{mode.value}] -> {response.status_code}: "
                            f"{str(exc).splitlines()[0][:200]}")

    t0 = time.monotonic()
    for result in schema.get_all_operations():
        op = result.ok()
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):

            @given(case=op.as_strategy(generation_mode=mode))
            @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck),
                      database=None, derandomize=True)
            def run(case: Any) -> None:
                _one(case, op, mode)  # noqa: B023 - run() is called inside this iteration

            try:
                run()
            except Unsatisfiable:  # nothing to violate (negative mode of a parameterless GET)
                pass
    elapsed = time.monotonic() - t0
    total = sum(statuses.values())
    n5xx = sum(n for s, n in statuses.items() if s >= 500) - unreachable[0]
    print(f"schemathesis {schemathesis.__version__}: {total} cases over {len(per_op)} operation-modes "
          f"in {elapsed:.0f} s")
    for label, n in sorted(per_op.items()):
        print(f"  {n:>5}  {label}")
    print("statuses: " + ", ".join(f"{s}: {n}" for s, n in sorted(statuses.items())))
    print(f"5xx: {n5xx} (besides {unreachable[0]} documented 503 star-source-unavailable: the PHOENIX "
          f"server of star_source=phoenix unreachable from here); failed checks: {len(failures)}")
    for line in dict.fromkeys(failures):
        print("  ", line)
    return 1 if (n5xx or failures) else 0


if __name__ == "__main__":
    sys.exit(main())
