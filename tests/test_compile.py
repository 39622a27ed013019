"""The compile: clearance rasters against shapely's exact distance, cells against the
controller's own site lookup, the projection, and GSHHG extraction."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from clirun import run_cli as run
from pyproj import Geod
from test_missions import ROOT, TINY

from model.angles import bearing_to_math
from model.controller import nearest_site
from verify.errors import InputError
from verify.missions.geography import Projection, extract_land
from verify.missions.mission import compile_mission, load_mission
from verify.missions.raster import bilinear

BREST = ROOT / "campaigns" / "brest_gulf_paper" / "mission.toml"


@pytest.fixture(scope="module")
def brest():
    return compile_mission(load_mission(BREST))


@pytest.fixture(scope="module")
def tiny():
    return compile_mission(load_mission(TINY / "mission.toml"))


def _check_raster(cm, raster, geom, sign, n=5000, seed=0):
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = cm.mission.area.bounds
    x, y = rng.uniform(minx, maxx, n), rng.uniform(miny, maxy, n)
    exact = sign * np.array(
        [geom.boundary.distance(shapely.Point(p)) for p in zip(x, y, strict=True)]
    )
    exact *= np.where(shapely.contains_xy(geom, x, y), -1.0, 1.0)
    r = jax.tree.map(jnp.asarray, raster)
    got = np.asarray(
        jax.jit(jax.vmap(bilinear, in_axes=(None, 0, 0)))(r, jnp.asarray(x), jnp.asarray(y))
    )
    err = np.abs(got - exact)
    diagonal = math.sqrt(2.0) * float(raster.res)
    assert err.max() <= diagonal, (err.max(), diagonal)
    return err


@pytest.mark.parametrize("which", ["brest", "tiny"])
def test_land_raster_matches_exact_distance(which, request):
    cm = request.getfixturevalue(which)
    err = _check_raster(cm, cm.land_sdf, cm.mission.land, 1.0)
    assert np.median(err) < 0.1 * float(cm.land_sdf.res)  # and is usually far better


def test_area_raster_is_positive_inside(tiny):
    _check_raster(tiny, tiny.area_sdf, tiny.mission.area, -1.0, n=2000)


def test_brest_raster_is_small(brest):
    assert brest.land_sdf.values.nbytes < 50e6
    assert brest.land_sdf.values.dtype == np.float32


def test_cells_agree_with_the_controller_lookup(brest):
    # The cells drawn in reports are exactly where the controller's nearest-site rule puts
    # the boat.
    rng = np.random.default_rng(1)
    minx, miny, maxx, maxy = brest.mission.area.bounds
    pts = rng.uniform((minx, miny), (maxx, maxy), (3000, 2))
    pts = pts[shapely.contains_xy(brest.mission.area, pts[:, 0], pts[:, 1])]
    site = np.asarray(
        jax.vmap(nearest_site, in_axes=(0, 0, None))(
            pts[:, 0], pts[:, 1], jnp.asarray(brest.points)
        )
    )
    for p, s in zip(pts, site, strict=True):
        assert brest.cells[s].covers(shapely.Point(p))
    assert sum(c.area for c in brest.cells) == pytest.approx(brest.mission.area.area, rel=1e-9)
    for i, c in enumerate(brest.cells):
        assert c.covers(shapely.Point(brest.points[i]))


def test_heading_tables(tiny):
    assert tiny.headings.shape == (3, 2) and list(tiny.counts) == [2, 2, 2]
    assert tiny.headings[0, 0] == pytest.approx(bearing_to_math(70.0))
    assert tiny.headings[1, 0] == pytest.approx(0.0)  # bearing 90 = east


def test_projection_distances_are_geodesic():
    proj = Projection(-4.56, 48.35)
    geod = Geod(ellps="WGS84")
    for lon, lat in [(-4.45, 48.30), (-4.70, 48.40), (-4.56, 48.25)]:
        x, y = proj.to_local(lon, lat)
        _, _, d = geod.inv(-4.56, 48.35, lon, lat)
        assert math.hypot(x, y) == pytest.approx(d, rel=1e-9)  # exact from the origin
        assert proj.to_geo(x, y) == pytest.approx((lon, lat), abs=1e-10)
    # north is +y and east is +x
    assert proj.to_local(-4.56, 48.36)[1] > 1000 and proj.to_local(-4.55, 48.35)[0] > 700


def _fake_gshhg(folder):
    """Two GSHHG polygons in the files' own format: a land square and a lake (level 2)."""
    land = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]], dtype="<f4")
    lake = np.array([[0.5, 0.5], [1, 0.5], [1, 1], [0.5, 0.5]], dtype="<f4")
    (folder / "gshhs_f.dat").write_bytes(land.tobytes() + lake.tobytes())
    meta = [
        f"1 44000 5 0.0 2.0 0 {land.nbytes} 0",
        f"2 3000 4 0.5 1.0 {land.nbytes} {lake.nbytes} 1",
    ]
    (folder / "gshhsmeta_f.dat").write_text("\n".join(meta) + "\n")


def test_extract_land_reads_and_clips_gshhg(tmp_path):
    _fake_gshhg(tmp_path)
    land = extract_land((1.0, -1.0, 3.0, 1.5), folder=tmp_path)
    assert land.area == pytest.approx(1.0 * 1.5)  # x in [1, 2], y in [0, 1.5]
    assert shapely.box(1, 0, 2, 1.5).equals(land.geoms[0].normalize()) or land.equals(
        shapely.box(1, 0, 2, 1.5)
    )
    assert extract_land((5.0, 5.0, 6.0, 6.0), folder=tmp_path).is_empty


def test_map_extract_command(tmp_path, capsys, monkeypatch):
    _fake_gshhg(tmp_path)
    monkeypatch.setattr("verify.missions.geography.gshhg_dir", lambda: tmp_path)
    out = tmp_path / "land.geojson"
    code, text, err = run(["map", "extract", "--bbox=1,-1,3,1.5", "--out", out], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 1
    code, _, err = run(
        ["map", "extract", "--bbox=3,1,2,2", "--out", tmp_path / "x.geojson"], capsys
    )
    assert code == 2 and "--bbox" in err and not (tmp_path / "x.geojson").exists()


def test_map_extract_without_the_extra_says_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    code, _, err = run(
        ["map", "extract", "--bbox=1,1,2,2", "--out", tmp_path / "l.geojson"], capsys
    )
    assert code == 2
    assert "sailverify[maps]" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(InputError):
        extract_land((1, 1, 2, 2))
