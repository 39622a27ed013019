"""Falsification and importance sampling: falsified scenarios replay as failures, and
the importance-sampling estimate agrees with a plain campaign of the same mission."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from campaign_files import one_heading_wrong, tiny_campaign
from clirun import run_cli

from verify.cli import main
from verify.engine.campaign import load_campaign, sample_columns
from verify.rare.space import ProductBeta, Space


def test_the_cube_maps_to_the_campaigns_own_sampling(tmp_path):
    """The search's space is the campaign's: the same uniform numbers give the same
    columns as `sample_columns` (here checked on the quantiles of a large sample)."""
    campaign = load_campaign(tiny_campaign(tmp_path))
    space = Space.of(campaign)
    rng = np.random.default_rng(1)
    cols = space.columns(ProductBeta.uniform(space.size).sample(rng, 4000), np.arange(4000))
    drawn = sample_columns(campaign, np.arange(4000))
    for c in ("wind_from_deg", "wind_speed_mps", "wave_p11", "compass_bias_deg"):
        q = [0.1, 0.5, 0.9]
        assert np.quantile(cols[c], q) == pytest.approx(np.quantile(drawn[c], q), rel=0.05, abs=2)
    assert set(cols) == set(drawn)


def test_falsified_scenarios_replay_as_failures(tmp_path, capsys):
    from verify.engine.runner import replay_scenario

    c = tiny_campaign(tmp_path / "in")
    out = tmp_path / "f"
    code, stdout, err = run_cli(["falsify", c, "--out", out, "--budget", "8", "--quiet"], capsys)
    assert code == 1, err  # failures found
    record = json.loads((out / "falsify.json").read_text())
    assert record["failures"] > 0 and record["reproduced"]
    listed = pd.read_parquet(out / "failures.parquet")
    assert len(listed) == record["failures"]
    # a plain run of the written campaign fails in every one of them, as recorded
    again = tmp_path / "again"
    assert run_cli(["run", out / "campaign.toml", "--out", again, "--quiet"], capsys)[0] == 0
    table = pd.read_parquet(again / "scenarios").set_index("scenario_id")
    assert (table.loc[listed["scenario_id"], "outcome"] != "reached").all()
    # and replay re-simulates each of them alone, to the same end
    for sid in listed["scenario_id"]:
        _, replayed, _, _, _ = replay_scenario(out / "results", int(sid))
        assert replayed["outcome"] == table.loc[sid, "outcome"]
        assert replayed["min_clearance_m"] == pytest.approx(table.loc[sid, "min_clearance_m"])
    code, text, err = run_cli(["replay", out / "results", "--scenario", str(sid)], capsys)
    assert code == 0 and f"replay:   {table.loc[sid, 'outcome']}" in text
    assert "failures" in (out / "failures.md").read_text()


@pytest.mark.parametrize("args", [["--budget", "0"], ["--property", "wet"]])
def test_falsify_refuses_bad_options(tmp_path, capsys, args):
    c = tiny_campaign(tmp_path / "in")
    code, _, err = run_cli(["falsify", c, "--out", tmp_path / "f", *args], capsys)
    assert code == 2 and err.count("\n") == 1 and not (tmp_path / "f").exists()


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """The designed tiny bay with one heading wrong enough to collide in a few runs in a
    hundred, and a plain campaign of 2048 scenarios of it (run once for both methods)."""
    root = tmp_path_factory.mktemp("rare")
    campaign = one_heading_wrong(root / "m")
    plain = root / "plain"
    args = ["run", campaign, "--out", plain, "--scenarios", "2048", "--chunk-size", "1024"]
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in [*args, "--quiet"]])
    assert e.value.code == 0
    return campaign, plain


@pytest.mark.xdist_group("rare-plain")  # both on one worker, so the plain run is shared
@pytest.mark.parametrize(
    "method, budget, title",
    [("is", 1024, "Importance-sampling estimate"), ("splitting", 256, "Splitting estimate")],
)
def test_the_estimate_agrees_with_a_plain_campaign(
    plain_run, tmp_path, capsys, method, budget, title
):
    """The estimate (importance sampling from 1024 scenarios; splitting from 256 first
    runs) and its interval against the plain campaign of the same mission (measured:
    plain 7.6 % [6.5, 8.9], importance sampling 7.2 % [6.0, 8.4])."""
    campaign, shared = plain_run
    plain = tmp_path / "plain"
    shutil.copytree(shared, plain)  # the estimate writes into the folder
    code, out, err = run_cli(
        ["estimate", campaign, "--out", plain, "--method", method, "--budget", str(budget)]
        + ["--property", "collision"],
        capsys,
    )
    assert code == 0, err
    r = json.loads((plain / "estimate.json").read_text())
    p = r["plain"]
    assert p["n"] == 2048 and p["failures"] > 50 and r["property"] == "collision"
    assert r["lower"] <= p["rate"] <= r["upper"], (r["estimate"], r["lower"], r["upper"], p)
    if method == "is":
        assert r["simulated"] == 1024 and r["adaptation_scenarios"] < 1024
    else:  # the copies cost more than the first runs, and are counted
        assert len(r["replicates"]) == 8 and r["simulated"] > 256 and r["boat_steps"] > 0
        assert "level" in err
    assert title in out
    # the folder's report shows it beside the plain figure
    assert run_cli(["report", plain], capsys)[0] == 0
    assert title in (plain / "report" / "index.html").read_text()


def _explicit_run(tmp_path, capsys, rows: pd.DataFrame, name: str):
    """A plain `sailverify run` of these explicit scenarios of the tiny campaign (every
    track kept): its scenarios and tracks tables, indexed by id."""
    from verify.engine.campaign import rewrite_campaign

    folder = tmp_path / name
    folder.mkdir()
    rows.to_parquet(folder / "scenarios.parquet", index=False)
    source = tiny_campaign(tmp_path / f"{name}-source", [("chunk_size = 100", 'tracks = "all"')])
    mission = str(source.parent / "mission.toml")
    rewrite_campaign(source, folder / "campaign.toml", mission, "scenarios.parquet")
    code, _, err = run_cli(
        ["run", folder / "campaign.toml", "--out", folder / "r", "--quiet"], capsys
    )
    assert code == 0, err
    table = pd.read_parquet(folder / "r" / "scenarios").set_index("scenario_id")
    return folder / "r", table, pd.read_parquet(folder / "r" / "tracks")


def test_a_spliced_scenario_has_its_sources_noise_from_each_splice_on(tmp_path, capsys):
    """Falsification's branches: a scenario whose noise is spliced to another id from 0 s
    is that scenario again, to the last digit; one spliced to its own id from T on
    follows it exactly up to T, then goes its own way; `replay` of it ends as its run."""
    from verify.engine.campaign import SPLICE_ID, SPLICE_S
    from verify.engine.runner import replay_scenario

    campaign = load_campaign(tiny_campaign(tmp_path / "in"))
    cols = pd.DataFrame(sample_columns(campaign, np.arange(3)))
    a = cols.iloc[[2]]
    rows = pd.concat([a, a, a], ignore_index=True)
    rows["scenario_id"] = [2, 50, 51]
    rows[f"{SPLICE_S}1"], rows[f"{SPLICE_ID}1"] = [0.0, 0.0, 0.0], [-1, 2, 2]
    rows[f"{SPLICE_S}2"], rows[f"{SPLICE_ID}2"] = [0.0, 0.0, 300.0], [-1, -1, 51]
    folder, table, tracks = _explicit_run(tmp_path, capsys, rows, "spliced")
    results = [c for c in table.columns if not c.startswith(("noise_splice", "time_in"))]
    pd.testing.assert_series_equal(table.loc[2, results], table.loc[50, results], check_names=False)
    track = {i: t.set_index("t_s")[["x_m", "y_m"]] for i, t in tracks.groupby("scenario_id")}
    before = track[2].index <= 300.0
    pd.testing.assert_frame_equal(track[51][before], track[2][before])
    after = track[51].index.intersection(track[2].index[~before])
    assert (track[51].loc[after] != track[2].loc[after]).any().any()
    _, replayed, _, _, _ = replay_scenario(folder, 51)
    assert replayed["min_clearance_m"] == pytest.approx(table.loc[51, "min_clearance_m"])
    assert replayed["end_time_s"] == pytest.approx(table.loc[51, "end_time_s"])


@pytest.mark.parametrize(
    "splice, field",
    [
        ({"noise_splice_s_1": [15.0], "noise_splice_id_1": [3]}, "noise_splice_s_1"),
        ({"noise_splice_s_1": [20.0]}, "noise_splice_id_1"),
    ],
)
def test_a_splice_off_the_noise_blocks_or_without_its_id_is_refused(
    tmp_path, capsys, splice, field
):
    from verify.engine.campaign import rewrite_campaign

    campaign = load_campaign(tiny_campaign(tmp_path / "in"))
    rows = pd.DataFrame(sample_columns(campaign, np.arange(1))).assign(**splice)
    rows.to_parquet(tmp_path / "in" / "scenarios.parquet", index=False)
    c = tmp_path / "in" / "explicit.toml"
    rewrite_campaign(tmp_path / "in" / "campaign.toml", c, "mission.toml", "scenarios.parquet")
    code, _, err = run_cli(["run", c, "--out", tmp_path / "r", "--quiet"], capsys)
    assert code == 2 and err.count("\n") == 1 and field in err, err
    assert not (tmp_path / "r").exists()


def test_a_branch_continued_from_its_parents_state_is_its_scenario_run_from_the_start(
    tmp_path,
):
    """Falsification's branches continue from their parent's saved state: the row of a
    branch so continued is, to the last digit, the row of its explicit scenario (noise
    spliced at the branch's time) run from the start by the campaign's own engine, for
    what it simulated after the branch only; continued from one block too late (the
    seeded mistake) it is not; stopped early, it ends in a timeout there."""
    from verify.engine.runner import ChunkEngine
    from verify.rare.branches import Resume
    from verify.rare.falsify import Search, splice_columns

    campaign = load_campaign(tiny_campaign(tmp_path / "in"))
    search = Search(campaign, 8, 5000)
    rng = np.random.default_rng(3)
    u = rng.random((8, search.space.size))
    ids = search.fresh_ids(8)
    table, _, blocks, _ = search.scored(u, ids, "any")
    lane = int(np.argmax(table["end_time_s"].to_numpy()))  # the longest run
    at = int(table["end_time_s"].iloc[lane] // 10.0) // 2  # a block half way through it
    assert at >= 3
    chain = ((0.0, int(ids[lane])), (at * 10.0, 9999))
    splices = splice_columns([chain], [9999], 2)
    state = blocks.state(lane, at - 1)

    def continued(block, stop=None):
        t, _, _, cost = search.scored(
            u[[lane]], [9999], "any", splices, [Resume(state, block, stop)]
        )
        return t.iloc[0], cost[0] * search.unit

    cols = {**search.space.columns(u[[lane]], [9999]), **splices}
    whole, _, info = ChunkEngine(campaign, search.cm, 8).run(np.arange(1), cols=cols)
    whole = whole.to_pandas().iloc[0]
    same = [c for c in whole.index if not c.startswith("noise_splice")]
    row, steps = continued(at)
    pd.testing.assert_series_equal(row[same], whole[same], check_names=False)
    assert steps == pytest.approx(info["boat_steps"] - at * campaign.block_steps)
    late, _ = continued(at + 1)
    assert (late[same] != whole[same]).any()
    assert whole["end_time_s"] > (at + 2) * 10.0  # half way plus 20 s: still sailing
    stopped, _ = continued(at, stop=at + 2)
    assert stopped["outcome"] == "timeout" and stopped["end_time_s"] == (at + 2) * 10.0
