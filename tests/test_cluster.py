"""`run --cluster`: chunks as Ray tasks on a real local cluster (two worker processes,
CPU only, started once for the module): the same table as a single process, a worker
killed mid-run costs only its chunk, and without Ray the option is refused in one line."""

import dataclasses
import threading
import time

import pandas as pd
import pytest
from campaign_files import tiny_campaign
from clirun import run_cli

ray = pytest.importorskip("ray", reason="the cluster extra is not installed")
psutil = pytest.importorskip("psutil")

pytestmark = pytest.mark.xdist_group("cluster")  # one cluster per run (make test's loadgroup)

EDITS = [("chunk_size = 100", "chunk_size = 50")]  # 4 chunks of the tiny campaign


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """The campaign run in one process, the table to compare with."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    from verify.cli import main

    folder = tmp_path_factory.mktemp("single")
    c = tiny_campaign(folder / "in", EDITS)
    with redirect_stdout(io.StringIO()), redirect_stderr(io.StringIO()):
        try:
            main(["run", str(c), "--out", str(folder / "out"), "--quiet"])
        except SystemExit as e:
            assert e.code == 0
    return c, pd.read_parquet(folder / "out" / "scenarios").sort_values("scenario_id")


def _table(folder):
    return pd.read_parquet(folder / "scenarios").sort_values("scenario_id").reset_index(drop=True)


def _same(a, b):
    a, b = a.reset_index(drop=True), b.reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_a_cluster_run_gives_the_single_process_table(cluster, single, tmp_path, capsys):
    c, reference = single
    code, out, err = run_cli(["run", c, "--out", tmp_path / "r", "--cluster", "auto"], capsys)
    assert code == 0, err
    _same(_table(tmp_path / "r"), reference)
    import json

    m = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert m["cluster"]["cpus"] == 2 and m["cluster"]["workers"]
    assert sum(w["chunks"] for w in m["cluster"]["workers"].values()) == 4
    assert "workers" in err and "boat-steps/s" in err


def _chunk_workers():
    return [
        p
        for p in psutil.process_iter(["cmdline"])
        if any("simulate_chunk" in part for part in (p.info["cmdline"] or []))
    ]


def test_a_worker_killed_mid_run_costs_only_its_chunk(cluster, single, tmp_path, capsys):
    c, reference = single
    result = {}

    def go():  # the library call, as the CLI makes it (signal handlers need the main thread)
        from verify.engine.campaign import load_campaign
        from verify.engine.runner import run_campaign

        try:
            run_campaign(
                load_campaign(c), tmp_path / "k", quiet=True, log=lambda m: None, cluster="auto"
            )
            result["ok"] = True
        except Exception as e:  # noqa: BLE001  reported below
            result["error"] = repr(e)

    t = threading.Thread(target=go)
    t.start()
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and t.is_alive():
        busy = _chunk_workers()
        if busy:
            time.sleep(1.0)  # let it be well into its chunk
            busy[0].kill()
            killed = busy[0].pid
        time.sleep(0.2)
    t.join(timeout=600)
    assert killed is not None, "no worker was seen running a chunk"
    assert result.get("ok"), result
    _same(_table(tmp_path / "k"), reference)


def test_without_ray_the_option_is_refused(monkeypatch, tmp_path, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails
    c = tiny_campaign(tmp_path / "in")
    code, _, err = run_cli(["run", c, "--out", tmp_path / "o", "--cluster", "local"], capsys)
    assert code == 2 and err.count("\n") == 1 and "pip install -e '.[cluster]'" in err
    assert not (tmp_path / "o").exists()


def test_design_candidates_score_the_same_on_the_cluster(cluster, tmp_path):
    """The design search's judge: a batch of candidate lanes cut among the workers gives
    the same per-lane results as in this process (what `design --cluster` relies on)."""
    import numpy as np

    from verify.design.command import _judge
    from verify.design.evaluate import heading_table
    from verify.engine.campaign import load_campaign
    from verify.engine.cluster import JudgeOnCluster
    from verify.missions.mission import compile_mission

    campaign = load_campaign(tiny_campaign(tmp_path, EDITS))
    cm = compile_mission(campaign.mission)
    judge = _judge(cm, campaign, 99, 64)
    lists = [list(s.headings_deg) for s in campaign.mission.sites]
    other = [list(reversed(h)) for h in lists]  # a second candidate: every list reversed
    tables = [heading_table(lists)] * 64 + [heading_table(other)] * 64
    scenarios = np.concatenate([np.arange(64), np.arange(64)])
    here = judge.run_here(tables, scenarios)
    judge.executor = JudgeOnCluster("auto")
    there = judge.run(tables, scenarios)
    assert set(here) == set(there)
    for k in here:
        np.testing.assert_array_equal(here[k], there[k], err_msg=k)
    assert judge.evaluations == 2 * 128
    assert not np.array_equal(here["outcome"][:64], here["outcome"][64:])  # two candidates
    # the search then trains on a sample of those scenarios (`Judge.focus`): the workers,
    # which keep their judge, must run the new rows, not the old ones of the same index
    plain = judge.lane_cost(here)
    judge.focus(np.arange(63, 31, -1), np.full(32, 2.0))
    there = judge.run([heading_table(lists)] * 32, np.arange(32))
    for k in ("outcome", "end_time_s", "end_x_m"):
        np.testing.assert_array_equal(here[k][63:31:-1], there[k], err_msg=k)
    np.testing.assert_allclose(judge.lane_cost(there), 2.0 * plain[63:31:-1])
    # the design's sweep rounds screen with shorter horizons (the judge's campaign
    # replaced, its name and seed the same): the workers must take the new one
    judge.campaign = dataclasses.replace(judge.campaign, horizon_s=60.0)
    short_here = judge.run_here([heading_table(lists)] * 32, np.arange(32))
    short_there = judge.run([heading_table(lists)] * 32, np.arange(32))
    np.testing.assert_array_equal(short_here["outcome"], short_there["outcome"])
    assert np.sum(short_there["outcome"] == "timeout") > np.sum(there["outcome"] == "timeout")


def test_a_driver_killed_mid_run_resumes_without_the_cluster(single, tmp_path):
    """`sailverify run --cluster local:2` killed (SIGKILL) once its first chunk is
    written: `run --resume` in one process finishes it, to the single-process table."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    c, reference = single
    exe = str(Path(sys.executable).with_name("sailverify"))
    out = tmp_path / "d"
    cmd = [exe, "run", str(c), "--out", str(out), "--quiet", "--cluster", "local:2"]
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and driver.poll() is None:
        if list((out / "scenarios").glob("part-*.parquet")):
            break
        time.sleep(0.2)
    assert driver.poll() is None, "the run ended before it could be killed"
    # the driver and the Ray instance it started (its children), as a lost machine
    lost = [driver.pid, *(p.pid for p in psutil.Process(driver.pid).children(recursive=True))]
    for pid in lost:
        try:
            psutil.Process(pid).send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    driver.wait()
    parts = len(list((out / "scenarios").glob("part-*.parquet")))
    assert 1 <= parts < 4
    done = subprocess.run(
        [exe, "run", str(c), "--out", str(out), "--resume", "--quiet"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    _same(_table(out), reference)
