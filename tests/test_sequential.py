"""Stopping a campaign when its verdict is decided: the anytime-valid bounds keep their
error rate under optional stopping (by simulation), and `run --until-decided` stops
after the deciding chunk with the same scenarios a fixed run has."""

import json

import numpy as np
import pandas as pd
import pytest
from campaign_files import tiny_campaign
from clirun import run_cli

from verify.analysis.stats import clopper_pearson
from verify.rare.sequential import confidence_sequence, fixed_size_needed, verdicts

STREAMS, LOOK, LOOKS = 2000, 64, 64  # 2000 streams, a look every 64 trials, up to 4096


def _wrong_verdicts(bounds, p, alpha):
    """Fraction of Bernoulli(p) streams in which some look puts p outside the bounds
    (with p on the threshold, any decision is a wrong one)."""
    rng = np.random.default_rng(11)
    k = np.cumsum(rng.random((STREAMS, LOOK * LOOKS)) < p, axis=1)[:, LOOK - 1 :: LOOK]
    n = np.arange(1, LOOKS + 1) * LOOK
    lo, hi = bounds(k, n[None, :], alpha)
    return float(np.mean(np.any((lo >= p) | (hi < p), axis=1)))


@pytest.mark.parametrize("p", [0.95, 0.01])
def test_sequential_bounds_keep_their_error_rate_when_looked_at_after_every_chunk(p):
    """2000 streams at a rate right on the gate's threshold (95 % arrival, 1 % collision),
    a look every 64 scenarios up to 4096: the anytime-valid bounds decide wrongly in at
    most 5 % of the streams (plus 3 standard errors of the simulation); fixed-size
    Clopper-Pearson bounds, looked at as often, do worse than 5 %."""
    alpha = 0.05
    sim_error = 3 * np.sqrt(alpha * (1 - alpha) / STREAMS)
    wrong = _wrong_verdicts(confidence_sequence, p, alpha)
    assert wrong <= alpha + sim_error, wrong

    def naive(k, n, a):
        return clopper_pearson(k, n, 1 - a)

    assert _wrong_verdicts(naive, p, alpha) > alpha  # why the anytime bounds are needed


def test_bounds_narrow_and_contain_the_rate():
    lo, hi = confidence_sequence([0, 50, 500, 5000], [100, 1000, 10000, 100000], 0.05)
    assert np.all(np.diff(hi - lo) < 0)  # narrower as the campaign grows
    assert lo[0] == 0.0 and 0.0 < hi[0] < 0.1
    assert np.all((lo[1:] < 0.05) & (hi[1:] > 0.05))
    # wider than the fixed-size bounds: the price of looking as often as one likes
    cp_lo, cp_hi = clopper_pearson(500, 10000, 0.95)
    assert lo[2] < cp_lo and hi[2] > cp_hi


def test_verdicts_and_the_fixed_size_that_would_have_decided():
    thresholds = {"min_success": 0.95, "max_collision": 0.01}
    v = verdicts({"reached": 990, "collision": 0}, 1000, thresholds, 0.05)
    assert v["success"]["verdict"] == "pass" and v["collision"]["verdict"] == "pass"
    v = verdicts({"reached": 96, "collision": 0}, 100, thresholds, 0.05)
    assert v["success"]["verdict"] is None and v["collision"]["verdict"] is None
    n = fixed_size_needed(0.99, 0.95, 0.95)
    lo, _ = clopper_pearson(round(0.99 * n), n, 0.95)
    lo_before, _ = clopper_pearson(round(0.99 * (n - 1)), n - 1, 0.95)
    assert lo >= 0.95 > lo_before


def test_run_until_decided_stops_after_the_deciding_chunk(tmp_path, capsys):
    c = tiny_campaign(tmp_path, [("chunk_size = 100", "chunk_size = 64")])
    out = tmp_path / "seq"
    code, stdout, err = run_cli(
        ["run", c, "--out", out, "--until-decided", "--max-scenarios", "2000", "--quiet"], capsys
    )
    assert code == 0, err
    m = json.loads((out / "manifest.json").read_text())
    seq = m["sequential"]
    n = seq["scenarios"]
    assert seq["decided"] and n < 2000 and n % 64 == 0 and m["campaign"]["scenarios"] == n
    assert f"decided after {n} of at most 2000 scenarios" in err
    assert "fixed-size campaign would have needed" in err
    # the deciding look is the first decided one: one chunk fewer was not decided
    rows = pd.read_parquet(out / "scenarios").sort_values("scenario_id")
    counts = rows["outcome"].iloc[: n - 64].value_counts().to_dict()
    earlier = verdicts(counts, n - 64, {"min_success": 0.95, "max_collision": 0.01}, 0.05)
    assert any(v["verdict"] is None for v in earlier.values())
    # the same scenarios as a fixed run of that size
    fixed = tmp_path / "fixed"
    assert run_cli(["run", c, "--out", fixed, "--scenarios", str(n), "--quiet"], capsys)[0] == 0
    other = pd.read_parquet(fixed / "scenarios").sort_values("scenario_id")
    assert rows["outcome"].tolist() == other["outcome"].tolist()
    # and its report uses the anytime-valid bounds
    assert run_cli(["report", out], capsys)[0] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcomes"]["reached"]["bounds"] == "anytime-valid"
    lo, hi = confidence_sequence(summary["outcomes"]["reached"]["count"], n, 0.05)
    assert summary["outcomes"]["reached"]["lower"] == pytest.approx(float(lo))


def test_max_scenarios_needs_until_decided(tmp_path, capsys):
    c = tiny_campaign(tmp_path)
    code, _, err = run_cli(["run", c, "--out", tmp_path / "o", "--max-scenarios", "10"], capsys)
    assert code == 2 and "--max-scenarios" in err and not (tmp_path / "o").exists()
