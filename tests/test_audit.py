"""The audit: seeded defects are found and named, a sound mission passes."""

import json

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
# comes from the east, tacks 30 degrees either side of it.
SOUND = [
    ("west", (500, 1300), (90, 60, 120)),
    ("middle", (1800, 1300), (90, 120, 60)),
    ("east", (3300, 1300), (90, 60, 120)),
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


def test_wind_sweep_runs_the_engine_for_every_direction(tmp_path, capsys):
    path = mission(tmp_path, SOUND, land=False)
    code, out, err = run_cli(["audit", path, "--wind-step", "30", "--out", tmp_path / "a"], capsys)
    result = json.loads((tmp_path / "a" / "audit.json").read_text())
    assert len(result["sweep"]) == 12 * 3
    assert {r["wind_from_deg"] for r in result["sweep"]} == set(range(0, 360, 30))
    assert "deterministic runs reach the target" in out
    assert (tmp_path / "a" / "audit_wind_rose.png").is_file()
    assert code == (0 if result["sweep_summary"]["reached"] == 36 else 1)


def test_bad_mission_is_exit_2(tmp_path, capsys):
    (tmp_path / "m.toml").write_text("")
    code, _, err = run_cli(["audit", tmp_path / "m.toml", "--no-sweep"], capsys)
    assert code == 2 and "is empty" in err
