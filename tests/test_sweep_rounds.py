"""The design's heading rounds on the audit's deterministic sweep: they mend a seeded
defect, and what they say of the final plan is what a fresh run of it gives (the
results they merge, site change by site change, are the engine's)."""

import time

import numpy as np
import pytest

from tests.campaign_files import one_heading_wrong
from verify.analysis.audit import head_to_wind, sweep_scenarios
from verify.design.evaluate import Judge
from verify.design.search import Sailor, new_plan
from verify.design.sweep_rounds import SweepRounds, where_failures_stay
from verify.engine.campaign import load_campaign
from verify.missions.mission import compile_mission


def _defect_on_a_coarse_sweep(folder):
    """(site names, plan, judge, sailor): the tiny bay with D22 steering 120 deg instead of
    40, judged on a coarse sweep of one wind speed."""
    campaign = load_campaign(one_heading_wrong(folder / "m"))
    m = campaign.mission
    cm = compile_mission(m)
    sailor = Sailor(cm)
    points = np.array([s.point for s in m.sites], float)
    plan = new_plan(sailor, points, [list(s.headings_deg) for s in m.sites])
    sweep, cols = sweep_scenarios(cm, wind_step_deg=20.0, speeds=(0.3,))
    judge = Judge(cm, sweep, cols)
    rows = np.nonzero(
        ~head_to_wind(cols["start_heading_deg"], cols["wind_from_deg"], sailor.no_go_deg)
    )[0]
    judge.focus(rows, np.ones(len(rows)))
    return [s.name for s in m.sites], plan, judge, sailor


def test_repair_opens_the_site_where_the_sweeps_failures_stay(tmp_path):
    # repair keeps the sites its noisy pilot found no failure in, except where the sweep's
    # failed runs spend the longest: there the seeded defect, and few others
    names, plan, judge, sailor = _defect_on_a_coarse_sweep(tmp_path)
    _, res = SweepRounds(judge, sailor=sailor).results(plan)
    failed = res["outcome"] != "reached"
    stay = where_failures_stay(plan.points, res)
    assert failed.sum() >= 3 and stay[names.index("D22")]
    assert stay.sum() <= min(2 * failed.sum(), len(names) // 4)
    arrived = {**res, "outcome": np.full(len(failed), "reached")}
    assert not where_failures_stay(plan.points, arrived).any()


# the check in one part (every arrival of the tiny bay among the first runs) and in two
# (one arrival first, the rest after it, or dropped with the change); and with moves of
# two sites' lists at once only (no single moves; D22 and D9, the sites open to change
# that the colliding boats spend the longest in)
@pytest.mark.parametrize("precheck, pairs", [(64, False), (1, False), (64, True)])
def test_the_sweep_rounds_mend_a_seeded_defect_and_report_what_the_engine_gives(
    tmp_path, monkeypatch, precheck, pairs
):
    monkeypatch.setattr("verify.design.sweep_rounds.PRECHECK_RUNS", precheck)
    if pairs:
        monkeypatch.setattr(SweepRounds, "_single_moves", lambda *a: [])
    names, plan, judge, sailor = _defect_on_a_coarse_sweep(tmp_path)
    # a test-sized search: the site with the defect open to change
    plan.fixed = ~np.isin(names, ["D22", "D9"] if pairs else ["D22"])
    lines = []
    rounds = SweepRounds(judge, log=lines.append, sailor=sailor)
    new = rounds.run(plan, time.monotonic() + 900.0)

    first, last = rounds.rounds[0]["reached"], rounds.rounds[-1]["reached"]
    assert last > first, lines
    assert any("pairs of sites" in s for s in lines) == pairs
    d22 = names.index("D22")
    assert new.lists()[d22][0] != 120.0  # the wrong heading no longer comes first
    assert np.array_equal(new.choice[plan.fixed], plan.choice[plan.fixed])  # left alone
    # independent of the merged results: the final plan run afresh on every sweep run
    _, fresh = rounds._run(new, [(new.choice, np.arange(judge.n))])
    assert int(np.sum(fresh["outcome"] == "reached")) == last
    assert any("deterministic runs reach the target" in s for s in lines)
    # the noisy rounds' check: the defect put back is worse on the sweep, and the counts
    # it gives, from the runs through the changed sites only, are those of the plan as it
    # came (its first round)
    ok, counts = rounds.keeps(new, plan)
    assert not ok
    assert counts.startswith(f"sweep {last} -> {first} of {judge.n} reach"), counts
    assert rounds.keeps(new, new)[0] and rounds.has_base(new)


def test_a_sweep_round_past_its_deadline_keeps_nothing(tmp_path):
    """A round's length is known only once it has run (one on a Kiel design took 5.4
    times what it was reckoned at, and the design ended 2 minutes late): past its
    deadline after the screen, it keeps no change and says why. The same round with
    time for it mends the seeded defect (the test above)."""
    names, plan, judge, sailor = _defect_on_a_coarse_sweep(tmp_path)
    plan.fixed = ~np.isin(names, ["D22"])
    rounds = SweepRounds(judge, sailor=sailor)
    cost, res = rounds.results(plan)
    new, new_cost, _, note = rounds._round(plan, cost, res, {}, deadline=time.monotonic())
    assert "deadline" in note and "none kept" in note, note
    assert np.array_equal(new.choice, plan.choice) and np.array_equal(new_cost, cost)
