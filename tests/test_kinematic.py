"""The design's point boat (`verify.design.kinematic`): analytic runs in open water and
on a made-up shore, and its rounds mending a seeded defect that the engine confirms."""

import math

import numpy as np

from verify.design import kinematic as K
from verify.design import layout as L

RES = 10.0
TOP = 2.0  # m/s
NO_GO = 40.0  # deg


def _course(points, land_x=None, target=(2000.0, 0.0), radius=50.0, drift=0.0):
    """Open water 6 x 6 km round the origin (land east of ``land_x``, m), polar speed
    ``TOP`` at every angle outside the no-go zone."""
    xs = np.arange(-3000.0, 3000.0 + RES, RES)
    gx, gy = np.meshgrid(xs, xs)
    clear = np.full(gx.shape, 1e4)
    if land_x is not None:
        clear = np.maximum(land_x - gx, -1.0)
    owner = L.owners(np.asarray(points, float), L.Field(clear, xs[0], xs[0], RES))
    return K.Course(
        L.Field(clear, xs[0], xs[0], RES),
        L.Field(owner, xs[0], xs[0], RES),
        np.asarray(points, float),
        target,
        radius,
        5.0,
        lambda a: np.where(np.abs(a) > NO_GO, 1.0, 0.0),
        TOP,
        drift,
        NO_GO,
    )


def _sail(course, lists, wind, start=(0.0, 0.0), margins=None, horizon=1e5, ctl=None):
    width = max(len(h) for h in lists)
    tables = np.full((1, len(lists), width), np.nan)
    for i, h in enumerate(lists):
        tables[0, i, : len(h)] = h
    m = np.zeros((1, len(lists))) if margins is None else np.asarray([margins], float)
    return K.sail(
        course,
        tables,
        m,
        np.zeros(1, int),
        np.array([wind], float),
        np.array([start], float),
        np.array([horizon]),
        ctl or K.Controller(),
    )


def test_a_reach_arrives_in_the_time_its_speed_gives():
    # 2 km east at 2 m/s, wind from the north: 1000 s less the circle, to a step
    r = _sail(_course([(0.0, 0.0)]), [[90.0, 180.0]], 0.0)
    dt = K.STEP_CELLS * RES / TOP
    assert r.status[0] == K.REACHED
    assert abs(r.time_s[0] - (2000.0 - 50.0) / TOP) <= dt
    assert abs(r.x[0] - 1950.0) <= TOP * dt and abs(r.y[0]) < 1e-6


def test_headings_in_the_no_go_zone_cost_a_stall_each_and_the_turn():
    # wind from the east: 90 is head to wind; the list's second heading (45 deg off:
    # sailable only past the layout's margin) stalls too, and the turn to the third (45
    # deg on) is a turn
    course = _course([(0.0, 0.0)], target=(0.0, 2000.0))
    r = _sail(course, [[90.0, 135.0, 0.0]], 90.0)
    dt = K.STEP_CELLS * RES / TOP
    assert 45.0 < NO_GO + L.SAIL_MARGIN_DEG  # the second heading is inside the margin
    expected = 2 * K.STALL_S + K.TURN_S + (2000.0 - 50.0) / TOP
    assert r.status[0] == K.REACHED
    assert abs(r.time_s[0] - expected) <= 3 * dt


def test_the_drift_blows_the_boat_downwind():
    # wind from the north, drift 0.5 m/s: sailing east, the boat ends south of its line
    course = _course([(0.0, 0.0)], target=(2000.0, -500.0), radius=60.0, drift=0.5)
    r = _sail(course, [[90.0, 180.0]], 0.0)
    assert r.status[0] == K.REACHED
    # at 2 m/s east and 0.5 m/s south it reaches (2000, -500) after 1000 s, to a step
    assert abs(r.time_s[0] - 1000.0) < 60.0


def test_a_heading_onto_the_shore_collides_there():
    course = _course([(0.0, 0.0)], land_x=1000.0, target=(0.0, 2000.0))
    r = _sail(course, [[90.0, 0.0]], 0.0)
    assert r.status[0] == K.COLLIDED
    # within a step (and half a raster cell) of the hull margin's line, 995 m
    assert abs(r.x[0] - 995.0) <= K.STEP_CELLS * RES + 0.5 * RES


def test_site_changes_follow_the_hysteresis():
    # two sites 1 km apart on the x axis; in the western one the boat sails east, in the
    # eastern one south: with a margin of 200 m it turns 100 m past the midpoint (its
    # own point must be 200 m further than the new one's), with none at the midpoint
    course = _course([(0.0, 0.0), (1000.0, 0.0)], target=(2500.0, 2500.0))
    for margin, turn_x in ((0.0, 500.0), (200.0, 600.0)):
        r = _sail(course, [[90.0, 0.0], [180.0, 0.0]], 0.0, margins=[margin, margin], horizon=600)
        assert r.status[0] == K.TIMED_OUT
        assert abs(r.x[0] - turn_x) <= K.STEP_CELLS * RES + 1e-6
        assert r.y[0] < -100.0  # then south
        assert r.time_in[0, 0] > 0 and r.time_in[0, 1] > 0


def test_resume_and_keep_heading_hold_a_tack_across_cells():
    # a beat into a wind from the north: two sites west and east of x = 0; the western
    # list sails 70 first, the eastern 290: plain, the boat ping-pongs on the border;
    # with keep_heading the eastern site keeps 70 (listed second there), so the boat
    # carries on to the east
    course = _course([(-500.0, 0.0), (500.0, 0.0)], target=(0.0, 2500.0))
    lists = [[70.0, 290.0], [290.0, 70.0]]
    assert 70.0 > NO_GO + L.SAIL_MARGIN_DEG
    plain = _sail(course, lists, 0.0, start=(-300.0, 0.0), margins=[50, 50], horizon=1500)
    kept = _sail(
        course,
        lists,
        0.0,
        start=(-300.0, 0.0),
        margins=[50, 50],
        horizon=1500,
        ctl=K.Controller(keep_heading_deg=20.0),
    )
    assert abs(plain.x[0]) < 150.0  # on the border
    assert kept.x[0] > 1000.0  # carried on north-east
    dx = math.sin(math.radians(70.0)) * TOP * kept.time_s[0]
    assert abs(kept.x[0] - (-300.0 + dx)) < 50.0


def test_the_point_boat_rounds_mend_a_seeded_defect_and_the_engine_agrees(tmp_path):
    # the tiny bay with D22's first heading 80 deg wrong (120 for 40), D22 open to
    # change: the rounds take the wrong heading out of first place, and the engine's own
    # deterministic sweep (no noise) of the plan they give arrives at least as often as
    # that of the plan with the defect, and more often
    import time

    from tests.campaign_files import one_heading_wrong
    from verify.analysis.audit import head_to_wind, sweep_scenarios
    from verify.design.command import _drawn
    from verify.design.evaluate import Judge
    from verify.design.kinematic_rounds import PointBoatRounds
    from verify.design.search import Sailor, new_plan
    from verify.engine.campaign import load_campaign
    from verify.missions.mission import compile_mission

    campaign = load_campaign(one_heading_wrong(tmp_path / "m"))
    m = campaign.mission
    cm = compile_mission(m)
    sailor = Sailor(cm)
    names = [s.name for s in m.sites]
    plan = new_plan(
        sailor, np.array([s.point for s in m.sites], float), [list(s.headings_deg) for s in m.sites]
    )
    plan.fixed = ~np.isin(names, ["D22"])
    lines = []
    rounds = PointBoatRounds.of(sailor, campaign, _drawn, log=lines.append)
    new = rounds.run(plan, time.monotonic() + 300.0)
    assert rounds.rounds[-1]["reached"] > rounds.rounds[0]["reached"], lines
    d22 = names.index("D22")
    assert new.lists()[d22][0] != 120.0
    assert np.array_equal(new.choice[plan.fixed], plan.choice[plan.fixed])

    sweep, cols = sweep_scenarios(cm, wind_step_deg=20.0, speeds=(0.3,))
    rows = np.nonzero(
        ~head_to_wind(cols["start_heading_deg"], cols["wind_from_deg"], sailor.no_go_deg)
    )[0]
    judge = Judge(cm, sweep, cols)
    reached = []
    for p in (plan, new):
        res = judge.run([p.table()] * len(rows), rows, [p.controller] * len(rows))
        reached.append(int(np.sum(res["outcome"] == "reached")))
    assert reached[1] > reached[0], reached


def test_the_runs_from_the_sites_find_a_cell_off_the_route_that_sends_boats_ashore(tmp_path):
    # the designed tiny bay with one site that no run from the start enters (the one
    # nearest land) given a list that points at the land from its reference point:
    # only the runs from the sites see it, and the rounds mend it there
    import shutil
    import time

    from tests.campaign_files import ROOT, TINY
    from verify.design.command import _drawn
    from verify.design.kinematic_rounds import PointBoatRounds
    from verify.design.search import Sailor, new_plan
    from verify.engine.campaign import load_campaign
    from verify.missions.mission import compile_mission

    folder = tmp_path / "m"
    shutil.copytree(ROOT / "tests" / "fixtures" / "tiny_designed", folder)
    shutil.copy(TINY / "campaign.toml", folder)
    campaign = load_campaign(folder / "campaign.toml")
    m = campaign.mission
    sailor = Sailor(compile_mission(m))
    points = np.array([s.point for s in m.sites], float)
    lists = [list(s.headings_deg) for s in m.sites]
    rounds = PointBoatRounds.of(sailor, campaign, _drawn)
    plan = new_plan(sailor, points, lists)
    _, runs = rounds.sail(plan, [(plan.choice, np.arange(rounds.n))])
    off_route = np.nonzero(runs.time_in.sum(axis=0) == 0)[0]
    i = off_route[np.argmin(sailor.clear.at(*points[off_route].T))]
    # the bearing along which land is nearest (every 10 deg, 5 m steps)
    bearings = np.arange(0.0, 360.0, 10.0)
    steps = np.arange(0.0, 500.0, 5.0)
    th = np.radians(bearings)[:, None]
    clear = sailor.clear.at(points[i, 0] + np.sin(th) * steps, points[i, 1] + np.cos(th) * steps)
    ashore = np.where(clear <= m.hull_margin_m, steps, np.inf).min(axis=1)
    toward = float(bearings[np.argmin(ashore)])
    lists[i] = [toward, (toward + 40.0) % 360.0, (toward - 40.0) % 360.0]
    plan = new_plan(sailor, points, lists)
    plan.fixed = np.arange(len(points)) != i

    _, runs = rounds.sail(plan, [(plan.choice, np.arange(rounds.n))])
    assert runs.time_in[:, i].sum() == 0  # from the start, no run sees the defect
    rounds.add_site_runs(points)
    from_i = ~rounds.from_start & np.all(rounds.starts == points[i], axis=1)
    _, runs = rounds.sail(plan, [(plan.choice, np.arange(rounds.n))])
    before = int(np.sum(runs.status[from_i] == K.COLLIDED))
    assert before >= from_i.sum() // 2, (before, from_i.sum())

    new = PointBoatRounds.of(sailor, campaign, _drawn).run(plan, time.monotonic() + 120.0)
    _, runs = rounds.sail(new, [(new.choice, np.arange(rounds.n))])
    assert int(np.sum(runs.status[from_i] == K.COLLIDED)) <= before // 4
    assert new.lists()[i][0] != toward
    assert np.array_equal(new.choice[plan.fixed], plan.choice[plan.fixed])
