"""The verification service against a real uvicorn server on 127.0.0.1 and a real HTTP
client: submit, progress, report, Parquet, gate, cancel and resume, a server killed
mid-job and restarted, every refusal, a bounded load, and the page in headless Chromium.

The jobs are small tiny-bay campaigns (chunks of 8 scenarios), so that a job has several
chunks to be interrupted between.
"""

from __future__ import annotations

import functools
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest

httpx = pytest.importorskip("httpx", reason="the service extra: pip install -e '.[service]'")
pytest.importorskip("fastapi", reason="the service extra: pip install -e '.[service]'")
pytest.importorskip("uvicorn", reason="the service extra: pip install -e '.[service]'")

from browser import CHROMIUM, FLAGS, NO_CHROMIUM  # noqa: E402
from campaign_files import tiny_campaign  # noqa: E402
from clirun import run_cli  # noqa: E402

from verify.service.client import StatusLoad  # noqa: E402

pytestmark = pytest.mark.xdist_group("service")  # one server per run (make test's loadgroup)

TOKEN = "test-token-0123456789abcdef"
# generous: on a loaded 2-core CI machine a job's validation (a mission compiled) can take
# many seconds; what the tests judge is the answer, and the load test its own latencies
# (httpx's module functions, not a Client: no cookie jar carried from one request to the
# next, so every request says exactly what it sends)
HTTP = SimpleNamespace(
    **{
        verb: functools.partial(getattr(httpx, verb), timeout=120.0)
        for verb in ("get", "post", "delete")
    }
)
# 64 scenarios in 8 chunks, westerly winds and a fair horizon (so that the gate can judge)
SMALL = [
    ("scenarios = 200", "scenarios = 64"),
    ("chunk_size = 100", "chunk_size = 8"),
    ("dt_s = 0.1", "dt_s = 0.05"),
    ("from_deg = [0.0, 360.0]", "from_deg = [200.0, 340.0]"),
    ("horizon_s = 900.0", 'horizon_s = "auto"\nhorizon_max_s = 1500.0'),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`sailverify serve` in its own process (its own session, so that a kill takes it and
    nothing else)."""

    def __init__(self, data: Path, *flags: str):
        self.data, self.flags = data, flags
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None

    def start(self):
        token_file = self.data.parent / "token.txt"
        token_file.write_text(TOKEN)
        cmd = [sys.executable, "-c", "from verify.cli import main; main()", "serve"]
        cmd += ["--port", str(self.port), "--data", str(self.data)]
        cmd += ["--token-file", str(token_file), *self.flags]
        self.log = open(self.data.parent / f"server-{self.port}.log", "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT)
        for _ in range(1200):
            try:
                if HTTP.get(self.url + "/", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            assert self.proc.poll() is None, Path(self.log.name).read_text()
            time.sleep(0.1)
        self.stop(signal.SIGKILL)  # leave no server behind a failed start
        raise AssertionError("the server did not answer within 120 s")

    def stop(self, sig=signal.SIGTERM):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(timeout=120)
        self.log.close()


AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _upload(folder: Path, land="island.geojson", mission="mission.toml"):
    return [
        ("campaign", ("campaign.toml", (folder / "campaign.toml").read_bytes())),
        ("mission", (mission, (folder / "mission.toml").read_bytes())),
        ("files", (land, (folder / "island.geojson").read_bytes())),
    ]


def _submit(server, folder, **form):
    r = HTTP.post(server.url + "/api/jobs", files=_upload(folder), data=form, headers=AUTH)
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["status"] == "queued" and len(body["id"]) >= 16
    return body["id"]


def _wait(server, job_id, until=("finished", "failed", "cancelled"), timeout=300, check=None):
    t0 = time.time()
    while time.time() - t0 < timeout:
        job = HTTP.get(f"{server.url}/api/jobs/{job_id}").json()
        if job["status"] in until or (check is not None and check(job)):
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s")


def _table(server, job_id) -> pd.DataFrame:
    r = HTTP.get(f"{server.url}/api/jobs/{job_id}/scenarios.parquet")
    assert r.status_code == 200
    return pd.read_parquet(io.BytesIO(r.content))


def _chunks_written(data: Path, job_id: str) -> int:
    try:
        m = json.loads((data / "results" / job_id / "manifest.json").read_text())
    except (OSError, ValueError):
        return 0
    return len(m["chunks"]["done"])


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("inputs")
    tiny_campaign(folder, SMALL)
    return folder


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("service")
    s = Server(root / "data", "--max-upload-mb", "1", "--max-scenarios", "5000").start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def reference(server, inputs):
    """A job run start to end while 200 status requests a second hammer the server."""
    job_id = _submit(server, inputs)
    with StatusLoad(server.url, f"/api/jobs/{job_id}", rate=200.0, threads=4) as load:
        job = _wait(server, job_id)
    return {
        "id": job_id,
        "job": job,
        "table": _table(server, job_id),
        "latencies": load.latencies,
        "errors": load.errors,
        "seconds": load.seconds,
    }


def test_submit_poll_report_parquet_under_load(server, inputs, reference, tmp_path, capsys):
    job = reference["job"]
    assert job["status"] == "finished", job["error"]
    assert job["progress"]["done"] == job["progress"]["total"] == 64
    assert job["summary"]["scenarios"] == 64 and job["mission"] == "Tiny bay"
    # the load: about 200 requests a second for the whole job, none failed, quick answers
    lat = sorted(reference["latencies"])
    assert not reference["errors"], reference["errors"][:5]
    assert len(lat) / reference["seconds"] > 100, (len(lat), reference["seconds"])
    assert lat[int(0.99 * len(lat))] < 1.0
    # the job is unaffected: its table is the command line's for the same campaign
    code, _, err = run_cli(["run", inputs / "campaign.toml", "--out", tmp_path / "cli"], capsys)
    assert code == 0, err
    from verify.engine.results import read_scenarios

    cli = read_scenarios(tmp_path / "cli")
    pd.testing.assert_frame_equal(reference["table"], cli, check_dtype=True)
    # the report and its figures
    r = HTTP.get(f"{server.url}/api/jobs/{reference['id']}/report/")
    assert r.status_code == 200 and "<html" in r.text.lower() and 'src="coverage.png"' in r.text
    png = HTTP.get(f"{server.url}/api/jobs/{reference['id']}/report/coverage.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    summary = HTTP.get(f"{server.url}/api/jobs/{reference['id']}/summary.json").json()
    assert summary["outcomes"] == job["summary"]["outcomes"]
    listed = HTTP.get(server.url + "/api/jobs", params={"mission": "Tiny bay"}).json()["jobs"]
    assert reference["id"] in [j["id"] for j in listed]
    history = HTTP.get(server.url + "/api/missions").json()["missions"]["Tiny bay"]
    assert history[0]["arrival"] == job["summary"]["outcomes"]["reached"]["rate"]
    print(
        f"load: {len(lat)} requests in {reference['seconds']:.1f} s, median "
        f"{1000 * lat[len(lat) // 2]:.1f} ms, p99 {1000 * lat[int(0.99 * len(lat))]:.1f} ms"
    )


def test_gate_over_http_both_ways(server, reference):
    url = f"{server.url}/api/jobs/{reference['id']}/gate"
    lenient = {"min_success": 0.0, "max_collision": 1.0, "allow_unsafe_sites": True}
    r = HTTP.post(url, json=lenient, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["pass"] is True
    r = HTTP.post(url, json={**lenient, "min_success": 1.0}, headers=AUTH)
    assert r.status_code == 200 and r.json()["pass"] is False
    assert any(c["check"] == "success" and not c["pass"] for c in r.json()["checks"])
    r = HTTP.post(url, json={"min_sucess": 0.5}, headers=AUTH)
    assert r.status_code == 400 and "min_sucess" in r.json()["error"]
    assert HTTP.post(url, json=lenient).status_code == 401


def test_submit_command_waits_and_gates(server, inputs, reference, capsys, monkeypatch):
    monkeypatch.setenv("SAILVERIFY_TOKEN", TOKEN)
    code, out, err = run_cli(
        ["submit", inputs / "campaign.toml", "--server", server.url, "--gate", "--scenarios", "8"],
        capsys,
    )
    assert code in (0, 1), err
    assert "gate: " in out and "finished: verdict" in out
    assert ("gate: pass" in out) == (code == 0)
    monkeypatch.setenv("SAILVERIFY_TOKEN", "wrong-token-wrong-token")
    code, _, err = run_cli(["submit", inputs / "campaign.toml", "--server", server.url], capsys)
    assert code == 2 and "Authorization" in err and len(err.strip().splitlines()) == 1


def test_cancel_keeps_a_resumable_folder(server, inputs, reference):
    job_id = _submit(server, inputs)
    data = server.data
    _wait(server, job_id, until=(), check=lambda j: _chunks_written(data, job_id) >= 1)
    r = HTTP.delete(f"{server.url}/api/jobs/{job_id}", headers=AUTH)
    assert r.status_code == 200 and r.json()["cancel_requested"]
    job = _wait(server, job_id)
    assert job["status"] == "cancelled"
    written = _chunks_written(data, job_id)
    assert 1 <= written < 8, written
    assert HTTP.get(f"{server.url}/api/jobs/{job_id}/report/").status_code == 409
    r = HTTP.post(f"{server.url}/api/jobs/{job_id}/resume", headers=AUTH)
    assert r.status_code == 200 and r.json()["status"] == "queued"
    assert _wait(server, job_id)["status"] == "finished"
    pd.testing.assert_frame_equal(_table(server, job_id), reference["table"])
    log = HTTP.get(f"{server.url}/api/jobs/{job_id}/log").text
    assert "stopped:" in log  # the first process stopped between two chunks
    # the comparison of two jobs: same campaign and seed, so paired, and no difference
    r = HTTP.get(server.url + "/api/compare", params={"a": reference["id"], "b": job_id})
    assert r.status_code == 200, r.text
    reached = r.json()["overall"]["arrival"]
    assert r.json()["paired"] and reached["p_value"] == 1.0, reached
    _error(HTTP.get(server.url + "/api/compare", params={"a": job_id, "b": "nope"}), 404)


def test_server_killed_mid_job_resumes_with_the_identical_table(tmp_path, inputs, reference):
    data = tmp_path / "data"
    s = Server(data).start()
    job_id = _submit(s, inputs)
    queued = _submit(s, inputs, scenarios="8")  # waits behind it (one worker)
    _wait(s, job_id, until=(), check=lambda j: _chunks_written(data, job_id) >= 1)
    assert _chunks_written(data, job_id) < 8
    assert HTTP.get(f"{s.url}/api/jobs/{queued}").json()["status"] == "queued"
    s.stop(signal.SIGKILL)  # no shutdown at all: the job's process gets its parent-death signal
    s2 = Server(data).start()
    try:
        assert HTTP.get(f"{s2.url}/api/jobs/{job_id}").json()["status"] in ("queued", "running")
        job = _wait(s2, job_id)
        assert job["status"] == "finished", job["error"]
        pd.testing.assert_frame_equal(_table(s2, job_id), reference["table"])
        assert "stopped:" in (data / "logs" / f"{job_id}.log").read_text()
        # the queue was kept: the job that waited runs after it
        assert _wait(s2, queued)["status"] == "finished"
    finally:
        s2.stop()


def _error(r, status):
    assert r.status_code == status, (r.status_code, r.text)
    line = r.json()["error"]
    assert line.startswith("sailverify: error: ") and "\n" not in line
    assert "/tmp" not in line and str(Path.home()) not in line  # no server paths
    return line


def test_refusals(server, inputs, tmp_path, capsys):
    url = server.url + "/api/jobs"
    before = set(os.listdir(server.data / "inputs")) if (server.data / "inputs").exists() else set()
    # no token, a wrong token
    _error(HTTP.post(url, files=_upload(inputs)), 401)
    _error(HTTP.post(url, files=_upload(inputs), headers={"Authorization": "Bearer nope"}), 401)
    _error(HTTP.delete(url + "/whatever", headers={"Authorization": "Bearer nope"}), 401)
    # an upload over the server's limit (1 MB here)
    big = [*_upload(inputs), ("files", ("big.geojson", b" " * (2 * 2**20)))]
    assert "at most" in _error(HTTP.post(url, files=big, headers=AUTH), 413)
    # more scenarios than the server runs
    line = _error(
        HTTP.post(url, files=_upload(inputs), data={"scenarios": "9999"}, headers=AUTH), 413
    )
    assert "scenarios" in line
    # the mission's land file outside the job's folder
    escape = tiny_campaign(
        tmp_path / "escape", SMALL, [('land = "island.geojson"', 'land = "../../etc/passwd"')]
    ).parent
    line = _error(HTTP.post(url, files=_upload(escape), headers=AUTH), 400)
    assert "map.land" in line and "not a file of this upload" in line
    # a file name with a path in it
    r = HTTP.post(url, files=_upload(inputs, land="../island.geojson"), headers=AUTH)
    assert "not a plain name" in _error(r, 400)
    # a malformed campaign: the same line as the command line's, without the server's paths
    bad = tiny_campaign(tmp_path / "bad", [*SMALL, ("speed_mps = [0.25, 0.4]", "speed_mps = [0.4")])
    line = _error(HTTP.post(url, files=_upload(bad.parent), headers=AUTH), 400)
    code, _, err = run_cli(["run", bad, "--out", tmp_path / "o"], capsys)
    assert code == 2 and err.strip().replace(f"{bad.parent}/", "") == line
    # a campaign whose values are wrong (the CLI's validation, not only its syntax)
    wrong = tiny_campaign(tmp_path / "wrong", [*SMALL, ("dt_s = 0.05", "dt_s = -1.0")])
    assert "dt_s" in _error(HTTP.post(url, files=_upload(wrong.parent), headers=AUTH), 400)
    # unknown jobs, unknown shipped campaigns, unknown fields
    _error(HTTP.get(url + "/no-such-job"), 404)
    _error(HTTP.post(url, data={"shipped": "../tiny"}, headers=AUTH), 400)
    _error(HTTP.post(url, files=_upload(inputs), data={"colour": "red"}, headers=AUTH), 400)
    _error(HTTP.get(url, params={"status": "sleeping"}), 400)
    # nothing of a refused job was kept
    after = set(os.listdir(server.data / "inputs")) if (server.data / "inputs").exists() else set()
    assert after == before


def test_shipped_campaign_by_name(server):
    r = HTTP.get(server.url + "/api/shipped")
    assert "tiny" in r.json()["shipped"] and "brest_gulf" in r.json()["shipped"]
    r = HTTP.post(
        server.url + "/api/jobs", data={"shipped": "tiny", "scenarios": "4"}, headers=AUTH
    )
    assert r.status_code == 201, r.text
    job = _wait(server, r.json()["id"])
    assert job["status"] == "finished" and job["summary"]["scenarios"] == 4
    # its fixed 900 s horizon is too short for some winds: the gate refuses, as on the CLI
    r = HTTP.post(f"{server.url}/api/jobs/{job['id']}/gate", json={}, headers=AUTH)
    assert "arrival cannot be judged" in _error(r, 400)


def test_private_server_needs_the_token_for_reads(tmp_path):
    s = Server(tmp_path / "data", "--private").start()
    try:
        _error(HTTP.get(s.url + "/api/jobs"), 401)
        assert HTTP.get(s.url + "/api/jobs", headers=AUTH).status_code == 200
        with httpx.Client(timeout=120.0, cookies={"sailverify_token": TOKEN}) as browser:
            assert browser.get(s.url + "/api/jobs").status_code == 200
    finally:
        s.stop()


@pytest.mark.skipif(CHROMIUM is None, reason=NO_CHROMIUM)
def test_page_in_headless_chromium(server, inputs, tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (dev extra)")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(server.url + "/")
            page.fill("#token", TOKEN)
            page.dispatch_event("#token", "change")
            page.set_input_files("input[name=campaign]", str(inputs / "campaign.toml"))
            page.set_input_files("input[name=mission]", str(inputs / "mission.toml"))
            page.set_input_files("input[name=files]", str(inputs / "island.geojson"))
            page.fill("input[name=scenarios]", "16")
            page.click("#submit")
            page.wait_for_selector("#message:has-text('queued job')", timeout=30_000)
            job_id = page.inner_text("#message").split()[-1]
            row = f"#job-{job_id}"
            page.wait_for_selector(f"{row}[data-status=finished]", timeout=240_000)
            page.wait_for_selector(".mission svg circle")
            page.screenshot(path=str(tmp_path / "jobs.png"), full_page=True)
            page.click(f"{row} a.report-link")
            page.wait_for_selector("img", timeout=30_000)
            page.wait_for_function(
                "[...document.images].every(i => i.complete && i.naturalWidth > 0)"
            )
            assert "Tiny bay" in page.content()
            page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        finally:
            browser.close()
    assert (tmp_path / "jobs.png").stat().st_size > 10_000
    shot = os.environ.get("SAILVERIFY_SCREENSHOT")
    if shot:  # docs/service.png is made this way
        shutil.copy(tmp_path / "jobs.png", shot)
