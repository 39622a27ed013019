"""Exact clearance near the shore: the engine's own check against shapely's exact
distance on 100,000 points near the coast of each mission, in float32."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from test_missions import ROOT, TINY

from model.boat import BoatState
from verify.engine import simulate as E
from verify.missions.mission import compile_mission, load_mission
from verify.missions.shore import TooDetailed, boundary_segments, build_shore_table

BREST = ROOT / "campaigns" / "brest_gulf_paper" / "mission.toml"
LAKE = ROOT / "campaigns" / "lake_tycolo_paper" / "mission.toml"


def _near_boundary(geom, n, band_m, rng, within=None):
    """n points within band_m of the boundary of geom, uniform along its length (only the
    boundary's segments that start inside ``within``, if given)."""
    segs = boundary_segments(geom)
    if within is not None:
        segs = segs[shapely.contains_xy(within, segs[:, 0], segs[:, 1])]
    length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    k = rng.choice(len(segs), n, p=length / length.sum())
    t = rng.uniform(0.0, 1.0, n)
    x = segs[k, 0] + t * (segs[k, 2] - segs[k, 0]) + rng.uniform(-band_m, band_m, n)
    y = segs[k, 1] + t * (segs[k, 3] - segs[k, 1]) + rng.uniform(-band_m, band_m, n)
    return x, y


def _exact(geom, x, y):
    """Signed distance to the boundary of geom, > 0 outside (shapely, float64)."""
    d = shapely.distance(shapely.points(x, y), geom.boundary)
    return np.where(shapely.contains_xy(geom, x, y), -d, d)


def _engine_check(cm, x, y):
    ctx = E.make_context(cm, 0.1, 10, jnp.float32)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    zero = jnp.zeros(len(x), jnp.float32)
    boat = BoatState(f32(x), f32(y), zero, zero, zero)
    outcome, clearance = jax.jit(jax.vmap(E._check, in_axes=(0, None)))(boat, ctx.checks)
    return np.asarray(outcome), np.asarray(clearance, np.float64)


@pytest.mark.parametrize(
    "path", [BREST, TINY / "mission.toml", LAKE], ids=["brest", "tiny", "lake"]
)
def test_clearance_is_exact_near_the_shore(path):
    cm = compile_mission(load_mission(path))
    m = cm.mission
    rng = np.random.default_rng(7)
    band = 2.0 * float(cm.land_sdf.res)  # well inside the exact band (3 cells)
    x, y = _near_boundary(m.land, 150_000, band, rng, within=m.area)
    keep = shapely.contains_xy(m.area, x, y) & (
        shapely.distance(shapely.points(x, y), m.area.boundary) > band + 10.0
    )
    x, y = x[keep][:100_000], y[keep][:100_000]
    assert len(x) == 100_000
    true = _exact(m.land, x, y)
    outcome, got = _engine_check(cm, x, y)
    err = np.abs(got - true)
    assert err.max() < 0.1, (err.max(), x[np.argmax(err)], y[np.argmax(err)])
    # the verdict: collision exactly when the true clearance is at or below the margin
    # (points within float32's resolution of the margin itself are left out)
    decided = np.abs(true - m.hull_margin_m) > 0.01
    collide = outcome == E.COLLISION
    assert np.array_equal(collide[decided], (true <= m.hull_margin_m)[decided])
    assert collide.sum() > 1000 and (~collide).sum() > 1000


def test_area_edge_is_exact():
    cm = compile_mission(load_mission(TINY / "mission.toml"))
    m = cm.mission
    rng = np.random.default_rng(3)
    x, y = _near_boundary(m.area, 20_000, 2.0 * float(cm.area_sdf.res), rng)
    far = shapely.distance(shapely.points(x, y), m.land.boundary) > 4.0 * float(cm.land_sdf.res)
    x, y = x[far], y[far]
    true_inside = -_exact(m.area, x, y)
    outcome, _ = _engine_check(cm, x, y)
    decided = np.abs(true_inside) > 0.01
    escaped = outcome == E.ESCAPED
    assert np.array_equal(escaped[decided], (true_inside < 0.0)[decided])


def test_a_coast_too_detailed_for_the_table_is_refused_with_a_resolution():
    # a saw-tooth coast: 60 vertices per 25 m cell
    xs = np.linspace(0.0, 200.0, 481)
    teeth = np.column_stack([xs, np.where(np.arange(481) % 2 == 0, 0.0, 0.3)])
    land = shapely.Polygon(np.vstack([teeth, [[200.0, -50.0], [0.0, -50.0]]]))
    area = shapely.box(-100.0, -100.0, 300.0, 200.0)
    from verify.missions.raster import build_raster

    land_sdf = build_raster(land, area.bounds, 25.0)
    area_sdf = build_raster(area, area.bounds, 25.0, sign=-1.0)
    with pytest.raises(TooDetailed, match=r"use resolution_m = [0-9.]+ or finer"):
        build_shore_table(land, area, land_sdf, area_sdf)


def test_a_too_detailed_coast_is_one_line_from_the_command(tmp_path, capsys):
    from campaign_files import write_mission
    from clirun import run_cli

    xs = np.linspace(0.0, 1000.0, 2401)  # a tooth every 0.4 m along 1 km of shore
    teeth = [[float(x), 2000.0 + (0.3 if k % 2 else 0.0)] for k, x in enumerate(xs)]
    land = {
        "type": "Polygon",
        "coordinates": [teeth + [[1000.0, 3000.0], [0.0, 3000.0], teeth[0]]],
    }
    path = write_mission(
        tmp_path,
        "saw",
        start=(500, 500),
        target=(500, 1500),
        sites=[("a", (500, 500), (0, 90)), ("b", (500, 1500), (0, 270))],
        start_heading=0.0,
        land=land,
    )
    code, out, err = run_cli(["mission", "check", path], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "map.resolution_m" in lines[0] and "use resolution_m = " in lines[0]
