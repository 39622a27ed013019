"""`sailverify compare`: paired exact tests on two controllers flown through the same
scenarios, checked against p-values computed here from the binomial and hypergeometric
laws; pairing refused where the scenarios are not the same."""

import json
import math

import numpy as np
import pandas as pd
import pytest
from campaign_files import tiny_campaign
from clirun import run_cli

from verify.analysis.compare import fisher, mcnemar


def _mcnemar_p(b, c):
    """Two-sided exact McNemar: twice the smaller binomial tail of Binomial(b + c, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2**n
    return min(1.0, 2 * tail)


def _fisher_p(table):
    """Two-sided Fisher exact: the hypergeometric probabilities at most the observed."""
    (a, b), (c, d) = table
    r1, c1, n = a + b, a + c, a + b + c + d

    def pmf(x):
        return math.comb(c1, x) * math.comb(n - c1, r1 - x) / math.comb(n, r1)

    lo, hi = max(0, r1 + c1 - n), min(r1, c1)
    observed = pmf(a)
    return min(1.0, sum(pmf(x) for x in range(lo, hi + 1) if pmf(x) <= observed * (1 + 1e-7)))


def _pairs(both, only_a, only_b, neither):
    a = [True] * both + [True] * only_a + [False] * only_b + [False] * neither
    b = [True] * both + [False] * only_a + [True] * only_b + [False] * neither
    return np.array(a), np.array(b)


@pytest.mark.parametrize(
    "table", [(10, 0, 0, 5), (40, 3, 12, 45), (0, 7, 1, 2), (100, 25, 25, 0), (5, 0, 9, 1)]
)
def test_paired_p_values_are_mcnemars_exact_test(table):
    r = mcnemar(*_pairs(*table))
    assert (r["both"], r["only_a"], r["only_b"], r["neither"]) == table
    assert r["p_value"] == pytest.approx(_mcnemar_p(table[1], table[2]), rel=1e-9)
    n = sum(table)
    assert r["difference"] == pytest.approx((table[2] - table[1]) / n)
    # the interval holds the difference and stays a real interval when one side is 0
    assert -1 <= r["difference_lower"] <= r["difference"] <= r["difference_upper"] <= 1
    assert r["difference_upper"] - r["difference_lower"] > 0


@pytest.mark.parametrize("table", [((12, 8), (3, 17)), ((0, 10), (5, 5)), ((30, 2), (28, 4))])
def test_unpaired_p_values_are_fishers_exact_test(table):
    (ka, fa), (kb, fb) = table
    a = np.array([True] * ka + [False] * fa)
    b = np.array([True] * kb + [False] * fb)
    r = fisher(a, b)
    assert r["p_value"] == pytest.approx(_fisher_p(table), rel=1e-9)
    assert r["difference_lower"] <= r["difference"] <= r["difference_upper"]


def test_two_controllers_through_the_same_scenarios(tmp_path, capsys):
    """The Voronoi controller and the line follower on the tiny campaign, same seed: the
    comparison pairs the scenarios, and its figures are those of the two tables."""
    vane = "outage_mean_s = 5.0\n\n[vane]\nstuck_rate_per_h = 2.0"
    voronoi = tiny_campaign(tmp_path / "v", [("outage_mean_s = 5.0", vane)])
    line = tiny_campaign(
        tmp_path / "l",
        [("outage_mean_s = 5.0", vane + '\n\n[controller]\nkind = "line_following"')],
    )
    mission = tmp_path / "l" / "mission.toml"
    mission.write_text(mission.read_text() + '\n[line_following]\nwaypoints = "route"\n')
    for c, out in ((voronoi, "A"), (line, "B")):
        code, _, err = run_cli(["run", c, "--out", tmp_path / out, "--scenarios", "64"], capsys)
        assert code == 0, err
    code, out, err = run_cli(
        ["compare", tmp_path / "A", tmp_path / "B", "--out", tmp_path / "c"], capsys
    )
    assert code == 0, err
    r = json.loads((tmp_path / "c" / "compare.json").read_text())
    a = pd.read_parquet(tmp_path / "A" / "scenarios").sort_values("scenario_id")
    b = pd.read_parquet(tmp_path / "B" / "scenarios").sort_values("scenario_id")
    assert r["paired"] and "line_following" in r["b"]["label"]
    assert a["wind_from_deg"].tolist() == b["wind_from_deg"].tolist()  # the same scenarios
    ra, rb = (a["outcome"] == "reached").to_numpy(), (b["outcome"] == "reached").to_numpy()
    arrival = r["overall"]["arrival"]
    assert (arrival["only_a"], arrival["only_b"]) == (int(np.sum(ra & ~rb)), int(np.sum(~ra & rb)))
    assert arrival["p_value"] == pytest.approx(_mcnemar_p(arrival["only_a"], arrival["only_b"]))
    by = {g["by"] for g in r["groups"]}
    assert by == {"sector", "vane"}  # the vane's stuck faults are a grouping
    assert sum(g["arrival"]["n"] for g in r["groups"] if g["by"] == "sector") == 64
    assert "McNemar" in (tmp_path / "c" / "summary.md").read_text() and "| arrival |" in out
    assert (tmp_path / "c" / "rose.png").stat().st_size > 0

    # another seed: not pairs; refused in one line unless --unpaired
    code, _, err = run_cli(
        ["run", voronoi, "--out", tmp_path / "S", "--scenarios", "64", "--seed", "8"], capsys
    )
    code, out, err = run_cli(["compare", tmp_path / "A", tmp_path / "S"], capsys)
    assert code == 2 and err.count("\n") == 1 and "different seeds" in err and "--unpaired" in err
    assert not (tmp_path / "S" / "compare").exists()
    code, out, err = run_cli(["compare", tmp_path / "A", tmp_path / "S", "--unpaired"], capsys)
    assert code == 0 and "unpaired" in out
