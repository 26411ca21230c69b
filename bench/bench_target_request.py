"""Your target at your site, end to end: a star by parameters, a GDAS site, a real target position.

Starts a real ``telluric-rv serve`` on the user's data directory (``TELLURIC_RV_DATA``,
after ``make setup``), posts the request below (a T4400 dwarf at Paranal with Kitt Peak as
the mismatched site, 1100-1300 nm in 20 orders, J band, 60 nights of the target at
RA 330.84 / Dec -56.79 in its season), follows its job and prints each stage as it is
reported with the seconds since the POST (the season at plan time, the site's windows,
the star's segments, the orders), then the budget, the cached repeat's latency and the
numbers of presets and sites the server lists.  The first run builds what the request
needs; later runs answer from the cache (give ``--ra`` another target, or a fresh data
directory, for a cold run).

    PYTHONPATH=. .venv/bin/python bench/bench_target_request.py [--ra 330.84] [--dec -56.79] [--repeats 50]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import httpx
from _server import start_server

from service.config import default_data_root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ra", type=float, default=330.84)
    ap.add_argument("--dec", type=float, default=-56.79)
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    body = {"star": {"teff_k": 4400, "logg": 4.5, "m_h": 0.0},
            "site": "paranal", "mismatch_site": "kitt_peak",
            "coverage": {"min_nm": 1100, "max_nm": 1300, "n_orders": 20}, "ranges": [{"preset": "J"}],
            "nights": {"n_nights": 60, "target": {"ra_deg": args.ra, "dec_deg": args.dec}}}
    data = os.environ.get("TELLURIC_RV_DATA", str(default_data_root()))
    proc, url = start_server("--workers", "1", env={"TELLURIC_RV_DATA": data}, ready="/readyz",
                             timeout_s=300.0)
    try:
        with httpx.Client(base_url=url, timeout=120.0) as c:
            t0 = time.perf_counter()
            r = c.post("/v1/budgets", json=body)
            print(f"POST {r.status_code} after {time.perf_counter() - t0:.1f} s")
            if r.status_code == 202:
                last = None
                while True:
                    job = c.get(r.headers["Location"], params={"wait": 5}).json()
                    if (job.get("stage"), job.get("message")) != last:
                        last = (job.get("stage"), job.get("message"))
                        print(f"  {time.perf_counter() - t0:6.1f} s {job.get('stage')}: {job.get('message')}")
                    if job["state"] not in ("queued", "running"):
                        break
                print(f"job {job['state']} {time.perf_counter() - t0:.1f} s after the POST")
                r = c.post("/v1/budgets", json=body)
            out = r.json()
            if r.status_code != 200:
                print(json.dumps(out, indent=1))
                return
            print(f"nights from {out.get('nights_start')}, {out.get('nights_skipped')} skipped")
            for rg in out["ranges"]:
                print(f"{rg['name']}: {rg.get('n_orders')} orders, "
                      f"photon limit {rg['photon_limited_m_s']:.3f} m/s")
                for method, m in rg["methods"].items():
                    print(f"  {method:24s} rms {m['rms_m_s']:.3f} m/s")
            lat = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                c.post("/v1/budgets", json=body)
                lat.append((time.perf_counter() - t) * 1e3)
            print(f"cached repeat: p50 {statistics.median(lat):.2f} ms ({args.repeats} POSTs)")
            stars, sites = c.get("/v1/stars").json(), c.get("/v1/sites").json()
            presets = [s["id"] for s in stars if s.get("kind") == "preset"]
            print(f"GET /v1/stars: {len(presets)} presets {presets}")
            print(f"GET /v1/sites: {[(s['id'], s['pwv_source']) for s in sites]}")
    finally:
        proc.terminate()
        proc.wait(timeout=60)


if __name__ == "__main__":
    main()
