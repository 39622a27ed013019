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
