"""The audit: seeded defects are found and named, a sound mission passes."""

import json
import math
from pathlib import Path

import pytest
import shapely
from campaign_files import write_mission
from clirun import run_cli

SHORE = {
    "type": "Polygon",
    "coordinates": [[[0, 2600], [4000, 2600], [4000, 3000], [0, 3000], [0, 2600]]],
}


def mission(folder, sites, land=True, start=(500, 1300), target=(3500, 1300)):
    """A local mission: 4 km x 3 km, a shore along the north, the given sites."""
    return write_mission(
        folder,
        "audit test",
        start=start,
        target=target,
        sites=sites,
        start_heading=90.0,
        area="0.0, 0.0, 4000.0, 3000.0",
        radius=150.0,
        land=SHORE if land else None,
    )


# Three cells in a row from west to east; each sends the boat east or, when the wind
# comes from the east, tacks 30 degrees either side of it; a flank cell along the shore
# sends boats that come near it back south.
SOUND = [
    ("west", (500, 1300), (90, 60, 120)),
    ("middle", (1800, 1300), (90, 120, 60)),
    ("east", (3300, 1300), (90, 60, 120)),
    ("shore flank", (1500, 2200), (150, 120, 180)),
    ("east flank", (3300, 2200), (180, 210, 150)),
]


def _audit(path, tmp_path, capsys, *extra):
    code, out, err = run_cli(["audit", path, "--no-sweep", "--out", tmp_path / "a", *extra], capsys)
    result = json.loads((tmp_path / "a" / "audit.json").read_text())
    failing = {
        check: sorted(s["name"] for s in result["sites"] if not s["checks"][check])
        for check in ("geometry", "sailability", "obstacles", "progress")
    }
    return code, out, result, failing


def test_sound_mission_passes_the_static_checks(tmp_path, capsys):
    code, out, result, failing = _audit(mission(tmp_path, SOUND), tmp_path, capsys)
    assert code == 0, out
    assert all(v == [] for v in failing.values()), failing
    assert (tmp_path / "a" / "audit_map.png").is_file()


def test_headings_10_degrees_apart_fail_sailability_at_that_site(tmp_path, capsys):
    sites = [SOUND[0], ("middle", (1800, 1300), (90, 100)), SOUND[2]]
    code, out, result, failing = _audit(mission(tmp_path, sites), tmp_path, capsys)
    assert code == 1
    assert failing["sailability"] == ["middle"]
    middle = next(s for s in result["sites"] if s["name"] == "middle")
    # both headings in the no-go cone: winds from about 78 to 112 deg
    ((lo, hi),) = middle["unsailable_winds_deg"]
    assert 70 <= lo <= 80 and 110 <= hi <= 120
    assert "no sailable heading for winds from" in out


def test_heading_at_the_shore_fails_obstacles_at_that_site(tmp_path, capsys):
    sites = [SOUND[0], ("middle", (1800, 2200), (0, 90)), SOUND[2]]  # 400 m from the shore
    code, out, result, failing = _audit(mission(tmp_path, sites), tmp_path, capsys)
    assert code == 1
    assert failing["obstacles"] == ["middle"]
    assert "reaches land" in out


def test_two_sites_sending_the_boat_back_and_forth_fail_progress(tmp_path, capsys):
    sites = [
        ("west", (500, 1000), (90, 30)),
        ("back", (1800, 1000), (270, 210)),
        ("east", (3300, 1000), (90, 30)),
    ]
    code, out, result, failing = _audit(mission(tmp_path, sites), tmp_path, capsys)
    assert code == 1
    assert failing["progress"] == ["back", "west"]
    reasons = [f["reason"] for s in result["sites"] for f in s["progress_failures"]]
    assert any(r.startswith("cycle through") for r in reasons)


def _ring(centre, radius, n=8, spread=45):
    """Sites on a circle round the target, each heading for it first, then +-spread."""
    sites = []
    for k in range(n):
        a = 2 * math.pi * k / n
        x, y = centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a)
        b = (270.0 - math.degrees(a)) % 360.0  # compass bearing back to the centre
        headings = (b, (b - spread) % 360, (b + spread) % 360)
        sites.append((f"ring {k}", (round(x), round(y)), headings))
    return sites


# Open water, for the wind sweep: a row of sites along the route sending the boat east
# (or 45 deg either side of it), a row on each flank sending it back toward the route, a
# ring round the target and a site on it.
ROUTE = [
    *[(f"route {x}", (x, 1300), (90, 45, 135)) for x in (500, 1300, 2100, 2800)],
    *[(f"north {x}", (x, 2000), (135, 90, 180)) for x in (500, 1300, 2100, 2800)],
    *[(f"south {x}", (x, 600), (45, 90, 0)) for x in (500, 1300, 2100, 2800)],
    *_ring((3500, 1300), 350),
    ("target", (3500, 1300), (90, 45, 135)),
]
# its controller: no sheet under 25 deg (with less the sail's torque beats the rudder on
# every heading and the boat runs off downwind), the sweep's early end, the wind's estimate
# from stalls, a site margin that keeps a beat's tacks 200 m apart at a cell's edge, the
# slow check (a heading 30 deg off the wind is sailable, but the boat crawls along it)
# and the heading resumed on a return to the cell just left (a beat zigzags between two)
ROUTE_CONTROLLER = (
    "\n[controller]\nsheet_min_deg = 25.0\nsweep_stop = 0.7\nirons_memory_s = 600.0\n"
    "site_margin_m = 200.0\ncheck_slow = 0.4\nresume_heading = 1.0\n"
)


def test_wind_sweep_runs_the_engine_for_every_direction(tmp_path, capsys):
    path = mission(tmp_path, ROUTE, land=False)
    path.write_text(path.read_text() + ROUTE_CONTROLLER)
    code, out, err = run_cli(["audit", path, "--wind-step", "30", "--out", tmp_path / "a"], capsys)
    result = json.loads((tmp_path / "a" / "audit.json").read_text())
    # every wind on the grid, 3 speeds, from 4 start headings (the mission's is 90)
    assert len(result["sweep"]) == 12 * 3 * 4
    assert {r["wind_from_deg"] for r in result["sweep"]} == set(range(0, 360, 30))
    assert {r["start_heading_deg"] for r in result["sweep"]} == {0.0, 90.0, 180.0, 270.0}
    assert all(bool(r["cause"]) == (r["outcome"] != "reached") for r in result["sweep"])
    assert "deterministic runs reach the target" in out
    assert (tmp_path / "a" / "audit_wind_rose.png").is_file()
    sw = result["sweep_summary"]
    assert sw["runs"] == 144 and sw["speeds_mps"] == [0.25, 0.35, 0.45]
    assert "wind sweep speeds: 0.25, 0.35, 0.45 m/s (defaults" in out
    # head-to-wind starts stay in irons (no waves) and are excused, nothing else is
    excused = [r for r in result["sweep"] if r["excused"]]
    assert excused and all(r["cause"] == "in_irons" for r in excused)
    sites_ok = all(site["verdict"] == "pass" for site in result["sites"])
    assert code == (0 if sw["reached"] == sw["runs"] and sites_ok else 1)
    # each run has four ideal times: a 3 km beat in 0.25 m/s of wind gets about 7 hours
    beat = [r for r in result["sweep"] if r["wind_from_deg"] == 90 and r["wind_speed_mps"] == 0.25]
    assert all(25000 < r["horizon_s"] < 27000 for r in beat)
    # Every run arrives within four ideal times, dead upwind included (a beat of tacks 45
    # deg off the wind), and 30 deg either side of it, where the layout's first heading,
    # east, is sailable but slow: the slow check gives it up, and resuming keeps the
    # zigzag between the route's and a flank's cells on the headings that work. (Without
    # those two and with a 100 m margin, before: 120 of 144, those two winds failing;
    # with a 5 deg sheet after a stall and two hours a run, 75, and no beat arrived.)
    # (The static progress check, which follows each cell's first sailable heading and
    # knows no slow check, still sees cycles round the ring: that verdict is its own.)
    assert sw["reached"] == sw["runs"]
    assert all(r["outcome"] == "reached" for r in result["sweep"] if not r["excused"])


def test_sweep_speeds_come_from_the_campaign_and_are_named(tmp_path, capsys):
    path = mission(tmp_path, SOUND, land=False)
    (tmp_path / "c.toml").write_text(
        '[campaign]\nname = "c"\nmission = "mission.toml"\nscenarios = 4\nseed = 1\n'
        "horizon_s = 600.0\ndt_s = 0.1\nchunk_size = 64\nrecord_every_s = 5.0\n"
        "[wind]\nfrom_deg = [0.0, 360.0]\nspeed_mps = [0.5, 0.7]\n"
    )
    # (winds faster than the defaults: the runs are shorter; the horizon is in ideal times)
    args = ["audit", path, "--wind-step", "90", "--campaign", tmp_path / "c.toml"]
    code, out, err = run_cli([*args, "--out", tmp_path / "a"], capsys)
    result = json.loads((tmp_path / "a" / "audit.json").read_text())
    assert result["sweep_summary"]["speeds_mps"] == pytest.approx([0.5, 0.6, 0.7])
    assert f"wind sweep speeds: 0.5, 0.6, 0.7 m/s (campaign {tmp_path / 'c.toml'})" in out


def test_the_first_versions_lake_fails_the_progress_check_where_its_boats_fail(tmp_path, capsys):
    """The lake mission as the first version shipped it (tests/fixtures/lake_v1) passed
    every static check, yet its campaign loses boats on the banks; followed from the
    points where boats enter the cells, with 12 deg of steering error, heading 260 of
    "south" reaches the south bank for north-westerly winds. (Most of the campaign's
    failures are at the east bank, boats that start in irons and drift onto it: a
    dynamic cause, which the sweep and the causes table name.)"""
    fixture = Path(__file__).parent / "fixtures" / "lake_v1" / "mission.toml"
    code, out, result, failing = _audit(fixture, tmp_path, capsys)
    assert code == 1 and failing["progress"] == ["south"]
    south = next(s for s in result["sites"] if s["name"] == "south")
    reasons = [f["reason"] for f in south["progress_failures"]]
    assert any("heading 260 +-12 reaches land" in r for r in reasons), reasons


def test_bad_mission_is_exit_2(tmp_path, capsys):
    (tmp_path / "m.toml").write_text("")
    code, _, err = run_cli(["audit", tmp_path / "m.toml", "--no-sweep"], capsys)
    assert code == 2 and "is empty" in err


def test_the_region_a_site_holds_is_its_cell_widened_by_its_margin():
    # against a direct count: a boat holds site i where no point is the margin nearer
    import numpy as np
    from shapely import contains_xy
    from shapely.geometry import box

    from verify.missions.mission import held_region, voronoi_cells

    pts = np.random.default_rng(3).uniform(0.0, 1000.0, (25, 2))
    area = box(0.0, 0.0, 1000.0, 1000.0)
    x, y = np.meshgrid(np.linspace(1, 999, 300), np.linspace(1, 999, 300))
    d = np.hypot(x[..., None] - pts[:, 0], y[..., None] - pts[:, 1])  # [ny, nx, S]
    for i in (0, 7, 19):
        cell = voronoi_cells(pts, area)[i]
        assert held_region(pts, i, 0.0, area).symmetric_difference(cell).area < 1e-3 * cell.area
        for margin in (30.0, 150.0):
            region = held_region(pts, i, margin, area)
            held = d[..., i] - np.delete(d, i, axis=2).min(axis=2) < margin
            inside = contains_xy(region, x, y)
            # the polygon's chords cut its curved edges by well under a metre
            near_edge = (
                region.boundary.distance(
                    shapely.points(np.column_stack([x.ravel(), y.ravel()]))
                ).reshape(x.shape)
                < 1.0
            )
            assert np.array_equal(held[~near_edge], inside[~near_edge])
            assert held.sum() > (d[..., i] == d.min(axis=2)).sum()  # wider than the cell


@pytest.mark.parametrize("margin, lands", [(300.0, False), (600.0, True)])
def test_a_wide_margin_that_holds_a_heading_onto_the_shore_fails_obstacles(
    tmp_path, capsys, margin, lands
):
    # "north" steers 0 (toward the shore at y = 2600); its cell ends at y = 2150, where
    # "flank" takes over, but a boat keeps "north" until flank's point is the margin
    # nearer: with 300 m at y = 2300, with 600 m never (north of flank the difference
    # stays 500 m), so the boat sails onto the shore
    sites = [*SOUND[:3], ("north", (1500, 1900), (0, 270)), ("flank", (1500, 2400), (90, 270))]
    path = mission(tmp_path, sites)
    text = path.read_text().replace(
        "headings_deg = [0.0, 270.0]", f"headings_deg = [0.0, 270.0]\nmargin_m = {margin}"
    )
    path.write_text(text)
    code, out, result, failing = _audit(path, tmp_path, capsys)
    assert ("north" in failing["obstacles"]) == lands, out
