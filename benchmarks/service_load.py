"""Status requests against a running job: latency and errors at a fixed request rate.

Starts `sailverify serve` on loopback with a fresh data folder, submits one job (the
shipped tiny campaign by default) and, while it runs, sends ``--rate`` requests per
second to ``GET /api/jobs/{id}`` for ``--seconds`` from ``--threads`` clients; prints
the count, errors and latency quantiles, and whether the job's table equals a second,
unloaded run of the same job.

    python benchmarks/service_load.py --rate 200 --seconds 30
"""

from __future__ import annotations

import argparse
import io
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import pandas as pd

from verify.service.client import StatusLoad


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _finish(url, job_id, auth) -> dict:
    while True:
        job = httpx.get(f"{url}/api/jobs/{job_id}", headers=auth).json()
        if job["status"] in ("finished", "failed", "cancelled"):
            return job
        time.sleep(0.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=200.0, help="requests per second in all")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--threads", type=int, default=4)
    ap.add_argument("--shipped", default="tiny")
    ap.add_argument("--scenarios", type=int, default=2000)
    args = ap.parse_args()

    root = Path(tempfile.mkdtemp(prefix="sailverify-load-"))
    token = secrets.token_urlsafe(24)
    (root / "token").write_text(token)
    port = _port()
    url, auth = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {token}"}
    cmd = [sys.executable, "-c", "from verify.cli import main; main()", "serve"]
    cmd += ["--port", str(port), "--data", str(root / "data"), "--token-file", str(root / "token")]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(300):
            try:
                httpx.get(url + "/", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.1)
        form = {"shipped": args.shipped, "scenarios": str(args.scenarios)}
        ids = [httpx.post(url + "/api/jobs", data=form, headers=auth).json()["id"] for _ in (0, 1)]
        while httpx.get(f"{url}/api/jobs/{ids[0]}").json()["status"] != "running":
            time.sleep(0.1)
        with StatusLoad(url, f"/api/jobs/{ids[0]}", args.rate, args.threads) as load:
            time.sleep(args.seconds)
        latencies, errors, wall = load.latencies, load.errors, load.seconds
        status = httpx.get(f"{url}/api/jobs/{ids[0]}").json()["status"]
        jobs = [_finish(url, i, auth) for i in ids]
        tables = [
            pd.read_parquet(io.BytesIO(httpx.get(f"{url}/api/jobs/{i}/scenarios.parquet").content))
            for i in ids
        ]
    finally:
        server.terminate()
        server.wait(timeout=120)
    lat = np.array(latencies) * 1000
    print(f"{len(lat)} requests in {wall:.1f} s ({len(lat) / wall:.0f}/s), {len(errors)} errors")
    print(
        f"latency ms: median {np.median(lat):.1f}, p90 {np.quantile(lat, 0.9):.1f}, "
        f"p99 {np.quantile(lat, 0.99):.1f}, max {lat.max():.1f}"
    )
    print(f"job still {status} at the end of the load; both jobs {[j['status'] for j in jobs]}")
    print(f"loaded job's table equals the unloaded one's: {tables[0].equals(tables[1])}")
    rates = [j["progress"]["rate_boat_steps_per_s"] / 1e6 for j in jobs]
    print(f"engine rate, loaded job {rates[0]:.2f} M boat-steps/s, unloaded {rates[1]:.2f}")


if __name__ == "__main__":
    main()
