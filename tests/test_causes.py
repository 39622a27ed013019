"""Every failure has a cause: each one built on purpose, and its label checked; the
report shows them overall and per site."""

import json

import numpy as np
import pytest
from campaign_files import NORTH_SHORE, preset_run
from clirun import run_cli
from test_gate import SEEDED

from verify.engine.causes import classify
from verify.engine.results import read_scenarios

CASES = {
    # exactly head to wind with no way on and no waves: the sail is slack for every sheet
    "in_irons": dict(
        start=(1500, 1000), target=(1500, 2500), headings=(0, 45), wind_from=0, horizon=900.0
    ),
    # the deadlock, with the paper's literal controller: pinned dead downwind
    "pinned": dict(
        start=(1500, 300),
        target=(2900, 2900),
        headings=(70, 10),
        wind_from=90,
        horizon=1200.0,
        preset="paper",
        start_heading=0.0,
    ),
    # two cells that send the boat back and forth (the gate's seeded defect)
    "cycle": SEEDED["back and forth"],
    # a heading straight at the shore
    "shore": dict(
        start=(1000, 2000),
        target=(2500, 500),
        headings=(0, 10),
        wind_from=270,
        horizon=900.0,
        land=NORTH_SHORE,
    ),
    # out of the area, far from the target
    "escaped": dict(
        start=(2000, 500), target=(500, 2500), headings=(90, 100), wind_from=0, horizon=900.0
    ),
    # past the arrival circle: 70 m off its centre with a 30 m radius
    "missed_target": dict(
        start=(500, 1500),
        target=(2000, 1545),
        headings=(90, 95),
        wind_from=0,
        horizon=900.0,
        radius=30.0,
    ),
}


def _run(folder, preset="sailverify", **kw):
    return preset_run(folder, preset, n=2, **kw)


@pytest.mark.parametrize("cause", list(CASES))
def test_each_cause_built_on_purpose_gets_its_label(cause, tmp_path, capsys):
    out = _run(tmp_path, **CASES[cause])
    df = read_scenarios(out)
    assert list(df["cause"]) == [cause] * len(df), df[
        ["outcome", "cause", "irons_max_s", "pinned_max_s", "site_returns", "min_target_distance_m"]
    ].to_string()
    # the report counts it, overall and for the site it is blamed on
    assert run_cli(["report", out], capsys)[0] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["causes"][cause] == len(df)
    assert sum(site[f"cause_{cause}"] for site in summary["sites"]) == len(df)
    assert "Why runs failed" in (out / "report" / "index.html").read_text()


def test_the_rules_in_order():
    outcome = np.array(["reached", "numerical", "timeout", "collision", "escaped", "timeout"])
    got = classify(
        outcome,
        irons_max_s=np.array([0, 0, 400, 0, 0, 0.0]),
        pinned_max_s=np.array([0, 0, 400, 0, 0, 0.0]),
        site_returns=np.array([9, 0, 0, 0, 1, 2]),
        min_target_m=np.array([0, 1, 1, 1, 100, 1000.0]),
        radius_m=50.0,
    )
    # an arrival has no cause; irons before pinned; a collision is the shore even near
    # the target; an escape near the target missed it; a timeout with nothing seen is slow
    assert list(got) == ["", "numerical", "in_irons", "shore", "missed_target", "slow"]
