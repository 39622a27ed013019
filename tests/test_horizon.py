"""A fair horizon: horizon_s = "auto" gives each scenario a multiple of its ideal time,
run warns and gate refuses to judge arrival when the horizon is too short for some."""

import numpy as np
import pytest

from tests.campaign_files import tiny_campaign
from tests.clirun import run_cli
from verify.engine.campaign import load_campaign
from verify.engine.results import read_scenarios
from verify.engine.runner import run_campaign
from verify.errors import InputError

AUTO = 'horizon_s = "auto"\nhorizon_factor = 2.0\nhorizon_max_s = 900.0'


def test_each_scenario_gets_its_multiple_of_the_ideal_time_capped(tmp_path):
    c = tiny_campaign(tmp_path / "c", [("horizon_s = 900.0", AUTO)])
    out = tmp_path / "out"
    run_campaign(load_campaign(c, scenarios=32, chunk_size=32), out, quiet=True)
    t = read_scenarios(out)
    expected = np.minimum(2.0 * t["ideal_time_s"], 900.0)
    # whole steps of 0.1 s, rounded up
    assert np.all(t["horizon_s"] >= expected - 1e-6)
    assert np.all(t["horizon_s"] <= expected + 0.1 + 1e-6)
    assert t["horizon_s"].nunique() > 1  # not one horizon for all
    late = t["outcome"] == "timeout"
    assert late.any()
    # a timeout ends exactly at the scenario's own horizon, nothing ends after it
    assert np.allclose(t.loc[late, "end_time_s"], t.loc[late, "horizon_s"])
    assert np.all(t["end_time_s"] <= t["horizon_s"] + 1e-6)


@pytest.mark.parametrize(
    "text, field",
    [
        ('horizon_s = "auto"\nhorizon_factor = 1.2', "horizon_factor"),
        ('horizon_s = "soon"', "horizon_s"),
        ("horizon_s = 900.0\nhorizon_factor = 2.0", "horizon_factor"),
        ('horizon_s = "auto"\nhorizon_max_s = -1.0', "horizon_max_s"),
    ],
)
def test_bad_horizons_are_refused_with_their_field(tmp_path, text, field):
    c = tiny_campaign(tmp_path / "c", [("horizon_s = 900.0", text)])
    with pytest.raises(InputError) as e:
        load_campaign(c)
    assert e.value.field == f"campaign.{field}"


def test_gate_refuses_to_judge_arrival_when_the_horizon_is_too_short(tmp_path, capsys):
    c = tiny_campaign(tmp_path / "c", [("horizon_s = 900.0", "horizon_s = 200.0")])
    out = tmp_path / "out"
    logged = []
    run_campaign(load_campaign(c, scenarios=16, chunk_size=16), out, quiet=True, log=logged.append)
    assert any("shorter than 1.5 x the ideal time" in line for line in logged)
    code, _, err = run_cli(["gate", out], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "arrival cannot be judged" in err
    assert "horizon_s" in err
