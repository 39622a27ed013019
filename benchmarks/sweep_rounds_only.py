"""The design's heading rounds on the audit's deterministic sweep, alone, on a mission
with chosen sites open to change (how the Brest mission's lists of D84, D103 and D113
were found on 2026-12-24, docs/design.md "Lists judged with their guards").

    .venv/bin/python benchmarks/sweep_rounds_only.py CAMPAIGN SITE,SITE,... [--minutes M]

Prints each round, the lists changed and the sweep runs that still fail. The lists are
judged with their shore guards, as `sailverify repair` judges them; nothing is written.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from verify.analysis.audit import head_to_wind, sweep_scenarios, sweep_speeds
from verify.design.command import plan_of
from verify.design.evaluate import Judge
from verify.design.search import Sailor
from verify.design.sweep_rounds import SweepRounds
from verify.engine.campaign import load_campaign
from verify.missions.mission import compile_mission


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign")
    ap.add_argument("sites", help="names of the sites open to change, comma-separated")
    ap.add_argument("--minutes", type=float, default=60.0)
    a = ap.parse_args()
    campaign = load_campaign(a.campaign)
    m = campaign.mission
    cm = compile_mission(m)
    sailor = Sailor(cm)
    names = [s.name for s in m.sites]
    plan = plan_of(sailor, m)
    plan.fixed = ~np.isin(names, a.sites.split(","))
    sweep, cols = sweep_scenarios(cm, speeds=sweep_speeds(campaign)[0])
    judge = Judge(cm, sweep, cols)
    rows = np.nonzero(
        ~head_to_wind(cols["start_heading_deg"], cols["wind_from_deg"], sailor.no_go_deg)
    )[0]
    judge.focus(rows, np.ones(len(rows)))
    rounds = SweepRounds(judge, log=lambda s: print(s, flush=True), sailor=sailor)
    t0 = time.monotonic()
    new = rounds.run(plan, t0 + 60.0 * a.minutes)
    for i in np.nonzero(new.choice != plan.choice)[0]:
        print(f"changed {names[i]}: {plan.lists()[i]} -> {new.lists()[i]}")
    _, res = rounds.results(new)
    for b in np.nonzero(res["outcome"] != "reached")[0]:
        k = rows[b]
        print(
            f"fails: wind from {cols['wind_from_deg'][k]:g} at {cols['wind_speed_mps'][k]:g} m/s,"
            f" start heading {cols['start_heading_deg'][k]:g}: {res['outcome'][b]}"
        )
    print(f"{time.monotonic() - t0:.0f} s")


if __name__ == "__main__":
    main()
