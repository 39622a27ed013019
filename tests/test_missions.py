"""Mission files: shipped missions are valid, every bad input gives one clear line, exit 2."""

import json
import shutil
from pathlib import Path

import pytest
from clirun import run_cli as run

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [
    ROOT / "campaigns" / "brest_gulf_paper" / "mission.toml",
    ROOT / "campaigns" / "lake_tycolo_paper" / "mission.toml",
    ROOT / "campaigns" / "tiny" / "mission.toml",
]
TINY = ROOT / "campaigns" / "tiny"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.parent.name)
def test_shipped_missions_pass_check(path, capsys):
    code, out, err = run(["mission", "check", path], capsys)
    assert code == 0, err
    assert "valid" in out and err == ""


def test_mission_show_draws_the_map(tmp_path, capsys):
    out = tmp_path / "map.png"
    code, text, err = run(["mission", "show", TINY / "mission.toml", "--out", out], capsys)
    assert code == 0, err
    assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size > 30_000


def _bad_mission(tmp_path, edit=None, text=None, land=None):
    """The tiny mission, copied, with one change: a text edit, a whole text, or a land file."""
    shutil.copy(TINY / "island.geojson", tmp_path / "island.geojson")
    src = (TINY / "mission.toml").read_text() if text is None else text
    if edit is not None:
        old, new = edit
        assert old in src, old
        src = src.replace(old, new, 1)
    path = tmp_path / "mission.toml"
    path.write_text(src) if isinstance(src, str) else path.write_bytes(src)
    if land is not None:
        (tmp_path / "island.geojson").write_text(land)
    return path


SITE0 = 'name = "west"\npoint = [300.0, 650.0]\nheadings_deg = [70.0, 140.0]'
BAD_CASES = {
    "empty file": (dict(text=""), "file", "is empty"),
    "binary file": (dict(text=b"\x00\x01\x02PK\x03"), "file", "binary"),
    "toml syntax": (dict(edit=("radius_m = 60.0", "radius_m = = 60")), "line 23", "TOML syntax"),
    "missing key": (dict(edit=("radius_m = 60.0", "")), "target.radius_m", "missing"),
    "misspelt key": (
        dict(edit=("headings_deg = [70.0, 140.0]", "heading_deg = [70.0, 140.0]")),
        "sites[0].heading_deg",
        "did you mean 'headings_deg'",
    ),
    "misspelt table": (dict(edit=("[target]", "[targte]")), "targte", "did you mean 'target'"),
    "wrong type": (
        dict(edit=("radius_m = 60.0", 'radius_m = "60"')),
        "target.radius_m",
        "expected a number, got a string",
    ),
    "nan": (dict(edit=("radius_m = 60.0", "radius_m = nan")), "target.radius_m", "finite"),
    "infinity": (
        dict(edit=("point = [300.0, 650.0]", "point = [inf, 650.0]")),
        "sites[0].point[0]",
        "finite",
    ),
    "one heading": (
        dict(edit=("headings_deg = [70.0, 140.0]", "headings_deg = [70.0]")),
        "sites[0].headings_deg",
        "at least 2 headings",
    ),
    "negative site margin": (
        dict(edit=("headings_deg = [70.0, 140.0]", "headings_deg = [70.0, 140.0]\nmargin_m = -5")),
        "sites[0].margin_m",
        "must be >= 0",
    ),
    "duplicate points": (
        dict(edit=("point = [1650.0, 700.0]", "point = [300.0, 650.0]")),
        "sites[2].point",
        "same reference point as site 'west'",
    ),
    "site on land": (
        dict(edit=("point = [1000.0, 950.0]", "point = [1000.0, 500.0]")),
        "sites[1].point",
        "on land",
    ),
    "start on land": (
        dict(edit=("point = [200.0, 600.0]", "point = [1000.0, 480.0]")),
        "start.point",
        "on land",
    ),
    "start outside": (
        dict(edit=("point = [200.0, 600.0]", "point = [-50.0, 600.0]")),
        "start.point",
        "outside the operating area",
    ),
    "target outside": (
        dict(edit=("point = [1800.0, 700.0]", "point = [2500.0, 700.0]")),
        "target.point",
        "outside the operating area",
    ),
    "site outside": (
        dict(edit=("point = [1650.0, 700.0]", "point = [1650.0, 1300.0]")),
        "sites[2].point",
        "outside the operating area",
    ),
    "radius zero": (
        dict(edit=("radius_m = 60.0", "radius_m = 0.0")),
        "target.radius_m",
        "must be > 0",
    ),
    "radius negative": (
        dict(edit=("radius_m = 60.0", "radius_m = -5")),
        "target.radius_m",
        "must be > 0",
    ),
    "geojson missing": (
        dict(edit=('land = "island.geojson"', 'land = "nowhere.geojson"')),
        "map.land",
        "file not found",
    ),
    "geojson unreadable": (dict(land="{not json"), "map.land", "not valid JSON"),
    "geojson not polygons": (
        dict(land=json.dumps({"type": "LineString", "coordinates": [[0, 0], [1, 1]]})),
        "geometry",
        "expected a Polygon or MultiPolygon, got LineString",
    ),
    "geojson bad coordinates": (
        dict(land=json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [1]]]})),
        "geometry",
        "malformed coordinates",
    ),
    "unknown frame": (
        dict(edit=('frame = "local"', 'frame = "lokal"')),
        "mission.frame",
        "did you mean 'local'",
    ),
    "no sites": (
        dict(text=(TINY / "mission.toml").read_text().split("[[sites]]")[0]),
        "sites",
        "input to `sailverify design` only",
    ),
    "bad controller value": (
        dict(edit=("[start]", "[controller]\ncheck_window_s = -1\n\n[start]")),
        "controller.check_window_s",
        "must be > 0",
    ),
    "switch neither on nor off": (
        dict(edit=("[start]", "[controller]\nresume_heading = 0.5\n\n[start]")),
        "controller.resume_heading",
        "must be 0 (off) or 1 (on), got 0.5",
    ),
    "a level not offered": (
        dict(edit=("[start]", "[controller]\nirons_tack = 1.5\n\n[start]")),
        "controller.irons_tack",
        "must be one of 0, 1, 2, got 1.5",
    ),
    "unknown controller key": (
        dict(edit=("[start]", "[controller]\ngain = 2\n\n[start]")),
        "controller.gain",
        "unknown key",
    ),
}


@pytest.mark.parametrize("case", list(BAD_CASES), ids=list(BAD_CASES))
def test_bad_mission_gives_one_line_and_exit_2(case, tmp_path, capsys):
    kwargs, field, message = BAD_CASES[case]
    path = _bad_mission(tmp_path, **kwargs)
    for command in (
        ["mission", "check", path],
        ["mission", "show", path, "--out", tmp_path / "m.png"],
    ):
        code, out, err = run(command, capsys)
        assert code == 2, (case, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith("sailverify: error: "), lines[0]
        assert f": {field}: " in lines[0], lines[0]
        assert message in lines[0], lines[0]
        assert "Traceback" not in err
        assert not (tmp_path / "m.png").exists()  # nothing written


def test_self_intersecting_land_is_repaired_with_a_warning(tmp_path, capsys):
    bowtie = {
        "type": "Polygon",
        "coordinates": [[[800, 300], [1200, 700], [1200, 300], [800, 700], [800, 300]]],
    }
    path = _bad_mission(tmp_path, land=json.dumps(bowtie))
    code, out, err = run(["mission", "check", path], capsys)
    assert code == 0
    assert (
        err.startswith("sailverify: warning: ")
        and "make_valid" in err
        and "Self-intersection" in err
    )


def test_brest_gulf_sites_have_headings_more_than_60_degrees_apart():
    from verify.missions.mission import load_mission

    m = load_mission(SHIPPED[0])
    assert len(m.sites) == 6
    for s in m.sites:
        a, b = s.headings_deg[:2]
        assert abs((a - b + 180.0) % 360.0 - 180.0) > 60.0, s.name
