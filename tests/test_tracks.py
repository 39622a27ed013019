"""Which tracks a campaign keeps (`[campaign] tracks`), and the aggregates counted before
they are cut: the same whatever the chunks, the same for every choice, equal to a count
from the full tracks, resumable, and replay still works for a scenario whose track was
not kept."""

from __future__ import annotations

import signal

import numpy as np
import pandas as pd
import pytest
from campaign_files import start_run, tiny_campaign
from clirun import run_cli

from verify.engine.aggregates import read_aggregates, switches_by_site
from verify.engine.campaign import TRACK_SAMPLE, load_campaign, tracked
from verify.engine.results import read_manifest, read_scenarios, read_tracks
from verify.engine.runner import replay_scenario, run_campaign

# 260 scenarios (> 256: a stride of 2 for the "failures" sample); westerly winds so that
# many arrive within the short horizon
N = 260
EDITS = [
    ("horizon_s = 900.0", "horizon_s = 450.0"),
    ("from_deg = [0.0, 360.0]", "from_deg = [230.0, 310.0]"),
]


def _campaign(tmp_path, choice):
    extra = "" if choice is None else f'\ntracks = "{choice}"'
    edits = [*EDITS, ("record_every_s = 10.0", "record_every_s = 10.0" + extra)]
    return tiny_campaign(tmp_path / f"c-{choice}", edits)


def _run(c, out, chunk):
    run_campaign(load_campaign(c, scenarios=N, chunk_size=chunk), out, quiet=True)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("tracks")
    out = {}
    for choice in ("failures", "all", "none"):
        c = _campaign(root, choice)
        out[choice] = (c, _run(c, root / f"{choice}-100", 100))
    out["failures-64"] = (out["failures"][0], _run(out["failures"][0], root / "f-64", 64))
    return out


def _agg(folder):
    return read_aggregates(folder, read_manifest(folder))


def test_default_is_failures(tmp_path):
    assert load_campaign(_campaign(tmp_path, None)).tracks == "failures"
    c = tiny_campaign(
        tmp_path / "bad", [("record_every_s = 10.0", 'record_every_s = 10.0\ntracks = "some"')]
    )
    from verify.errors import InputError

    with pytest.raises(InputError, match="campaign.tracks: must be one of"):
        load_campaign(c)


def test_failures_keeps_every_failure_and_a_fixed_sample(runs):
    _, folder = runs["failures"]
    df = read_scenarios(folder)
    kept = set(read_tracks(folder)["scenario_id"].unique())
    failed = set(df.loc[df["outcome"] != "reached", "scenario_id"])
    stride = -(-N // TRACK_SAMPLE)
    sample = set(range(0, N, stride))
    assert 0 < len(failed) < N and stride == 2
    assert kept == failed | sample
    assert len(sample) <= TRACK_SAMPLE
    # "none" keeps nothing, "all" everything
    assert read_tracks(runs["none"][1]).empty
    assert set(read_tracks(runs["all"][1])["scenario_id"].unique()) == set(range(N))


def test_same_table_tracks_and_aggregates_whatever_the_chunks(runs):
    a, b = runs["failures"][1], runs["failures-64"][1]
    pd.testing.assert_frame_equal(read_scenarios(a), read_scenarios(b))
    key = ["scenario_id", "t_s"]
    ta = read_tracks(a).sort_values(key, ignore_index=True)
    tb = read_tracks(b).sort_values(key, ignore_index=True)
    pd.testing.assert_frame_equal(ta, tb)
    ga, gb = _agg(a), _agg(b)
    for k in ("coverage", "coverage_failed", "switches"):
        np.testing.assert_allclose(ga[k], gb[k], rtol=0, atol=1e-9)


def test_aggregates_equal_a_count_from_every_track(runs):
    """Independent recount from the "all" folder's full tracks."""
    folder = runs["all"][1]
    agg = _agg(folder)
    tracks = read_tracks(folder)
    df = read_scenarios(folder)
    xe, ye = agg["edges"]
    w, s, e, n = load_campaign(runs["all"][0]).mission.area.bounds
    assert xe[0] < w and xe[-1] > e and ye[0] < s and ye[-1] > n
    h, _, _ = np.histogram2d(tracks["y_m"], tracks["x_m"], bins=[ye, xe])
    np.testing.assert_allclose(agg["coverage"], 10.0 * h)  # one sample = 10 s
    failed = tracks["scenario_id"].isin(df.loc[df["outcome"] != "reached", "scenario_id"])
    hf, _, _ = np.histogram2d(tracks["y_m"][failed], tracks["x_m"][failed], bins=[ye, xe])
    np.testing.assert_allclose(agg["coverage_failed"], 10.0 * hf)
    # boat-time in all: every recorded sample of every scenario
    assert agg["coverage"].sum() == pytest.approx(10.0 * len(tracks))
    sw = switches_by_site(
        tracks["scenario_id"], tracks["t_s"], tracks["site"], tracks["heading_idx"], 3
    )
    np.testing.assert_array_equal(agg["switches"], sw)
    assert sw.sum() > 0  # the check can fail: switches happen in this campaign
    # the timeouts' last-stretch sites: as the attribution from the tracks finds them
    from verify.analysis.stats import attribute

    timeouts = df["outcome"] == "timeout"
    assert timeouts.sum() > 5 and agg["last_stretch_s"] == 600.0
    by_tracks = attribute(df, tracks, 450.0, 600.0)
    by_aggregates = attribute(df, pd.DataFrame(), 450.0, 600.0, last=agg["last_stretch"])
    np.testing.assert_array_equal(by_aggregates, by_tracks)
    assert set(agg["last_stretch"]) <= set(df.loc[timeouts, "scenario_id"])
    # and the other choices count the same
    for choice in ("failures", "none"):
        other = _agg(runs[choice][1])
        for k in ("coverage", "coverage_failed", "switches"):
            np.testing.assert_array_equal(other[k], agg[k])


def test_report_and_site_table_are_the_same_for_every_choice(runs, capsys):
    sites = {}
    for choice in ("failures", "all", "none"):
        folder = runs[choice][1]
        code, out, err = run_cli(["report", folder], capsys)
        assert code == 0, err
        assert (folder / "report" / "coverage.png").stat().st_size > 10_000
        sites[choice] = pd.read_parquet(folder / "sites.parquet")
    # the same, attribution of timeouts included (their last stretch is an aggregate)
    assert sites["all"]["timeouts"].sum() > 0
    pd.testing.assert_frame_equal(sites["failures"], sites["all"])
    pd.testing.assert_frame_equal(sites["none"], sites["all"])


def test_replay_works_for_a_scenario_whose_track_was_not_kept(runs):
    _, folder = runs["none"]
    df = read_scenarios(folder)
    sid = int(df.loc[df["outcome"] == "reached", "scenario_id"].iloc[0])
    row, replayed, trace, _, _ = replay_scenario(folder, sid)
    assert row["outcome"] == replayed["outcome"] == "reached" and len(trace) > 10
    kept = tracked("failures", df["scenario_id"], df["outcome"] != "reached", N)
    assert not kept.all()  # some scenarios really have no track under "failures"


def test_killed_failures_run_resumes_to_the_same_folder(runs, tmp_path):
    c, whole = runs["failures"]
    out = tmp_path / "killed"
    proc = start_run(c, out, N, 100, wait_for_part=0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    code = run_campaign(load_campaign(c, scenarios=N, chunk_size=100), out, resume=True, quiet=True)
    assert code["status"] == "complete"
    pd.testing.assert_frame_equal(read_scenarios(out), read_scenarios(whole))
    key = ["scenario_id", "t_s"]
    pd.testing.assert_frame_equal(
        read_tracks(out).sort_values(key, ignore_index=True),
        read_tracks(whole).sort_values(key, ignore_index=True),
    )
    for k in ("coverage", "coverage_failed", "switches"):
        np.testing.assert_array_equal(_agg(out)[k], _agg(whole)[k])
