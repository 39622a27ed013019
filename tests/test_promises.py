"""Promises of the README and the docs that no other test held: campaign sampling, the
per-scenario record against a replay, devices, the environment's statistics, the
attribution rules, the gate's thresholds and the CLI flags."""

import json
import math
import os
import shutil
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from campaign_files import finished_tiny, purpose_built, tiny_campaign
from clirun import run_cli
from scipy import stats

from model.boat import BoatState, euler_step
from model.environment import WindParams, wind_init, wind_step
from verify.analysis.stats import attribute, site_table
from verify.engine.campaign import load_campaign, sample_columns, scenario_params
from verify.engine.results import read_manifest, read_scenarios, write_manifest
from verify.engine.runner import replay_scenario, run_campaign

SHORT = [("horizon_s = 900.0", "horizon_s = 300.0")]


@pytest.fixture(scope="module")
def run64(tmp_path_factory):
    return finished_tiny(tmp_path_factory.mktemp("promises"))


# --- sampling ------------------------------------------------------------------------


def test_sampling_uniform_choice_disc_units_and_overrides(tmp_path):
    c = tiny_campaign(
        tmp_path,
        [
            ("[waves]", "[controller]\nrudder_gain = { choice = [1.0, 2.0, 4.0] }\n\n[waves]"),
            ("[compass]", "[start]\noffset_m = 40.0\n\n[compass]"),
        ],
    )
    campaign = load_campaign(c, scenarios=4000)
    cols = sample_columns(campaign, np.arange(4000))
    # uniform on [lo, hi]: within the bounds and Kolmogorov-Smirnov-consistent
    lo, hi = 0.25, 0.4
    v = cols["wind_speed_mps"]
    assert v.min() >= lo and v.max() <= hi
    assert stats.kstest((v - lo) / (hi - lo), "uniform").pvalue > 1e-3
    # every choice drawn, about equally often
    counts = pd.Series(cols["ctrl_rudder_gain"]).value_counts()
    assert set(counts.index) == {1.0, 2.0, 4.0} and counts.min() > 1200
    # the start: uniform in its disc (r^2 uniform, angle uniform)
    sx, sy = campaign.mission.start
    dx, dy = cols["start_x_m"] - sx, cols["start_y_m"] - sy
    r2 = (dx**2 + dy**2) / 40.0**2
    assert r2.max() <= 1.0 + 1e-9
    assert stats.kstest(r2, "uniform").pvalue > 1e-3
    ang = (np.arctan2(dy, dx) + np.pi) / (2 * np.pi)
    assert stats.kstest(ang, "uniform").pvalue > 1e-3
    # degrees become radians where the model wants them; overrides reach the parameters
    boat, wind, sensors, ctrl, start, _ = scenario_params(campaign, cols)
    assert np.allclose(sensors.compass_sigma, cols["compass_sigma_deg"] * math.pi / 180.0)
    assert np.allclose(wind.shift_sigma, cols["wind_shift_sigma_deg"] * math.pi / 180.0)
    assert np.array_equal(ctrl.rudder_gain, cols["ctrl_rudder_gain"])
    assert np.allclose(start.theta, math.pi / 2 - cols["start_heading_deg"] * math.pi / 180)


def test_a_wind_from_270_pushes_the_boat_east(tmp_path):
    c = tiny_campaign(tmp_path, [("from_deg = [0.0, 360.0]", "from_deg = 270.0")])
    campaign = load_campaign(c, scenarios=4)
    _, wind, _, _, _, _ = scenario_params(campaign, sample_columns(campaign, np.arange(4)))
    boat = campaign.mission.boat
    b = BoatState(*(jnp.zeros(()) for _ in range(5)))
    for _ in range(50):  # sheet 0 and no speed: only the drift term acts
        b = euler_step(b, 0.0, 0.0, 0.3, float(wind.psi0[0]), 0.0, boat, 0.1)
    assert float(b.x) > 0.1 and abs(float(b.y)) < 1e-6 * float(b.x)


# --- the per-scenario record against a step-by-step replay -----------------------------


def test_record_matches_a_replay_trace(run64):
    _, out = run64
    rows = read_scenarios(out)
    dt = read_manifest(out)["campaign"]["dt_s"]
    for sid in (0, 5, 17, 40):
        row, _, trace, _, cm = replay_scenario(out, sid)
        site, idx = trace["site"].to_numpy(), trace["heading_idx"].to_numpy()
        prev_site = np.concatenate([[-1], site[:-1]])
        prev_idx = np.concatenate([[0], idx[:-1]])
        changed = site != prev_site
        assert row["site_changes"] == int(np.sum(changed & (prev_site >= 0)))
        switched = ~changed & (idx != prev_idx)
        assert row["heading_switches"] == int(switched.sum())
        assert row["sail_sweeps"] == int(changed.sum() + switched.sum())
        for i in range(len(cm.points)):
            assert row[f"time_in_site_{i}_s"] == pytest.approx(
                dt * np.sum(site == i), rel=1e-4, abs=1e-3
            )
        r = rows.loc[rows.scenario_id == sid].iloc[0]
        x = np.concatenate([[r["start_x_m"]], trace["x_m"].to_numpy()])
        y = np.concatenate([[r["start_y_m"]], trace["y_m"].to_numpy()])
        assert row["distance_m"] == pytest.approx(
            np.sum(np.hypot(np.diff(x), np.diff(y))), rel=1e-4
        )


# --- devices -----------------------------------------------------------------------------


def test_same_table_on_one_and_two_host_devices(run64, tmp_path):
    c, ref = run64
    out = tmp_path / "two"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    cmd = [sys.executable, "-m", "verify.cli", "run", str(c), "--out", str(out)]
    cmd += ["--scenarios", "64", "--chunk-size", "32", "--quiet"]
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    assert len(read_manifest(out)["versions"]["devices"]) == 2
    pd.testing.assert_frame_equal(read_scenarios(ref), read_scenarios(out))


# --- the environment's statistics -----------------------------------------------------


@pytest.mark.parametrize("dt", [0.05, 0.2])
def test_ou_wind_has_its_stated_spread_whatever_dt(dt):
    rng = np.random.default_rng(0)
    n = 4000
    p = WindParams(
        a0=0.3, psi0=0.0, shift_sigma=0.2, shift_tau=30.0, gust_sigma=0.05, gust_tau=10.0
    )
    w = wind_init(jnp.zeros(n))
    for _ in range(int(150.0 / dt)):  # five shift time constants: stationary
        w = wind_step(
            w, p, dt, jnp.asarray(rng.standard_normal(n)), jnp.asarray(rng.standard_normal(n))
        )
    assert np.std(np.asarray(w.shift)) == pytest.approx(
        0.2 * math.sqrt(1 - math.exp(-10)), rel=0.05
    )
    assert np.std(np.asarray(w.gust)) == pytest.approx(0.05, rel=0.05)


def test_sensor_outages_last_their_stated_mean():
    from model.sensors import _markov

    rng = np.random.default_rng(1)
    n, dt, mean = 2000, 0.1, 8.0
    ok = jnp.ones(n, bool)
    history = []
    for _ in range(6000):
        ok = _markov(ok, jnp.asarray(rng.uniform(size=n)), 0.01, mean, dt)
        history.append(np.asarray(ok))
    h = np.array(history)
    starts = (~h[1:] & h[:-1]).sum()
    down_time = (~h[1:]).sum() * dt
    assert starts > 500
    assert down_time / starts == pytest.approx(mean, rel=0.1)


# --- attribution and verdicts ------------------------------------------------------------


def _frame(**cols):
    return pd.DataFrame(cols)


def test_timeout_is_owned_by_its_last_stretch_with_ties_and_fallback():
    df = _frame(
        scenario_id=[0, 1, 2],
        outcome=["timeout", "timeout", "timeout"],
        end_site=[0, 0, 2],
    )
    tracks = _frame(
        scenario_id=[0] * 10 + [1, 1],
        t_s=[100.0 * k for k in range(1, 9)] + [950.0, 990.0, 950.0, 990.0],
        site=[0] * 8 + [1, 1, 1, 2],
    )
    owner = attribute(df, tracks, horizon_s=1000.0, last_stretch_s=100.0)
    # 0: most of its time in site 0, its last stretch in site 1
    # 1: a tie between sites 1 and 2 in the last stretch goes to the lower index
    # 2: no track in its last stretch: its end site
    assert list(owner) == [1, 1, 2]


def test_a_site_is_unsafe_by_its_failure_rate_alone():
    n = 40
    df = _frame(
        scenario_id=np.arange(n),
        outcome=["escaped"] * 30 + ["reached"] * 10,
        end_site=[0] * n,
        time_in_site_0_s=np.full(n, 10.0),
    )
    empty = _frame(scenario_id=[], t_s=[], site=[], heading_idx=[])
    settings = dict(confidence=0.95, threshold=0.2, horizon_s=1000.0, last_stretch_s=100.0)
    table, _ = site_table(df, empty, ["only"], settings)
    row = table.iloc[0]
    assert row["collisions"] == 0 and row["failure_lower"] > 0.2 and row["verdict"] == "unsafe"


# --- the gate's thresholds, both ways ----------------------------------------------------


def test_gate_passes_against_an_equal_baseline_and_each_threshold_cuts_both_ways(
    run64, tmp_path, capsys
):
    _, out = run64
    folder = tmp_path / "g"
    shutil.copytree(out, folder)
    lenient = ["--min-success", "0", "--max-collision", "1", "--min-clearance", "-1e9"]
    lenient += ["--allow-unsafe-sites"]
    code, text, err = run_cli(["gate", folder, "--baseline", out, *lenient], capsys)
    assert code == 0, text + err
    assert "PASS no regression" in text
    s = json.loads((folder / "summary.json").read_text())
    rate_c = s["outcomes"]["collision"]["upper"]
    q = s["clearance_m"]["0.5"]
    cases = [
        (
            ["--max-collision", f"{rate_c + 0.01}"],
            ["--max-collision", f"{rate_c - 0.01}"],
            "collision",
        ),
        (["--min-clearance", f"{q - 1}"], ["--min-clearance", f"{q + 1}"], "clearance"),
        (
            ["--clearance-quantile", "0.5", "--min-clearance", f"{q - 0.5}"],
            ["--clearance-quantile", "0.01", "--min-clearance", f"{q + 0.5}"],
            "clearance",
        ),
    ]
    low = s["outcomes"]["reached"]["lower"]
    cases.append(
        (
            ["--min-success", f"{max(low - 0.01, 0.0)}"],
            ["--min-success", f"{low + 0.01}"],
            "success",
        )
    )
    base = [
        "--clearance-quantile",
        "0.5",
        "--min-success",
        "0",
        "--allow-unsafe-sites",
        "--max-collision",
        "1",
        "--min-clearance",
        "-1e9",
    ]
    for passing, failing, check in cases:
        code, text, _ = run_cli(["gate", folder, *base, *passing], capsys)
        assert code == 0 and f"PASS {check}" in text, text
        code, text, _ = run_cli(["gate", folder, *base, *failing], capsys)
        assert code == 1 and f"FAIL {check}" in text, text
    unsafe = s["unsafe_sites"]
    code, text, _ = run_cli(
        ["gate", folder, "--min-success", "0", "--max-collision", "1", "--min-clearance", "-1e9"],
        capsys,
    )
    assert (code == 1 and "FAIL sites" in text) if unsafe else code == 0


# --- CLI flags -------------------------------------------------------------------------


def test_run_force_leaves_no_stale_aggregates_and_seed_overrides(run64, tmp_path, capsys):
    c, out = run64
    folder = tmp_path / "f"
    shutil.copytree(out, folder)
    assert run_cli(["report", folder], capsys)[0] == 0
    assert (folder / "site_sectors.parquet").is_file()
    args = ["run", c, "--out", folder, "--scenarios", 64, "--chunk-size", 32, "--quiet"]
    code, _, err = run_cli(args + ["--force", "--seed", 99], capsys)
    assert code == 0, err
    for name in ("site_sectors.parquet", "sites.parquet", "summary.json", "report"):
        assert not (folder / name).exists(), name
    m = read_manifest(folder)
    assert m["seed"] == 99 and m["campaign"]["seed"] == 99
    a, b = read_scenarios(out), read_scenarios(folder)
    assert not np.allclose(a["wind_from_deg"], b["wind_from_deg"])


def test_report_threshold_and_sector(run64, tmp_path, capsys):
    _, out = run64
    folder = tmp_path / "r"
    shutil.copytree(out, folder)
    assert run_cli(["report", folder, "--threshold", "1.0", "--sector", "90"], capsys)[0] == 0
    s = json.loads((folder / "summary.json").read_text())
    assert len(s["success_by_sector"]) <= 4
    assert not s["marginal_sites"] and all(site["verdict"] != "marginal" for site in s["sites"])
    assert run_cli(["report", folder, "--threshold", "0.0"], capsys)[0] == 0
    s0 = json.loads((folder / "summary.json").read_text())
    failing = [site for site in s0["sites"] if site["failures"] > 0]
    assert failing and all(site["verdict"] == "unsafe" for site in failing)


def test_replay_refuses_changed_inputs(run64, tmp_path, capsys):
    c, out = run64
    work = tmp_path / "w"
    shutil.copytree(c.parent, work)
    folder = tmp_path / "o"
    run_campaign(
        load_campaign(work / "campaign.toml", scenarios=64, chunk_size=32), folder, quiet=True
    )
    (work / "campaign.toml").write_text((work / "campaign.toml").read_text() + "\n# edited\n")
    code, _, err = run_cli(["replay", folder, "--scenario", "1"], capsys)
    assert code == 2 and "changed" in err and len(err.strip().splitlines()) == 1


def test_resume_runs_only_the_missing_chunks(run64, tmp_path):
    c, out = run64
    folder = tmp_path / "res"
    shutil.copytree(out, folder)
    m = read_manifest(folder)
    del m["files"]["scenarios/part-00001.parquet"]
    m["status"] = "running"
    steps_before = m["timings"]["boat_steps"]
    write_manifest(folder, m)
    (folder / "scenarios" / "part-00001.parquet").unlink()
    done = run_campaign(
        load_campaign(c, scenarios=64, chunk_size=32), folder, resume=True, quiet=True
    )
    chunk1 = read_scenarios(out).query("scenario_id >= 32")["boat_steps"].sum()
    assert done["timings"]["boat_steps"] - steps_before == chunk1
    pd.testing.assert_frame_equal(read_scenarios(out), read_scenarios(folder))


def test_export_c_command_carries_non_default_settings(tmp_path, capsys):
    purpose_built(
        tmp_path, "export", start=(500, 500), target=(2500, 500), headings=(90, 30), wind_from=0
    )
    mission = tmp_path / "mission.toml"
    mission.write_text(
        mission.read_text() + "\n[controller]\nrudder_gain = 2.5\ncheck_window_s = 45.0\n"
    )
    code, out, err = run_cli(["export-c", mission, "--out", tmp_path / "c"], capsys)
    assert code == 0, err
    tables = (tmp_path / "c" / "sailverify_tables.h").read_text()
    assert f"{float.hex(2.5)}f" in tables  # rudder_gain, exactly as the float32 the engine uses
    assert f"{float.hex(45.0)}f" in tables  # check_window_s
