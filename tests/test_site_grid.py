"""The site lookup's grid of candidates: the same site as the full search, always."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from campaign_files import ROOT, write_mission

from model.controller import make_lookup, nearest_in_grid, nearest_site
from verify.missions import mission as M
from verify.missions.site_grid import MAX_CANDIDATES, site_grid

full = jax.jit(jax.vmap(nearest_site, in_axes=(0, 0, None)))
grid = jax.jit(jax.vmap(nearest_in_grid, in_axes=(0, 0, None, None, None)))


def _both(points, bounds, x, y, dtype=jnp.float32):
    g = site_grid(points, bounds)
    assert g is not None and g.candidates.shape[-1] <= len(points) // 2
    lk = make_lookup(points, np.zeros((len(points), 2)), [2] * len(points), dtype, g)
    x, y = jnp.asarray(x, dtype), jnp.asarray(y, dtype)
    found = grid(x, y, lk.points, lk.near, lk.near_grid)
    return np.asarray(full(x, y, lk.points)), np.asarray(found)


@pytest.mark.parametrize("mission", ["brest_gulf", "lake_tycolo"])
def test_the_grid_finds_the_site_the_full_search_finds(mission):
    cm = M.compile_mission(M.load_mission(ROOT / "campaigns" / mission / "mission.toml"))
    pts, b = cm.points, cm.mission.area.bounds
    rng = np.random.default_rng(1)
    n = 100_000
    # all over the area and beyond it, on the cells' edges (midway between two sites,
    # plus a millimetre), and far off the grid (its edge squares; they hold out to ten
    # times the area's size, and a boat leaving the area ends its run there)
    i, j = rng.integers(0, len(pts), (2, n))
    edge = 0.5 * (pts[i] + pts[j]) + rng.normal(0.0, 1e-3, (n, 2))
    side = max(b[2] - b[0], b[3] - b[1])
    pad = 0.2 * side
    far_x = [b[2] + 9 * side, b[0] - 9 * side, 0.5 * (b[0] + b[2]), b[2] + 3 * side]
    far_y = [b[1] - 9 * side, b[3] + 5 * side, b[1] - 9 * side, b[3] + 9 * side]
    x = np.r_[rng.uniform(b[0] - pad, b[2] + pad, n), edge[:, 0], far_x]
    y = np.r_[rng.uniform(b[1] - pad, b[3] + pad, n), edge[:, 1], far_y]
    for dtype in (jnp.float32, jnp.float64):
        a, g = _both(pts, b, x, y, dtype)
        np.testing.assert_array_equal(a, g)
    # a real reduction: a few candidates instead of every site
    assert cm.site_grid.candidates.shape[-1] <= MAX_CANDIDATES < len(pts)


def test_ties_go_to_the_lower_index_as_in_the_full_search():
    # a lattice of sites 100 m apart, queried exactly on its cells' edges and corners,
    # where two or four sites are at the same distance (exact in float32)
    xs, ys = np.meshgrid(np.arange(6) * 100.0, np.arange(5) * 100.0)
    pts = np.c_[xs.ravel(), ys.ravel()][np.random.default_rng(2).permutation(30)]
    qx, qy = np.meshgrid(np.arange(0, 501, 25.0), np.arange(0, 401, 25.0))
    a, g = _both(pts, (0.0, 0.0, 500.0, 400.0), qx.ravel(), qy.ravel())
    np.testing.assert_array_equal(a, g)
    # at (50, 50) the four sites round it tie: the lowest index of the four wins
    k = np.flatnonzero((qx.ravel() == 50.0) & (qy.ravel() == 50.0))[0]
    four = [i for i, p in enumerate(pts) if abs(p[0] - 50) == 50 and abs(p[1] - 50) == 50]
    assert len(four) == 4 and g[k] == min(four)


def test_few_sites_need_no_grid_and_a_stale_grid_is_refused():
    pts = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
    assert site_grid(pts, (0, 0, 100, 100)) is None
    many = np.random.default_rng(3).uniform(0, 1000, (20, 2))
    g = site_grid(many, (0, 0, 1000, 1000))
    with pytest.raises(ValueError, match="other reference points"):
        make_lookup(many + 1.0, np.zeros((20, 2)), [2] * 20, jnp.float32, g)


def test_a_campaign_gives_the_same_table_with_and_without_the_grid(tmp_path, monkeypatch):
    from verify.engine.campaign import load_campaign
    from verify.engine.results import read_scenarios
    from verify.engine.runner import run_campaign

    # 20 sites over a 3 km square, headings toward the target (2500, 2500) and beside it
    rng = np.random.default_rng(4)
    sites = []
    for k, (x, y) in enumerate(rng.uniform(200, 2800, (20, 2)).round()):
        b = np.degrees(np.arctan2(2500 - x, 2500 - y)) % 360
        sites.append((f"s{k}", (x, y), (round(b), round(b + 50) % 360, round(b - 50) % 360)))
    write_mission(
        tmp_path, "grid", start=(500, 500), target=(2500, 2500), sites=sites, start_heading=45
    )
    (tmp_path / "campaign.toml").write_text(
        '[campaign]\nname = "grid"\nmission = "mission.toml"\nscenarios = 32\nseed = 5\n'
        "horizon_s = 900.0\ndt_s = 0.1\nchunk_size = 32\nrecord_every_s = 10.0\n"
        "[wind]\nfrom_deg = [0.0, 360.0]\nspeed_mps = [0.25, 0.45]\n"
        "[gps]\nsigma_m = [0.5, 3.0]\n"
    )
    c = load_campaign(tmp_path / "campaign.toml")
    assert M.compile_mission(c.mission).site_grid is not None
    run_campaign(c, tmp_path / "grid", quiet=True)
    monkeypatch.setattr(M, "site_grid", lambda points, bounds: None)
    assert M.compile_mission(c.mission).site_grid is None
    run_campaign(c, tmp_path / "full", quiet=True)
    a, b = read_scenarios(tmp_path / "grid"), read_scenarios(tmp_path / "full")
    assert a["site_changes"].sum() > 32  # the boats do cross cells
    cols = [k for k in a.columns if k not in ("engine_s",)]
    assert a[cols].equals(b[cols])


def _layouts():
    rng = np.random.default_rng(6)
    lattice = np.stack(np.meshgrid(np.arange(10) * 100.0, np.arange(10) * 100.0), -1)
    return {
        "in a row": np.c_[np.arange(12) * 100.0, np.zeros(12)],
        "on a diagonal": np.c_[np.arange(12) * 100.0, np.arange(12) * 100.0],
        # with the cells extended 100,000 km, GEOS failed on this one
        "two close rows": np.r_[
            np.c_[np.arange(10) * 50.0, np.zeros(10)],
            np.c_[np.arange(10) * 50.0, np.full(10, 30.0)],
        ],
        "a cluster and one far": np.r_[rng.normal(0, 5, (30, 2)), [[5000.0, 5000.0]]],
        "a lattice": lattice.reshape(-1, 2),
        "200 over 40 km": rng.uniform(-2e4, 2e4, (200, 2)),
    }


@pytest.mark.parametrize("name", list(_layouts()))
def test_awkward_layouts_get_a_right_grid_or_none(name):
    pts = _layouts()[name]
    b = (*(pts.min(0) - 100.0), *(pts.max(0) + 100.0))
    g = site_grid(pts, b)
    if g is None:  # the full search serves: nothing to check but that it did not fail
        return
    assert g.candidates.shape[-1] <= len(pts) // 2
    rng = np.random.default_rng(7)
    span = 3.0 * max(b[2] - b[0], b[3] - b[1])
    x, y = rng.uniform(b[0] - span, b[2] + span, (2, 50_000))
    a, found = _both(pts, b, x, y)
    np.testing.assert_array_equal(a, found)
