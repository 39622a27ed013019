"""Shore guards (`verify.design.guard`, `model.controller.within_guard`): against a brute
force of what a guard promises, on a seeded defect that the engine runs, and in the
mission file."""

import json
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from model.angles import bearing_to_math
from tests.campaign_files import ROOT, one_heading_wrong
from tests.clirun import run_cli
from verify.design import layout as L
from verify.design.guard import BUFFER_M, Guards, guard_keys
from verify.missions.mission import compile_mission, load_mission

TINY = ROOT / "tests" / "fixtures" / "tiny_designed" / "mission.toml"


@pytest.fixture(scope="module")
def tiny():
    cm = compile_mission(load_mission(TINY))
    return cm, Guards(cm, cm.points, L.clearance(cm))


def _first_beyond_and_land(cm, i, heading, direction, distance, margin):
    """For every ray a boat holding site i can sail on ``heading`` (from every water node
    it can be at, within the steering error, in fine steps, exact distances to every
    reference point): (metres sailed when it first passes the guard, metres sailed when
    it first comes near land), for the rays that come near land while it holds the site."""
    clear, m, pts = L.clearance(cm), cm.mission, cm.points
    tree, edge = cKDTree(pts), m.hull_margin_m + clear.res
    xs, ys = clear.xy()

    def held(x, y):
        d, _ = tree.query(np.column_stack([x.ravel(), y.ravel()]))
        own = np.hypot(x.ravel() - pts[i, 0], y.ravel() - pts[i, 1])
        return (own - d < margin).reshape(x.shape)

    ok = held(xs, ys) & (clear.values > edge)
    sx, sy = xs[ok], ys[ok]
    step = 0.25 * clear.res
    reach = float(np.max(np.hypot(sx - pts[i, 0], sy - pts[i, 1]))) + clear.res
    steps = np.arange(0.0, 2.0 * reach, step)
    u = bearing_to_math(direction)
    out = []
    for e in (-L.STEERING_ERROR_DEG, 0.0, L.STEERING_ERROR_DEG):
        th = bearing_to_math(heading + e)
        qx, qy = sx[:, None] + math.cos(th) * steps, sy[:, None] + math.sin(th) * steps
        holding = np.cumprod(held(qx, qy), axis=1).astype(bool)
        land = holding & (clear.at(qx, qy) <= edge)
        beyond = (qx - pts[i, 0]) * math.cos(u) + (qy - pts[i, 1]) * math.sin(u) > distance
        for r in np.nonzero(land.any(axis=1))[0]:
            k_land = int(np.argmax(land[r]))
            k_beyond = int(np.argmax(beyond[r])) if beyond[r].any() else len(steps)
            out.append((k_beyond * step, k_land * step))
    return out


@pytest.mark.parametrize("i", [29, 35, 50])  # D30, D36 and D51, by the rock and the edge
def test_a_guard_gives_its_heading_up_before_the_land(tiny, i):
    cm, g = tiny
    margin = float(cm.leaving_margins()[i])
    heads = cm.mission.sites[i].headings_deg
    dirs, dists = g.of(i, heads, margin)
    checked = 0
    for h, d, c in zip(heads, dirs, dists, strict=True):
        if not math.isfinite(c):
            continue
        for passed, land in _first_beyond_and_land(cm, i, h, d, c, margin):
            # the boat passes the guard well before the land (half the buffer: a heading
            # that meets the shore at a slant comes near it slowly, and the raster's nodes
            # the guard was chosen from are a cell apart), or is past it where it starts
            # (then it never holds the heading there); nearer than two raster cells the
            # raster cannot tell
            if land >= 2.0 * cm.mission.resolution_m:
                assert passed == 0.0 or passed <= land - 0.5 * BUFFER_M
            checked += 1
    assert checked > 20


def test_a_guard_gives_its_heading_up_only_near_the_shore(tiny):
    cm, g = tiny
    clear = L.clearance(cm)
    owner = L.owners(cm.points, clear)
    xs, ys = clear.xy()
    kept = []
    for i, s in enumerate(cm.mission.sites):
        dirs, dists = g.of(i, s.headings_deg, float(cm.leaving_margins()[i]))
        cell = (owner == i) & (clear.values > 0)
        for d, c in zip(dirs, dists, strict=True):
            if math.isfinite(c):
                u = bearing_to_math(d)
                inside = (xs - cm.points[i, 0]) * math.cos(u) + (ys - cm.points[i, 1]) * math.sin(u)
                kept.append(float(np.mean(inside[cell] <= c)))
    # most guarded headings stay usable from most of their cell
    assert len(kept) > 10 and np.median(kept) > 0.6


def test_guards_take_the_collisions_out_of_a_seeded_defect(tmp_path, capsys):
    # D22's first heading 80 deg wrong: its boats sail onto the rock from part of the cell
    from verify.engine.results import read_scenarios

    campaign = one_heading_wrong(tmp_path / "wrong")
    mission = campaign.parent / "mission.toml"
    guarded = tmp_path / "guarded"
    guarded.mkdir()
    (guarded / "campaign.toml").write_text(campaign.read_text())
    code, stdout, err = run_cli(
        ["mission", "guards", mission, "--out", guarded / "mission.toml"], capsys
    )
    assert code == 0, err
    assert "headings guarded" in stdout
    outcomes = {}
    for name, c in (("as is", campaign), ("guarded", guarded / "campaign.toml")):
        out = tmp_path / f"r_{name.replace(' ', '_')}"
        code, _, err = run_cli(["run", c, "--out", out, "--scenarios", "256", "--quiet"], capsys)
        assert code in (0, 1), err
        outcomes[name] = read_scenarios(out).outcome.value_counts()
    assert outcomes["as is"].get("collision", 0) >= 5
    assert outcomes["guarded"].get("collision", 0) == 0
    # and the boats it turns away still arrive
    assert outcomes["guarded"]["reached"] >= outcomes["as is"]["reached"]


def test_mission_guards_writes_a_mission_that_loads_with_them(tiny, tmp_path, capsys):
    cm, _ = tiny
    out = tmp_path / "elsewhere" / "mission.toml"
    code, stdout, err = run_cli(["mission", "guards", TINY, "--out", out], capsys)
    assert code == 0, err
    again = compile_mission(load_mission(out))
    keys = guard_keys(cm)
    for s, d, c in zip(again.mission.sites, keys["guard_deg"], keys["guard_m"], strict=True):
        assert (s.guard_deg, s.guard_m) == (None, None) if c is None else (tuple(d), tuple(c))
    assert again.guards is not None and np.isinf(again.guards[1]).any()
    # run again on its own output: the guards are replaced, not added
    code, _, err = run_cli(["mission", "guards", out, "--out", out, "--buffer-m", "30"], capsys)
    assert code == 0, err
    text = out.read_text()
    assert text.count("guard_m =") == sum(c is not None for c in guard_keys(cm, 30.0)["guard_m"])


@pytest.mark.parametrize(
    "lines, field, says",
    [
        ("guard_m = [100.0, inf, 50.0]", "guard_deg", "needed with guard_m"),
        ("guard_deg = [0.0, 0.0, 0.0]", "guard_m", "needed with guard_deg"),
        ("guard_deg = [0.0, 0.0]\nguard_m = [1.0, 2.0]", "guard_deg", "expected 3 numbers"),
        ("guard_deg = [0.0, 0.0, 0.0]\nguard_m = [1.0, nan, 2.0]", "guard_m[1]", "finite"),
    ],
)
def test_a_bad_guard_is_refused_in_one_line(tmp_path, capsys, lines, field, says):
    import shutil

    folder = tmp_path / "m"
    shutil.copytree(TINY.parent, folder)
    text = (folder / "mission.toml").read_text()
    first = "headings_deg = [150.0, 190.0, 120.0]\n"
    (folder / "mission.toml").write_text(text.replace(first, first + lines + "\n", 1))
    code, stdout, err = run_cli(["mission", "check", folder / "mission.toml"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"sites[0].{field}" in err and says in err and "Traceback" not in err


def test_a_site_whose_guards_leave_no_sailable_heading_is_named_cornered(tmp_path, capsys):
    """A site 200 m off a straight north shore listing north (onto the shore), then 150
    and 210 deg (away from it): near the shore north is given up, so in a wind in which
    neither 150 nor 210 can be sailed (both within the no-go angle plus the steering
    error, 25 + 12 deg, of it: winds from 173 to 187) no heading is both sailable and
    within its guard there, and in no other wind."""
    from tests.campaign_files import NORTH_SHORE, write_mission
    from verify.design.guard import cornered

    path = write_mission(
        tmp_path,
        "corner",
        start=(1000, 1000),
        target=(3000, 1000),
        start_heading=90.0,
        sites=[
            ("S", (2000, 2300), (0, 150, 210)),
            ("A", (1000, 1000), (90, 0, 180)),
            ("B", (3000, 1000), (270, 0, 180)),
        ],
        area="0.0, 0.0, 4000.0, 3000.0",
        land=NORTH_SHORE,
    )
    cm = compile_mission(load_mission(path))
    keys = guard_keys(cm)
    got = cornered(cm, keys["guard_deg"], keys["guard_m"], no_go_deg=25.0)
    winds, share = got["S"]
    assert winds == [[175.0, 185.0]]
    assert 0.0 < share < 0.5  # only the water by the shore
    code, stdout, err = run_cli(
        ["mission", "guards", path, "--out", tmp_path / "guarded.toml"], capsys
    )
    assert code == 0, err
    assert "cornered: " in stdout and "  S: " in stdout  # with the boat's own no-go angle
    # and the audit of the guarded mission lists it (not in its verdict)
    code, stdout, err = run_cli(
        ["audit", tmp_path / "guarded.toml", "--no-sweep", "--out", tmp_path / "a"], capsys
    )
    assert "cornered by their guards" in stdout, stdout + err
    listed = json.loads((tmp_path / "a" / "audit.json").read_text())["cornered"]
    assert "S" in {c["site"] for c in listed}
    assert all(0.0 < c["share"] <= 1.0 for c in listed)


def test_a_design_search_judges_a_guarded_mission_as_it_writes_it(tmp_path, capsys):
    # the search's lists and the mission it writes fly the same guards: the input's own
    # for the lists it keeps (D22's wrong heading, which they take the collisions from),
    # guards computed with the mission's [guards] buffer_m for a list it changes
    from verify.design.command import _guarded, _margins, _write
    from verify.design.evaluate import Judge
    from verify.design.search import Sailor, new_plan, plan_copy
    from verify.engine.campaign import load_campaign, sample_columns
    from verify.engine.results import read_scenarios

    wrong = one_heading_wrong(tmp_path / "wrong")
    guarded = tmp_path / "guarded"
    guarded.mkdir()
    (guarded / "campaign.toml").write_text(wrong.read_text())
    code, _, err = run_cli(
        ["mission", "guards", wrong.parent / "mission.toml", "--out", guarded / "mission.toml"],
        capsys,
    )
    assert code == 0, err
    campaign = load_campaign(guarded / "campaign.toml")
    m = campaign.mission
    assert m.guard_buffer_m == BUFFER_M  # written by mission guards
    cm = compile_mission(m)
    sailor = Sailor(cm)
    given = [list(s.headings_deg) for s in m.sites]
    points = np.array([s.point for s in m.sites], float)
    plan = _guarded(new_plan(sailor, points, given, given_margins=_margins(m)), sailor, m)
    # the first site (after D22) with an alternative list that needs a guard
    held = plan.leaving_margins()
    d9, k = next(
        (i, k)
        for i in range([s.name for s in m.sites].index("D22") + 1, len(m.sites))
        for k in range(1, len(plan.options[i]))
        if np.isfinite(plan.guards.of(i, plan.options[i][k], held[i])[1]).any()
    )
    plan.choice[d9] = k
    n = 128
    judge = Judge(cm, campaign, sample_columns(campaign, np.arange(n)))
    judged = judge.run([plan.table()] * n, np.arange(n))["outcome"]
    bare = plan_copy(plan)
    bare.guards = None
    unguarded = judge.run([bare.table()] * n, np.arange(n))["outcome"]
    out = tmp_path / "designed"
    _write(out, campaign, cm, plan, [s.name for s in m.sites], ["a test"], "a test")
    written = load_mission(out / "mission.toml")
    assert written.guard_buffer_m == BUFFER_M
    assert written.sites[d9].headings_deg == tuple(plan.lists()[d9])
    assert written.sites[d9].guard_m == tuple(plan.guard_lists()[d9][1])
    code, _, err = run_cli(
        ["run", out / "campaign.toml", "--out", tmp_path / "r", "--scenarios", str(n), "--quiet"],
        capsys,
    )
    assert code in (0, 1), err
    ran = read_scenarios(tmp_path / "r").sort_values("scenario_id")["outcome"].tolist()
    assert list(judged) == ran
    # judged without guards, the same lists collide
    assert (unguarded == "collision").sum() >= 3 > (judged == "collision").sum()


def test_a_mission_from_scratch_with_a_guard_buffer_is_designed_with_guards(tmp_path):
    # [guards] buffer_m in a mission without sites asks design for guards: its lists are
    # judged with guards made with that buffer, and the mission it writes has them
    from tests.campaign_files import tiny_campaign
    from verify.design.command import _guarded, _write
    from verify.design.search import Sailor, default_spacing, new_plan
    from verify.engine.campaign import load_campaign

    c = tiny_campaign(tmp_path / "in")
    mission = tmp_path / "in" / "mission.toml"
    text = mission.read_text()
    mission.write_text(text[: text.index("[[sites]]")] + "\n[guards]\nbuffer_m = 80.0\n")
    campaign = load_campaign(c, allow_no_sites=True)
    cm = compile_mission(campaign.mission)
    sailor = Sailor(cm)
    points, _ = default_spacing(sailor, campaign, 150)
    plan = _guarded(new_plan(sailor, points), sailor, campaign.mission)
    assert plan.guards is not None and plan.guards.buffer_m == 80.0
    guards = plan.guard_lists()
    assert any(np.isfinite(g[1]).any() for g in guards)  # some heading can reach land
    _write(tmp_path / "out", campaign, cm, plan, None, ["a test"], "a test")
    written = load_mission(tmp_path / "out" / "mission.toml")
    assert written.guard_buffer_m == 80.0
    for site, (_, dist) in zip(written.sites, guards, strict=True):
        want = None if not np.isfinite(dist).any() else tuple(dist)
        assert site.guard_m == want
    # without the buffer, no guards, as before
    mission.write_text(text[: text.index("[[sites]]")])
    bare = load_campaign(c, allow_no_sites=True).mission
    assert _guarded(new_plan(sailor, points), sailor, bare).guards is None
