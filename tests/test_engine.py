"""The campaign engine: reproducibility, resume, replay, outcomes, the results folder."""

import signal
import time

import jax
import pandas as pd
import pyarrow.parquet as pq
import pytest
from campaign_files import purpose_built, start_run, tiny_campaign
from clirun import run_cli

from verify.engine import simulate as E
from verify.engine.campaign import load_campaign
from verify.engine.results import read_manifest, read_scenarios
from verify.engine.runner import replay_scenario, run_campaign
from verify.missions.mission import compile_mission

SHORT = [("horizon_s = 900.0", "horizon_s = 600.0")]


def _table(folder):
    df = read_scenarios(folder)
    return df.drop(columns=[]).reset_index(drop=True)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """650 scenarios of the tiny bay, 5 minutes each, in chunks of 600."""
    d = tmp_path_factory.mktemp("ref")
    c = tiny_campaign(d / "c", SHORT)
    run_campaign(load_campaign(c, scenarios=650, chunk_size=600), d / "out", quiet=True)
    return c, d / "out"


def test_same_table_whatever_the_chunk_size(reference_run, tmp_path):
    c, ref = reference_run
    run_campaign(load_campaign(c, scenarios=650, chunk_size=100), tmp_path / "out", quiet=True)
    a, b = _table(ref), _table(tmp_path / "out")
    assert len(a) == 650 and list(a["scenario_id"]) == list(range(650))
    pd.testing.assert_frame_equal(a, b)
    assert len(set(a["outcome"])) >= 3  # a table that means something


def test_killed_run_resumes_to_the_same_table(reference_run, tmp_path, capsys):
    c, ref = reference_run
    out = tmp_path / "out"
    proc = start_run(c, out, scenarios=650, chunk_size=100, wait_for_part=1)
    time.sleep(0.3)  # well inside the next chunk
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    manifest = read_manifest(out)
    assert manifest["status"] == "running" and len(manifest["chunks"]["done"]) < 7
    # re-running without --resume refuses, with one line
    code, _, err = run_cli(
        ["run", c, "--out", out, "--scenarios", 650, "--chunk-size", 100, "--quiet"], capsys
    )
    assert code == 2 and "unfinished" in err
    run_campaign(load_campaign(c, scenarios=650, chunk_size=100), out, resume=True, quiet=True)
    pd.testing.assert_frame_equal(_table(ref), _table(out))
    assert read_manifest(out)["status"] == "complete"
    leftovers = [p for p in out.rglob("*") if p.name.startswith(".")]
    assert leftovers == []  # no temporary files


def test_finished_folder_refuses_unless_resume_or_force(reference_run, capsys):
    c, ref = reference_run
    args = ["run", c, "--out", ref, "--scenarios", 650, "--chunk-size", 600, "--quiet"]
    code, out, err = run_cli(args, capsys)
    assert code == 2 and "finished" in err and len(err.strip().splitlines()) == 1
    code, out, err = run_cli(args + ["--resume"], capsys)
    assert code == 0 and "nothing to do" in err
    code, out, err = run_cli(["run", c, "--out", ref, "--scenarios", 651, "--quiet"], capsys)
    assert code == 2 and "another campaign" in err


def test_replay_reaches_the_same_outcome(reference_run):
    _, ref = reference_run
    df = read_scenarios(ref)
    picks = df.groupby("outcome").head(1)["scenario_id"]  # every outcome once
    for sid in picks:
        row, replayed, trace, _, _ = replay_scenario(ref, int(sid))
        assert replayed["outcome"] == row["outcome"]
        assert replayed["end_time_s"] == pytest.approx(row["end_time_s"], abs=1e-9)
        assert replayed["min_clearance_m"] == pytest.approx(row["min_clearance_m"], abs=1e-4)
        assert len(trace) == round(row["end_time_s"] / 0.1)


def test_replay_command_writes_trace_and_plot(reference_run, tmp_path, capsys):
    _, ref = reference_run
    code, out, err = run_cli(
        [
            "replay",
            ref,
            "--scenario",
            5,
            "--out",
            tmp_path / "t.parquet",
            "--plot",
            tmp_path / "t.png",
        ],
        capsys,
    )
    assert code == 0, err
    trace = pd.read_parquet(tmp_path / "t.parquet")
    assert {"t_s", "x_m", "y_m", "heading_deg", "site", "phase", "sheet_deg"} <= set(trace.columns)
    assert (tmp_path / "t.png").stat().st_size > 30_000
    code, _, err = run_cli(["replay", ref, "--scenario", 10_000], capsys)
    assert code == 2 and "--scenario" in err


def test_results_are_readable_by_pandas_pyarrow_and_duckdb(reference_run):
    import duckdb

    _, ref = reference_run
    parts = sorted((ref / "scenarios").glob("part-*.parquet"))
    by_pandas = read_scenarios(ref)
    by_arrow = pq.read_table(ref / "scenarios").to_pandas()
    assert len(by_arrow) == len(by_pandas) == 650
    q = f"SELECT outcome, count(*) AS n FROM read_parquet('{ref}/scenarios/*.parquet') GROUP BY 1"
    con = duckdb.connect()
    by_duck = dict(con.execute(q).fetchall())
    assert by_duck == by_pandas["outcome"].value_counts().to_dict()
    tracks = con.execute(f"SELECT count(*) FROM read_parquet('{ref}/tracks/*.parquet')").fetchall()
    assert tracks[0][0] > 650 and parts


def test_manifest_records_what_was_run(reference_run):
    c, ref = reference_run
    m = read_manifest(ref)
    assert m["status"] == "complete" and m["chunks"]["done"] == [0, 1]
    assert m["campaign"]["sha256"] == load_campaign(c, scenarios=650).sha256
    assert len(m["mission"]["sha256"]) == 64 and m["seed"] == 7
    assert m["timings"]["engine_s"] > 0 and m["timings"]["boat_steps"] > 0
    df = read_scenarios(ref)
    assert m["timings"]["boat_steps"] == int(df["boat_steps"].sum())
    assert {"jax", "numpy", "sailverify"} <= set(m["versions"])
    for name in ("land.geojson", "cells.geojson", "sites.geojson", "mission.json"):
        assert (ref / "mission" / name).is_file()
    columns = set(df.columns)
    for col in (
        "scenario_id",
        "wind_from_deg",
        "wind_speed_mps",
        "wave_p11",
        "gps_sigma_m",
        "compass_bias_deg",
        "start_offset_m",
        "outcome",
        "end_time_s",
        "min_clearance_m",
        "min_clearance_x_m",
        "end_site",
        "site_changes",
        "heading_switches",
        "sail_sweeps",
        "distance_m",
        "time_in_site_0_s",
    ):
        assert col in columns, col


def test_a_second_chunk_does_not_recompile(tmp_path):
    c = load_campaign(tiny_campaign(tmp_path, SHORT), scenarios=128, chunk_size=64)
    cm = compile_mission(c.mission)
    ctx = E.make_context(cm, c.dt_s, c.horizon_steps)
    segment = E.make_segment(c.block_steps, blocks=2)
    for ids in (range(0, 64), range(64, 128)):
        keys, params, start, padding, _ = E.prepare_batch(c, cm, list(ids), 64)
        carry = E.init_carry(start, params, ctx, padding)
        jax.block_until_ready(segment(carry, keys, params, ctx, 0))
    assert segment._cache_size() == 1


CLIFF = {
    "type": "Polygon",
    "coordinates": [[[0, 2000], [3000, 2000], [3000, 3000], [0, 3000], [0, 2000]]],
}


@pytest.mark.parametrize(
    "outcome, kw",
    [
        # wind from the west, heading north straight at a shore 500 m away
        (
            "collision",
            dict(
                start=(1500, 1500), target=(1500, 200), headings=(0, 10), wind_from=270, land=CLIFF
            ),
        ),
        # a beam reach straight to a target 800 m east
        ("reached", dict(start=(1000, 1500), target=(1800, 1500), headings=(90, 150), wind_from=0)),
        # a beam reach out of the area to the east
        ("escaped", dict(start=(2500, 1500), target=(200, 200), headings=(90, 150), wind_from=0)),
        # headings that never lead to the target, and a short horizon
        (
            "timeout",
            dict(
                start=(1500, 1500),
                target=(200, 200),
                headings=(90, 30),
                wind_from=0,
                area="0.0, 0.0, 8000.0, 8000.0",
                horizon=300.0,
            ),
        ),
        # a boat with (almost) no mass: the explicit step overflows
        (
            "numerical",
            dict(
                start=(1500, 1500),
                target=(200, 200),
                headings=(90, 30),
                wind_from=0,
                boat="p9 = 1e-30",
            ),
        ),
    ],
)
def test_each_outcome_from_a_purpose_built_scenario(outcome, kw, tmp_path):
    c = purpose_built(tmp_path, outcome, **kw)
    run_campaign(load_campaign(c), tmp_path / "out", quiet=True)
    df = read_scenarios(tmp_path / "out")
    assert set(df["outcome"]) == {outcome}, df["outcome"].value_counts()
    if outcome == "collision":
        assert (df["min_clearance_m"] <= 3.0 + 1e-3).all()
        assert (df["min_clearance_y_m"] > 1900).all()


@pytest.mark.parametrize(
    "edit, field",
    [
        (("scenarios = 200", "scenarios = 0"), "campaign.scenarios"),
        (("speed_mps = [0.25, 0.4]", "speed_mps = [0.4, 0.25]"), "wind.speed_mps"),
        (("speed_mps = [0.25, 0.4]", "sped_mps = 0.3"), "wind.sped_mps"),
        (("sigma_m = [0.5, 2.0]", "sigma_m = { choise = [1.0] }"), "gps.sigma_m.choise"),
        (("outage_mean_s = 10.0", "outage_mean_s = 0.0"), "gps.outage_mean_s"),
        (('mission = "mission.toml"', 'mission = "nope.toml"'), "file"),
        (
            ("[compass]", "[controller]\nsheet_max_deg = [10.0, 50.0]\n\n[compass]"),
            "controller.sheet_max_deg",
        ),
        (
            ("[compass]", "[controller]\nresume_heading = [0.0, 1.0]\n\n[compass]"),
            "controller.resume_heading",
        ),
        (
            ("[compass]", "[controller]\nirons_tack = { choice = [0.0, 3.0] }\n\n[compass]"),
            "controller.irons_tack",
        ),
    ],
)
def test_bad_campaign_gives_one_line(edit, field, tmp_path, capsys):
    c = tiny_campaign(tmp_path / "c", [edit])
    code, out, err = run_cli(["run", c, "--out", tmp_path / "out"], capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and f": {field}: " in err, err
    assert not (tmp_path / "out").exists()


def test_a_long_tail_on_fewer_lanes_gives_the_same_results(tmp_path):
    """Compaction (the last boats gathered into a smaller batch) changes nothing."""
    import numpy as np

    from verify.engine.ideal import Polar, water_route
    from verify.engine.runner import _shardings, horizons

    auto = 'horizon_s = "auto"\nhorizon_factor = 4.0\nhorizon_max_s = 3000.0'
    c = load_campaign(tiny_campaign(tmp_path, [("horizon_s = 900.0", auto)]), scenarios=256)
    cm = compile_mission(c.mission)
    ctx = E.make_context(cm, c.dt_s, c.horizon_steps)
    keys, params, start, padding, cols = E.prepare_batch(c, cm, range(256), 256)
    _, horizon = horizons(c, cm, (water_route(cm), Polar(cm.mission)), cols, 256)
    shard, _ = _shardings(jax.devices())
    segment = E.make_segment(c.block_steps, blocks=6)
    calls = []

    def counted(*a):
        calls.append(int(a[0].rec.outcome.shape[0]))
        return segment(*a)

    out = []
    for compact in (None, counted):
        carry = E.init_carry(start, params, ctx, padding, horizon)
        carry, k, p = (jax.device_put(x, shard) for x in (carry, keys, params))
        out.append(
            E.run_to_end(
                segment, carry, k, p, ctx, c.horizon_steps, c.block_steps, 256, compact=compact
            )
        )
    assert calls and min(calls) < 256  # the tail did run on fewer lanes
    (a, sa), (b, sb) = out
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert len(sa) == len(sb)
    for x, y in zip(sa, sb, strict=True):
        alive = x.alive
        np.testing.assert_array_equal(alive, y.alive)
        for f in ("x", "y", "theta", "site", "heading_idx"):
            np.testing.assert_array_equal(getattr(x, f)[alive], getattr(y, f)[alive])


@pytest.mark.parametrize("lookahead", [4, 1])
def test_refilled_lanes_give_each_chunk_exactly_as_run_alone(tmp_path, monkeypatch, lookahead):
    """A lane whose scenario ended takes the next one (verify.engine.stream): every
    chunk's rows and tracks are those of the chunk run on its own lanes (with a short
    lookahead the batch also shrinks to a chunk's tail and grows again)."""
    import numpy as np

    from verify.engine import stream as S
    from verify.engine.runner import ChunkEngine

    auto = 'horizon_s = "auto"\nhorizon_factor = 4.0\nhorizon_max_s = 3000.0'
    c = load_campaign(tiny_campaign(tmp_path, [("horizon_s = 900.0", auto)]), chunk_size=128)
    engine = ChunkEngine(c, compile_mission(c.mission), 128)
    chunks = [(k, np.arange(k * 128, (k + 1) * 128)) for k in range(3)]
    mixed = []
    segment = S.Stream._segment

    def watched(self):
        mixed.append(len(set(self.lane_chunk[self.lane_chunk >= 0].tolist())))
        segment(self)

    monkeypatch.setattr(S.Stream, "_segment", watched)
    monkeypatch.setattr(S, "LOOKAHEAD", lookahead)
    streamed = list(engine.stream(chunks))
    assert [k for k, _ in streamed] == [0, 1, 2]  # in order
    assert max(mixed) > 1  # lanes of a chunk were refilled from the next
    for (_, ids), (_, (table, tracks, run)) in zip(chunks, streamed, strict=True):
        alone, alone_tracks, alone_run = engine.run(ids)
        pd.testing.assert_frame_equal(alone.to_pandas(), table.to_pandas())
        order = [("scenario_id", "ascending"), ("t_s", "ascending")]
        pd.testing.assert_frame_equal(alone_tracks.sort_by(order).to_pandas(), tracks.to_pandas())
        assert run["boat_steps"] == alone_run["boat_steps"] > 0
    assert len(set(pd.concat([t.to_pandas() for _, (t, _, _) in streamed])["outcome"])) >= 2
