"""`sailverify submit`: send a campaign to a server, wait for it, gate it (for CI jobs)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from verify.errors import COMMAND_LINE, EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, InputError
from verify.missions.tomlread import load_toml
from verify.service.uploads import CAMPAIGN_FILE

TOKEN_ENV = "SAILVERIFY_TOKEN"


def read_token(token_file: Path | None) -> str:
    if token_file is not None:
        try:
            return Path(token_file).read_text().strip()
        except OSError as e:
            raise InputError(token_file, "--token-file", f"cannot read ({e.strerror})") from None
    token = os.environ.get(TOKEN_ENV)
    if not token:
        raise InputError(
            COMMAND_LINE, "--token-file", f"give the server's token (--token-file or ${TOKEN_ENV})"
        )
    return token


def campaign_files(campaign: Path) -> list[tuple[str, Path]]:
    """(field, path) of what a campaign needs uploaded: itself, its mission, the files
    the mission and the campaign name."""
    campaign = Path(campaign)
    doc = load_toml(campaign)
    c = doc.get("campaign") if isinstance(doc.get("campaign"), dict) else {}
    mission_name = c.get("mission")
    if not isinstance(mission_name, str):
        raise InputError(campaign, "campaign.mission", "missing: the campaign names no mission")
    mission = campaign.parent / mission_name
    files = [("campaign", campaign), ("mission", mission)]
    m = load_toml(mission)
    land = m.get("map", {}).get("land") if isinstance(m.get("map"), dict) else None
    if isinstance(land, str):
        files.append(("files", mission.parent / land))
    if isinstance(c.get("scenarios_file"), str):
        files.append(("files", campaign.parent / c["scenarios_file"]))
    for _, p in files:
        if not p.is_file():
            raise InputError(p, "file", "not found")
    return files


def _error_line(r) -> str:
    try:
        return r.json()["error"]
    except (ValueError, KeyError, TypeError):
        return f"sailverify: error: server: HTTP {r.status_code}: {r.text[:200]}"


def submit(
    server: str,
    token: str,
    campaign: Path | None = None,
    shipped: str | None = None,
    scenarios: int | None = None,
    seed: int | None = None,
    wait: bool = False,
    gate: bool = False,
    baseline: str | None = None,
    echo=None,
    poll_s: float = 2.0,
) -> int:
    """Submit one job; with ``wait`` follow it to its end, with ``gate`` judge it.
    Returns the exit code: as `gate`'s with ``gate``, else 0 finished, 1 cancelled, 2
    refused or failed."""
    import click
    import httpx

    echo = echo or click.echo
    base = server.rstrip("/")
    auth = {"Authorization": f"Bearer {token}"}
    form = {k: str(v) for k, v in (("scenarios", scenarios), ("seed", seed)) if v is not None}
    handles = []
    try:
        if shipped is not None:
            form["shipped"] = shipped
            files = None
        else:
            files = []
            for field, p in campaign_files(campaign):
                f = open(p, "rb")  # noqa: SIM115 - closed below
                handles.append(f)
                name = CAMPAIGN_FILE if field == "campaign" else p.name
                files.append((field, (name, f, "application/octet-stream")))
        try:
            with httpx.Client(timeout=60.0) as http:
                r = http.post(f"{base}/api/jobs", data=form, files=files, headers=auth)
                if r.status_code != 201:
                    echo(_error_line(r), err=True)
                    return EXIT_BAD_INPUT
                job_id = r.json()["id"]
                echo(f"submitted job {job_id}: {base}/api/jobs/{job_id}")
                if not (wait or gate):
                    return EXIT_OK
                job = _follow(http, base, job_id, auth, echo, poll_s)
                if job["status"] == "failed":
                    echo(job["error"] or "sailverify: error: the job failed", err=True)
                    return EXIT_BAD_INPUT
                if job["status"] == "cancelled":
                    echo(f"job {job_id} was cancelled", err=True)
                    return EXIT_FAILED
                reached = job["summary"]["outcomes"]["reached"]
                echo(
                    f"finished: verdict {job['summary']['verdict']}, arrival "
                    f"{100 * reached['rate']:.2f} % [{100 * reached['lower']:.2f}, "
                    f"{100 * reached['upper']:.2f}]; report {base}{job['links']['report']}"
                )
                if not gate:
                    return EXIT_OK
                body = {} if baseline is None else {"baseline": baseline}
                r = http.post(f"{base}/api/jobs/{job_id}/gate", json=body, headers=auth)
                if r.status_code != 200:
                    echo(_error_line(r), err=True)
                    return EXIT_BAD_INPUT
                result = r.json()
                for c in result["checks"]:
                    echo(f"{'PASS' if c['pass'] else 'FAIL'} {c['check']}: {c['detail']}")
                echo(f"gate: {'pass' if result['pass'] else 'FAIL'} (job {job_id})")
                return EXIT_OK if result["pass"] else EXIT_FAILED
        except httpx.HTTPError as e:
            raise InputError(COMMAND_LINE, "--server", f"{base}: {e}") from None
    finally:
        for f in handles:
            f.close()


def _follow(http, base, job_id, auth, echo, poll_s) -> dict:
    last = None
    while True:
        r = http.get(f"{base}/api/jobs/{job_id}", headers=auth)
        if r.status_code != 200:
            raise InputError(COMMAND_LINE, "--server", _error_line(r))
        job = r.json()
        p = job["progress"]
        line = f"{job['status']}: {p['done']} of {p['total']} scenarios"
        if p.get("eta_s") and job["status"] == "running":
            line += f", ETA {p['eta_s']:.0f} s"
        if line != last:
            echo(line, err=True)
            last = line
        if job["status"] in ("finished", "failed", "cancelled"):
            return job
        time.sleep(poll_s)


class StatusLoad:
    """GET ``url + path`` at ``rate`` requests a second in all, from ``threads`` clients,
    while the ``with`` block runs: a load check of a server. Afterwards ``latencies`` (s),
    ``errors`` (status codes or exceptions) and ``seconds`` (how long it ran)."""

    def __init__(self, url: str, path: str, rate: float = 200.0, threads: int = 4):
        import threading

        self.url, self.path, self.period = url, path, threads / rate
        self.latencies, self.errors, self.seconds = [], [], 0.0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._client) for _ in range(threads)]

    def _client(self) -> None:
        import httpx

        with httpx.Client(base_url=self.url, timeout=10) as c:
            next_t = time.perf_counter()
            while not self._stop.is_set():
                t = time.perf_counter()
                try:
                    r = c.get(self.path)
                    if r.status_code != 200:
                        self.errors.append(r.status_code)
                except httpx.HTTPError as e:
                    self.errors.append(repr(e))
                self.latencies.append(time.perf_counter() - t)
                next_t += self.period
                time.sleep(max(0.0, next_t - time.perf_counter()))

    def __enter__(self):
        self._t0 = time.perf_counter()
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        for t in self._threads:
            t.join()
        self.seconds = time.perf_counter() - self._t0
        return False
