"""Other heading lists for one site, judged by the design's own judge, each with the shore
guards it would be written with (how D38's list of the Brest mission was chosen on
2026-12-24, docs/design.md "A site cornered by its guards").

    .venv/bin/python benchmarks/try_lists.py CAMPAIGN SITE [LIST ...] [--options N]
        [--seed S] [--scenarios N] (--ids 754,... | --winds 235-305) [--sweep 195-345]

LIST is compass headings joined by '/', e.g. 250/220/330; the site's own list comes
first, and --options N adds the N lists the design's search offers for the winds of the
scenarios chosen (`Sailor.options_for`). For each list it prints its guards, the winds
and the largest share of the site's water it leaves cornered (`verify.design.guard.
cornered`), the outcomes of the campaign's scenarios chosen (ids of the campaign drawn
with seed S: those ids, or those of its first N whose wind comes from the range) and,
with --sweep, of the audit's deterministic sweep runs in that range of wind directions
(the head-to-wind starts left out, as the audit excuses them). Nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from verify.analysis.audit import (
    head_to_wind,
    no_go_deg,
    sweep_scenarios,
    sweep_speeds,
    wind_ranges,
)
from verify.design.command import plan_of
from verify.design.evaluate import Judge
from verify.design.search import Sailor
from verify.engine.campaign import load_campaign, sample_columns
from verify.missions.mission import compile_mission


def _in_range(w, spec: str) -> np.ndarray:
    lo, hi = map(float, spec.split("-"))
    return (w >= lo) & (w <= hi)


def _outcomes(judge, plan, i, rows, what: str, cols) -> None:
    tables, lanes = [], []
    for k in range(len(plan.options[i])):
        choice = plan.choice.copy()
        choice[i] = k
        tables += [plan.table(choice)] * len(rows)
        lanes += list(rows)
    res = judge.run(tables, np.array(lanes))
    out = res["outcome"].reshape(len(plan.options[i]), len(rows))
    print(f"{what}: {len(rows)} runs")
    for hs, row in zip(plan.options[i], out, strict=True):
        kinds, counts = np.unique(row, return_counts=True)
        failed = [
            f"{cols['wind_from_deg'][r]:.0f} deg {cols['wind_speed_mps'][r]:.2f} m/s: {o}"
            for r, o in zip(rows, row, strict=True)
            if o != "reached"
        ]
        print(f"  {hs}: {dict(zip(kinds.tolist(), counts.tolist(), strict=True))} {failed[:6]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign")
    ap.add_argument("site")
    ap.add_argument("lists", nargs="*", help="compass headings joined by '/'")
    ap.add_argument("--seed", type=int, default=None, help="default: the campaign's")
    ap.add_argument("--scenarios", type=int, default=1024)
    pick = ap.add_mutually_exclusive_group(required=True)
    pick.add_argument("--ids", help="scenario ids, comma-separated")
    pick.add_argument("--winds", help="FROM range, compass deg: LO-HI")
    ap.add_argument("--sweep", help="also the sweep's runs of winds from LO-HI")
    ap.add_argument(
        "--options", type=int, default=0, help="also the N lists the design offers for those winds"
    )
    a = ap.parse_args()
    t0 = time.monotonic()
    campaign = load_campaign(a.campaign)
    if a.seed is not None:
        campaign = dataclasses.replace(campaign, seed=a.seed)
    m = campaign.mission
    cm = compile_mission(m)
    sailor = Sailor(cm)
    names = [s.name for s in m.sites]
    i = names.index(a.site)
    plan = plan_of(sailor, m)
    own = plan.lists()[i]
    cols = sample_columns(campaign, np.arange(a.scenarios))
    if a.ids:
        rows = np.array([int(x) for x in a.ids.split(",")])
    else:
        rows = np.nonzero(_in_range(cols["wind_from_deg"], a.winds))[0]
    tried = [[float(h) for h in spec.split("/")] for spec in a.lists]
    if a.options:
        tried += sailor.options_for(plan.points, i, cols["wind_from_deg"][rows], n=a.options)
    plan.options[i] = [own] + [t for k, t in enumerate(tried) if t not in tried[:k] + [own]]
    plan.choice[i] = 0
    if plan.guards is None:
        print("the mission has no shore guards: the lists are judged without them")
    else:
        margin = float(plan.leaving_margins()[i])
        winds = np.arange(0.0, 360.0, 5.0)
        for hs in plan.options[i]:
            guards = plan.guards.of(i, hs, margin)
            share = plan.guards.guards.cornered_share(i, hs, guards, margin, no_go_deg(cm), winds)
            where = wind_ranges(winds.tolist(), share > 0) if share.any() else "none"
            print(f"{hs}: guards {guards}; cornered {100 * share.max():.1f} % in winds {where}")
    _outcomes(Judge(cm, campaign, cols), plan, i, rows, f"campaign, seed {campaign.seed}", cols)
    if a.sweep:
        sweep, scols = sweep_scenarios(cm, speeds=sweep_speeds(campaign)[0])
        w = scols["wind_from_deg"]
        starts = scols["start_heading_deg"]
        keep = _in_range(w, a.sweep) & ~head_to_wind(starts, w, sailor.no_go_deg)
        _outcomes(Judge(cm, sweep, scols), plan, i, np.nonzero(keep)[0], "sweep", scols)
    print(f"{time.monotonic() - t0:.0f} s")


if __name__ == "__main__":
    main()
