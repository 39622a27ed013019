"""Each designed site's own margin (`verify.design.layout.Margins`) against a brute-force
check of what the margin promises: from every water node a boat can be at while it holds
the site (not a sample), along each heading of its list within the steering error, in
fine steps and with exact distances to every reference point, no point near land outside
the cell itself comes before the boat leaves the site."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from model.angles import bearing_to_math
from tests.campaign_files import ROOT
from verify.design import layout as L
from verify.missions.mission import compile_mission, load_mission

TINY = ROOT / "tests" / "fixtures" / "tiny_designed" / "mission.toml"


@pytest.fixture(scope="module")
def tiny():
    cm = compile_mission(load_mission(TINY))
    return cm, L.Margins(cm, cm.points, L.clearance(cm))


def _breaks(cm, i, headings, margin) -> bool:
    """Whether some boat holding site i with this margin comes near land outside its cell."""
    clear, m, pts = L.clearance(cm), cm.mission, cm.points
    tree, edge = cKDTree(pts), m.hull_margin_m + clear.res
    xs, ys = clear.xy()

    def held(x, y):
        d, _ = tree.query(np.column_stack([x.ravel(), y.ravel()]))
        return (np.hypot(x.ravel() - pts[i, 0], y.ravel() - pts[i, 1]) - d < margin).reshape(
            x.shape
        )

    ok = held(xs, ys) & (clear.values > edge)
    sx, sy = xs[ok], ys[ok]
    reach = float(np.max(np.hypot(sx - pts[i, 0], sy - pts[i, 1]))) + clear.res
    steps = np.arange(0.0, 2.0 * reach, 0.25 * clear.res)
    for h in headings:
        for e in (-L.STEERING_ERROR_DEG, 0.0, L.STEERING_ERROR_DEG):
            th = bearing_to_math(h + e)
            qx, qy = sx[:, None] + math.cos(th) * steps, sy[:, None] + math.sin(th) * steps
            out = np.hypot(qx - m.target[0], qy - m.target[1]) <= m.target_radius_m
            before = np.cumprod(held(qx, qy) & ~out, axis=1).astype(bool)
            owner = tree.query(np.column_stack([qx.ravel(), qy.ravel()]))[1].reshape(qx.shape)
            if np.any(before & (clear.at(qx, qy) <= edge) & (owner != i)):
                return True
    return False


def test_designed_sites_get_margins_of_every_width(tiny):
    cm, g = tiny
    got = {g.widest(i, s.headings_deg) for i, s in enumerate(cm.mission.sites)}
    # open water and shore alike in the small bay: not one width for all
    assert len(got) >= 3 and min(got) == L.MARGINS_M[0]


@pytest.mark.parametrize("i", [0, 24])
def test_a_site_margin_keeps_its_boats_off_land(tiny, i):
    cm, g = tiny
    heads = cm.mission.sites[i].headings_deg
    w = g.widest(i, heads)
    assert w > L.MARGINS_M[0]  # a margin wider than the narrowest, and sound:
    assert not _breaks(cm, i, heads, w)


def test_the_next_wider_margin_would_take_boats_near_land(tiny):
    # the site of the bay's west end: 80 m, and 150 m would carry a boat onto the shore
    # (the check is conservative elsewhere: it may refuse a margin the brute force allows)
    cm, g = tiny
    heads = cm.mission.sites[0].headings_deg
    w = g.widest(0, heads)
    assert _breaks(cm, 0, heads, min(v for v in L.MARGINS_M if v > w))


def test_mission_margins_writes_the_mission_with_each_sites_margin(tiny, tmp_path, capsys):
    from tests.clirun import run_cli

    cm, g = tiny
    out = tmp_path / "elsewhere" / "mission.toml"
    code, stdout, err = run_cli(["mission", "margins", TINY, "--out", out], capsys)
    assert code == 0, err
    assert f"{len(cm.points)} sites" in stdout
    again = load_mission(out)  # an ordinary mission file, its land file copied beside it
    want = [g.widest(i, s.headings_deg) for i, s in enumerate(cm.mission.sites)]
    assert [s.margin_m for s in again.sites] == want
    assert [s.headings_deg for s in again.sites] == [s.headings_deg for s in cm.mission.sites]
    assert TINY.read_text().split("\n")[0] in out.read_text()  # comments kept
    # run again on its own output: the margins are replaced, not added
    code, _, err = run_cli(["mission", "margins", out, "--out", out, "--cap", "40"], capsys)
    assert code == 0, err
    assert [s.margin_m for s in load_mission(out).sites] == [min(w, 40.0) for w in want]
