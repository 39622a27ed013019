"""`sailverify design` and `sailverify repair`: plan, search, write, validate.

Seeds: the search trains on scenarios drawn with its own seed (``--seed``, by default
the campaign's seed + 1); the validation runs the campaign exactly as its file says,
with the campaign's seed, which the search never used. So ``sailverify run
DIR/campaign.toml`` reproduces DIR/validation, and the design is judged on scenarios it
was not tuned on. The budget bounds the search; the validation run comes after it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np

from verify.errors import COMMAND_LINE, InputError

TRAINING_SCENARIOS = 96  # scenarios the controller settings are tried on
# the heading rounds train on a stratified sample (FOCUSED_SCENARIOS: the failures, and
# arrivals for the rest) of a pilot run of PILOT_SCENARIOS (`Search.focus_on`)
PILOT_SCENARIOS = 512
FOCUSED_SCENARIOS = 128
# a heading change is kept only when it also helps on as many others of the pilot,
# held out from the choice (`Search._confirmed`)
HOLDOUT_SCENARIOS = 128
MAX_SITES = 150
# the share of the time left after the controller round for the heading rounds on the
# audit's deterministic sweep (the noisy rounds after them had the rest): on Brest the
# noisy rounds of three design runs kept no change (none confirmed on held-out scenarios)
SWEEP_SHARE = 0.8
# training horizons are at most this many ideal times (a fair horizon's own factor when
# lower): a run lasts as long as its slowest boat, and a boat that needs more is late
TRAINING_HORIZON_FACTOR = 3.0
MISSION_FILE, CAMPAIGN_FILE, REPORT_FILE = "mission.toml", "campaign.toml", "design.json"


def _check_inputs(campaign_path, out, budget_minutes, seed, force):
    """Load what design and repair read, refusing bad input before anything is written."""
    from verify.engine.campaign import load_campaign

    if budget_minutes is not None and not budget_minutes > 0:
        raise InputError(COMMAND_LINE, "--budget-minutes", f"must be > 0, got {budget_minutes:g}")
    campaign = load_campaign(campaign_path, allow_no_sites=True)
    if campaign.mission.kind != "voronoi":
        raise InputError(
            campaign_path,
            "controller.kind",
            f"design and repair place Voronoi sites and headings; this campaign flies "
            f"{campaign.mission.kind!r}",
        )
    search_seed = campaign.seed + 1 if seed is None else seed
    if search_seed == campaign.seed:
        raise InputError(
            COMMAND_LINE,
            "--seed",
            f"must differ from the campaign's seed ({campaign.seed}), which is kept for the "
            "validation",
        )
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise InputError(COMMAND_LINE, "--out", f"{out} is not empty (use --force to replace it)")
    return campaign, search_seed, out


def _check_horizon(campaign, cm) -> None:
    """The validation must be judgeable: refuse, before searching, a campaign whose
    horizon is under 1.5 ideal times for some of its scenarios (the gate would)."""
    from verify.engine.campaign import HORIZON_MARGIN, sample_columns
    from verify.engine.ideal import Polar, ideal_times, water_route
    from verify.engine.runner import short_horizons

    cols = sample_columns(campaign, np.arange(campaign.scenarios))
    ideal = ideal_times(
        water_route(cm),
        Polar(cm.mission),
        cols["wind_from_deg"],
        cols["wind_speed_mps"],
        cm.mission.target_radius_m,
    )
    short = short_horizons({"horizon_s": campaign.scenario_horizons(ideal), "ideal_time_s": ideal})
    if short:
        key = "campaign.horizon_max_s" if campaign.horizon_factor else "campaign.horizon_s"
        raise InputError(
            campaign.path,
            key,
            f"shorter than {HORIZON_MARGIN:g} x the ideal time of {short} of "
            f"{campaign.scenarios} scenarios (longest ideal time {np.max(ideal):.0f} s): the "
            'gate could not judge the design; use horizon_s = "auto" with a higher cap',
        )


def _sailor(campaign):
    from verify.design.search import Sailor
    from verify.missions.mission import compile_mission

    m = campaign.mission
    cm = compile_mission(m)
    sailor = Sailor(cm)
    if not math.isfinite(sailor.route_length()):
        raise InputError(
            m.path,
            "target",
            "no water path from the start to the target keeps clear of land inside the area "
            f"(hull margin {m.hull_margin_m:g} m, raster {m.resolution_m:g} m)",
        )
    _check_horizon(campaign, cm)
    return cm, sailor


def _judge(cm, campaign, seed: int, n: int):
    from verify.design.evaluate import Judge
    from verify.engine.campaign import sample_columns

    train = dataclasses.replace(campaign, seed=seed)
    if campaign.horizon_factor is not None:  # every evaluation waits for its slowest boat
        train = dataclasses.replace(
            train, horizon_factor=min(campaign.horizon_factor, TRAINING_HORIZON_FACTOR)
        )
    return Judge(cm, train, sample_columns(train, np.arange(n)))


def _sweep(cm, campaign, sailor, log):
    """Heading rounds on the audit's deterministic sweep at the campaign's wind speeds
    (`verify.design.sweep_rounds`), on the wind directions the campaign draws, without
    the runs that start head to wind (they stay in irons whatever the headings; the audit
    excuses them)."""
    from verify.analysis.audit import head_to_wind, sweep_scenarios, sweep_speeds
    from verify.design.evaluate import Judge
    from verify.design.sweep_rounds import SweepRounds

    sweep, cols = sweep_scenarios(cm, speeds=sweep_speeds(campaign)[0])
    judge = Judge(cm, sweep, cols)
    w = cols["wind_from_deg"]
    rows = np.nonzero(
        ~head_to_wind(cols["start_heading_deg"], w, sailor.no_go_deg) & _drawn(campaign, w)
    )[0]
    if not len(rows):
        return None
    judge.focus(rows, np.ones(len(rows)))
    return SweepRounds(judge, log, sailor)


def _drawn(campaign, wind_from_deg) -> np.ndarray:
    """Whether each wind direction (deg) is one the campaign draws (its range, or within
    half a sweep step of one of its choices)."""
    from verify.analysis.audit import _angle_diff

    d = campaign.dists["wind_from_deg"]
    w = np.asarray(wind_from_deg, float)
    if d.kind == "uniform" and d.values[1] - d.values[0] < 360.0:
        lo, hi = d.values
        return (w - lo) % 360.0 <= (hi - lo) % 360.0
    if d.kind != "uniform":
        return np.min([_angle_diff(w, v) for v in d.values], axis=0) <= 2.5
    return np.ones(len(w), bool)


def _write(out: Path, campaign, cm, plan, names, header, note):
    from verify.design.mission_file import compiled, controller_keys, write_mission
    from verify.design.search import _sites
    from verify.engine.campaign import rewrite_campaign

    sites = _sites(plan, names)
    cm = compiled(cm, sites, plan.controller)
    write_mission(
        out / MISSION_FILE,
        campaign.mission.path,
        cm,
        sites,
        controller_keys(plan.controller),
        header,
        None if plan.guards is None else plan.guards.buffer_m,
    )
    rewrite_campaign(campaign.path, out / CAMPAIGN_FILE, MISSION_FILE, note=note)


def _guarded(plan, sailor, mission):
    """``plan`` judged and written with shore guards when the input ``mission`` has them
    or asks for them (a ``[guards] buffer_m``, which a mission without sites may have):
    guards hold only for the list and margin they were made for, so each list the search
    tries gets its own (computed with the mission's [guards] buffer_m;
    `verify.design.guard`), and the mission's own lists keep the guards written for them."""
    from verify.design.guard import buffer_of

    if mission.guard_buffer_m is not None or any(s.guard_m is not None for s in mission.sites):
        plan.guards = sailor.guard_book(plan.points, buffer_of(mission))
        plan.guards.keep(mission, plan.leaving_margins()[: len(mission.sites)])
    return plan


def plan_of(sailor, mission):
    """``mission``'s own sites and lists as a `search.Plan`, with their margins and shore
    guards (`_guarded`): the mission as it flies, for a search to start from or to judge."""
    from verify.design.search import new_plan

    points = np.array([s.point for s in mission.sites], float)
    lists = [list(s.headings_deg) for s in mission.sites]
    plan = new_plan(sailor, points, lists, given_margins=_margins(mission))
    return _guarded(plan, sailor, mission)


def _validate(out: Path, log, quiet: bool, folder: str = "validation"):
    """Run the written campaign (its own seed) into out/folder, report, gate."""
    from verify.analysis.gate import gate
    from verify.engine.campaign import load_campaign
    from verify.engine.runner import run_campaign

    campaign = load_campaign(out / CAMPAIGN_FILE)
    target = out / folder
    run_campaign(campaign, target, force=True, quiet=quiet, log=log)
    _report(target)
    return gate(target), campaign


def _report(folder: Path) -> None:
    from reports.report import write_report

    write_report(folder)


def _site_rates(folder: Path) -> dict:
    """Per site (by name): (failures attributed, scenarios that entered, verdict)."""
    import pandas as pd

    t = pd.read_parquet(folder / "sites.parquet")
    return {
        r["name"]: (int(r["failures"]), int(r["entered"]), str(r["verdict"]))
        for _, r in t.iterrows()
    }


def _on(judge, cluster):
    """Evaluate the judge's batches (if any) on a Ray cluster (None: in this process)."""
    if cluster is not None and judge is not None:
        from verify.engine.cluster import JudgeOnCluster

        judge.executor = JudgeOnCluster(cluster)
    return judge


def _off(cluster):
    if cluster is not None:
        from verify.engine.cluster import shutdown

        shutdown(cluster)


def input_lists(mission, no_go_deg: float):
    """The heading lists (compass deg) of the input mission's sites that `design` keeps,
    None for those it chooses anew, and the indices of those: a list that leaves a wind
    with no heading more than ``no_go_deg`` off it (the audit fails it; a boat there lies
    in irons for good) is chosen anew."""
    from verify.design.layout import unsailable_winds

    lists = [list(s.headings_deg) for s in mission.sites]
    replaced = [k for k, own in enumerate(lists) if unsailable_winds(own, no_go_deg).size]
    return [None if k in replaced else own for k, own in enumerate(lists)], replaced


def design(
    campaign_path,
    out,
    budget_minutes=15.0,
    seed=None,
    quiet=False,
    force=False,
    log=print,
    cluster=None,
):
    """`sailverify design`: returns (exit code, design.json as a dict); ``cluster``: a Ray
    address on which the search's candidates are evaluated."""
    from verify.design.kinematic_rounds import PointBoatRounds
    from verify.design.mission_file import kept_reasons
    from verify.design.search import Search, default_spacing, new_plan

    t0 = time.monotonic()
    campaign, search_seed, out = _check_inputs(campaign_path, out, budget_minutes, seed, force)
    cm, sailor = _sailor(campaign)
    m = campaign.mission
    points, spacing = default_spacing(sailor, campaign, MAX_SITES)
    given_names = None
    given_lists = None
    replaced, safer = [], {}
    if m.sites:  # the input's sites are the starting point: kept, the new ones added
        given_names = [s.name for s in m.sites]
        given_lists, replaced = input_lists(m, sailor.no_go_deg)
        mine = np.array([s.point for s in m.sites], float)
        far = [p for p in points if np.min(np.hypot(*(mine - p).T)) > 0.5 * spacing]
        points = np.vstack([mine, np.array(far).reshape(-1, 2)])
        given_lists += [None] * (len(points) - len(mine))
        # a kept list with a heading that can reach land from part of its cell: made safe
        kept = [k for k, g in enumerate(given_lists) if g is not None]
        safer = sailor.safer(points, given_lists, kept)
        for k, new in safer.items():
            log(
                f"design: {given_names[k]}: {_fmt(given_lists[k])} -> {_fmt(new)}: a heading "
                "that can reach land"
            )
            given_lists[k] = new
    log(
        f"design: {m.name}: {len(points)} sites (route spacing {spacing:.0f} m, route "
        f"{sailor.route_length() / 1000:.1f} km shore-weighted), training on "
        f"{TRAINING_SCENARIOS} scenarios of seed {search_seed}, then on "
        f"{FOCUSED_SCENARIOS} of a pilot of {PILOT_SCENARIOS}"
    )
    why = None if given_names is None else kept_reasons(m.path, given_names)
    for k, new in safer.items():
        why[k] = _made_safe(why[k], m.sites[k].headings_deg, new)
    plan = new_plan(sailor, points, given_lists, given_why=why, given_margins=_margins(m, safer))
    plan = _guarded(plan, sailor, m)
    judge = _on(_judge(cm, campaign, search_seed, TRAINING_SCENARIOS), cluster)
    deadline = t0 + 60.0 * budget_minutes
    say = (lambda s: None) if quiet else log
    sweep = _sweep(cm, campaign, sailor, say)
    _on(sweep and sweep.judge, cluster)
    search = Search(
        judge,
        sailor,
        deadline,
        log=say,
        sweep=sweep,
        sweep_share=SWEEP_SHARE,
        point_boat=PointBoatRounds.of(sailor, campaign, _drawn, say),
        **_FOCUS,
    )
    try:
        plan = search.run(plan)
    finally:
        _off(cluster)
    spent = time.monotonic() - t0
    names = None
    if given_names is not None:
        names = given_names + [f"D{i + 1}" for i in range(len(given_names), len(plan.points))]
    header = [
        f"{m.name}: designed by `sailverify design {campaign.path}`",
        f"(search seed {search_seed}, {spent / 60:.1f} min).",
        "Sites: along the shore-weighted shortest water route and on its flanks, finer in",
        "narrow water and round the target; headings: for each cell, the ordered list whose",
        "first sailable heading makes the most good toward the target from all over the cell",
        "without reaching land (12 deg of steering error allowed), then chosen by the engine.",
    ]
    if given_names is not None:
        header.append(
            f"Starting point: the input mission's {len(given_names)} sites, their headings and "
            f"its [controller]; {len(plan.points) - len(given_names)} sites added."
        )
        if replaced:
            header.append(
                "Headings chosen anew for "
                + ", ".join(given_names[k] for k in replaced)
                + ": the input's left a wind without a sailable heading."
            )
        if safer:
            header.append(
                "A heading replaced in the lists of "
                + ", ".join(given_names[k] for k in sorted(safer))
                + ": it could reach land from part of the cell."
            )
    _write(out, campaign, cm, plan, names, header, f"the campaign of {campaign.path}, designed")
    result, _ = _validate(out, log, quiet)
    report = _report_head("design", campaign, search_seed, budget_minutes, spent, judge, search)
    report.update(route_spacing_m=round(spacing, 1), sites=len(plan.points))
    report["controller"] = _controller_of(plan)
    report["validation"] = _validation_summary(out / "validation", result)
    _write_json(out / REPORT_FILE, report)
    return (0 if result["pass"] else 1), report


_FOCUS = {
    "pilot": PILOT_SCENARIOS,
    "focused_size": FOCUSED_SCENARIOS,
    "holdout_size": HOLDOUT_SCENARIOS,
}


def _made_safe(why: str, old, new) -> str:
    """A kept site's comment, saying which of its headings were replaced, and why."""
    gone = [h for h, n in zip(old, new, strict=True) if h != n]
    return f"{why}; {_fmt(gone)} replaced: could reach land from part of the cell"


def _margins(mission, replaced=()) -> list:
    """The input mission's own site margins (m, or None), in its sites' order; None for
    the sites (indices) in ``replaced``, whose list changed: a margin was chosen for the
    list it came with."""
    return [None if k in replaced else s.margin_m for k, s in enumerate(mission.sites)]


def _repair_search(search, sailor, probe, points, given, names, m, log):
    """Which sites are kept (entered by the training boats, no failure), then the search
    from there: (plan, kept, failed)."""
    from verify.design.mission_file import kept_reasons
    from verify.design.search import new_plan
    from verify.design.sweep_rounds import where_failures_stay

    _, cost, res = search.focus_on(probe)
    seed = search.judge.campaign.seed
    # kept: the sites the pilot's boats entered and none failed in (a site nobody
    # entered is untested, not ok)
    entered = np.any(res["time_in_site"] > 0, axis=0)
    fixed = entered & ~search.failed_sites(probe, cost, res)
    failed = search.failed_sites(probe, cost, res)
    log(
        f"repair: {m.name}: of {len(names)} sites, {int(fixed.sum())} are kept (entered, no "
        f"failure in {search.pilot} pilot scenarios of seed {seed}), "
        f"{int((~entered).sum())} were never entered; failures in "
        + (", ".join(n for n, f in zip(names, failed, strict=True) if f) or "none")
    )
    # and open to the sweep's rounds: the kept sites where the audit's sweep fails (its
    # runs are the plan's alone, no luck: a failure there is the list's, however the
    # noisy pilot went; the rounds keep a change only if no run of the sweep breaks)
    opened = np.zeros(len(names), bool)
    if search.sweep is not None and search.time_left(search.sweep.judge.n):
        _, s_res = search.sweep.results(probe)
        opened = where_failures_stay(points, s_res) & fixed
        lost = int(np.sum(s_res["outcome"] != "reached"))
        log(
            f"repair: the audit's sweep: {lost} of {len(s_res['outcome'])} deterministic runs "
            "fail"
            + (
                "; open to change where they stay: "
                + ", ".join(n for n, o in zip(names, opened, strict=True) if o)
                if opened.any()
                else ""
            )
        )
    why = kept_reasons(m.path, names)
    # a failing site whose list can sail onto land from part of its cell gets that heading
    # replaced first, in its place (a boat can end on any heading of its list, and the
    # course check passes one that makes way all the way to the shore)
    safer = sailor.safer(points, given, [int(i) for i in np.nonzero(~fixed)[0]])
    for i, new in safer.items():
        log(f"repair: {names[i]}: {_fmt(given[i])} -> {_fmt(new)}: a heading that can reach land")
        why[i] = _made_safe(why[i], given[i], new)
    start = [safer.get(i, g) for i, g in enumerate(given)]
    plan = new_plan(
        sailor, points, start, fixed & ~opened, given_why=why, given_margins=_margins(m, safer)
    )
    plan = _guarded(plan, sailor, m)
    # headings first; splitting only once no heading change helps (Search.run's order)
    return search.run(plan), fixed, failed


def repair(
    campaign_path,
    out,
    budget_minutes=15.0,
    seed=None,
    quiet=False,
    force=False,
    log=print,
    cluster=None,
):
    """`sailverify repair`: returns (exit code, design.json as a dict); ``cluster`` as
    for `design`."""
    from verify.design.search import Search

    t0 = time.monotonic()
    campaign, search_seed, out = _check_inputs(campaign_path, out, budget_minutes, seed, force)
    m = campaign.mission
    if not m.sites:
        raise InputError(m.path, "sites", "no [[sites]]: nothing to repair (use design)")
    cm, sailor = _sailor(campaign)
    names = [s.name for s in m.sites]
    given = [list(s.headings_deg) for s in m.sites]
    points = np.array([s.point for s in m.sites], float)
    # which sites are ok, from the training scenarios (never the validation's)
    probe = plan_of(sailor, m)
    judge = _on(_judge(cm, campaign, search_seed, TRAINING_SCENARIOS), cluster)
    deadline = t0 + 60.0 * budget_minutes
    say = (lambda s: None) if quiet else log
    sweep = _sweep(cm, campaign, sailor, say)
    _on(sweep and sweep.judge, cluster)
    search = Search(
        judge,
        sailor,
        deadline,
        log=say,
        tune_controller=False,
        sweep=sweep,
        sweep_share=SWEEP_SHARE,
        **_FOCUS,
    )
    try:
        plan, fixed, failed = _repair_search(search, sailor, probe, points, given, names, m, log)
    finally:
        _off(cluster)
    spent = time.monotonic() - t0
    all_names = names + [f"R{i + 1}" for i in range(len(names), len(plan.points))]
    header = [
        f"{m.name}: repaired by `sailverify repair {campaign.path}`",
        f"(search seed {search_seed}, {spent / 60:.1f} min) from {m.path.name}.",
        "Sites without failures in the pilot scenarios are kept as they were.",
    ]
    _write(out, campaign, cm, plan, all_names, header, f"the campaign of {campaign.path}, repaired")
    # before and after on the same fresh seed (the campaign's own)
    before = out / "before"
    from verify.analysis.gate import gate
    from verify.engine.runner import run_campaign

    run_campaign(campaign, before, force=True, quiet=quiet, log=log)
    _report(before)
    gate(before)
    result, _ = _validate(out, log, quiet)
    rates_before, rates_after = _site_rates(before), _site_rates(out / "validation")
    changes, same = [], Counter()
    for i, name in enumerate(all_names):
        old = given[i] if i < len(given) else None
        new = plan.lists()[i]
        b, a = rates_before.get(name), rates_after.get(name)
        what = (
            "added (split)"
            if old is None
            else ("headings " + _fmt(old) + " -> " + _fmt(new) if old != new else "unchanged")
        )
        changes.append(
            {
                "site": name,
                "change": what,
                "before": _rate(b),
                "after": _rate(a),
                "verdict_before": b[2] if b else None,
                "verdict_after": a[2] if a else None,
            }
        )
        # an unchanged site ok before and after, or with the same figures, says nothing
        # about the repair (a repair of the shipped Brest mission printed 99 such lines):
        # counted, not listed
        if what == "unchanged" and (b == a or (b and a and b[2] == a[2] == "ok")):
            same[b[2] if b else "not in the report"] += 1
            continue
        log(
            f"  {name}: {what}; failures {_rate_text(b)} before, {_rate_text(a)} after"
            f" ({b[2] if b else 'new'} -> {a[2] if a else '?'})"
        )
    if same:
        log(
            f"  {same.total()} other sites unchanged, their verdicts as before ("
            + ", ".join(f"{n} {v}" for v, n in sorted(same.items()))
            + ")"
        )
    report = _report_head("repair", campaign, search_seed, budget_minutes, spent, judge, search)
    report.update(sites=len(plan.points), controller=_controller_of(plan))
    report.update(
        changes=changes,
        before=_validation_summary(before, None),
        validation=_validation_summary(out / "validation", result),
    )
    _write_json(out / REPORT_FILE, report)
    return (0 if result["pass"] else 1), report


def _report_head(command, campaign, search_seed, budget_minutes, spent, judge, search) -> dict:
    """What design.json says about the search, for design and repair alike."""
    judges = [judge] + ([search.sweep.judge] if search.sweep is not None else [])
    return {
        "command": command,
        "campaign": str(campaign.path),
        "search_seed": search_seed,
        "validation_seed": campaign.seed,
        "budget_s": 60.0 * budget_minutes,
        "search_s": round(spent, 1),
        "training_scenarios": TRAINING_SCENARIOS,
        "pilot_scenarios": search.pilot if search.focused else 0,
        "focused_scenarios": len(search.training_rows()) if search.focused else 0,
        "held_out_scenarios": len(search.holdout_rows()),
        # the campaign's scenarios and the sweep's deterministic runs
        "scenario_runs": sum(j.evaluations for j in judges),
        "sweep_runs": judges[1].evaluations if len(judges) > 1 else 0,
        "engine_s": round(sum(j.engine_s for j in judges), 1),
        "rounds": search.rounds,
    }


def _controller_of(plan) -> dict:
    from verify.design.mission_file import controller_keys

    return controller_keys(plan.controller)


def _fmt(h) -> str:
    return "[" + ", ".join(f"{x:g}" for x in h) + "]"


def _rate(r):
    return None if r is None else {"failures": r[0], "entered": r[1]}


def _rate_text(r) -> str:
    if r is None:
        return "-"
    return f"{r[0]}/{r[1]}" + (f" ({100 * r[0] / r[1]:.1f} %)" if r[1] else "")


def _validation_summary(folder: Path, gate_result) -> dict:
    s = json.loads((folder / "summary.json").read_text())
    o = s["outcomes"]
    out = {
        "folder": str(folder),
        "scenarios": s["scenarios"],
        "reached": o["reached"],
        "collision": o["collision"],
        "unsafe_sites": s["unsafe_sites"],
    }
    if gate_result is not None:
        out["gate"] = {"pass": gate_result["pass"], "checks": gate_result["checks"]}
    return out


def _write_json(path: Path, data) -> None:
    from verify.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=float))
