"""The ideal time to the target: a bound no run beats, on a route through the water."""

import numpy as np
import shapely
from campaign_files import tiny_campaign, write_mission

from verify.engine.campaign import load_campaign
from verify.engine.ideal import Polar, ideal_times, water_route
from verify.engine.results import read_scenarios
from verify.engine.runner import run_campaign
from verify.missions.mission import compile_mission, load_mission


def test_no_arrival_beats_its_ideal_time(tmp_path):
    """Steady winds (no gusts, no shifts, no waves): every arrival of the tiny bay's
    campaign takes at least its ideal time, and the bound is not idle (the fastest
    arrivals come within a factor 2 of it)."""
    steady = [
        ("shift_sigma_deg = [0.0, 10.0]", "shift_sigma_deg = 0.0"),
        ("gust_sigma_mps = [0.0, 0.05]", "gust_sigma_mps = 0.0"),
        ("p11 = [0.0, 200.0]", "p11 = 0.0"),
    ]
    c = tiny_campaign(tmp_path / "c", steady)
    run_campaign(load_campaign(c, scenarios=128, chunk_size=128), tmp_path / "out", quiet=True)
    df = read_scenarios(tmp_path / "out")
    arrived = df[df["outcome"] == "reached"]
    assert len(arrived) >= 15  # 19 of 128 with the controller of this commit
    ratio = arrived["end_time_s"] / arrived["ideal_time_s"]
    assert ratio.min() >= 1.0, arrived.loc[ratio.idxmin()].to_dict()
    assert ratio.min() < 2.0


def test_the_route_goes_round_the_land(tmp_path):
    """Open water: the route is the straight line. A shore in the way: the route keeps
    clear of it and is longer."""
    start, target = (500, 1500), (3500, 1500)
    sites = [("a", start, (90, 60)), ("b", target, (270, 240))]
    m = write_mission(
        tmp_path / "open",
        "open",
        start=start,
        target=target,
        sites=sites,
        start_heading=90,
        area="0.0, 0.0, 4000.0, 3000.0",
    )
    route = water_route(compile_mission(load_mission(m)))
    length = np.hypot(*np.diff(route, axis=0).T).sum()
    assert abs(length - 3000.0) < 1.0
    # a peninsula from the north shore down to y = 1000 between start and target
    wall = {
        "type": "Polygon",
        "coordinates": [[[1900, 1000], [2100, 1000], [2100, 3000], [1900, 3000], [1900, 1000]]],
    }
    m = write_mission(
        tmp_path / "wall",
        "wall",
        start=start,
        target=target,
        sites=sites,
        start_heading=90,
        area="0.0, 0.0, 4000.0, 3000.0",
        land=wall,
    )
    cm = compile_mission(load_mission(m))
    route = water_route(cm)
    line = shapely.LineString(route)
    assert line.distance(shapely.Polygon(wall["coordinates"][0])) > 0.0
    assert min(route[:, 1]) < 1000.0 and line.length > 3000.0


def test_a_head_wind_takes_longer_than_a_beam_reach(tmp_path):
    c = tiny_campaign(tmp_path / "c")
    cm = compile_mission(load_campaign(c).mission)
    route, polar = water_route(cm), Polar(cm.mission)
    d = route[-1] - route[0]
    course = np.degrees(np.arctan2(d[0], d[1]))
    t = ideal_times(route, polar, [course, course + 90.0], [0.3, 0.3], 0.0)
    assert np.isfinite(t).all() and t[0] > 1.5 * t[1]
    # the steady speed is proportional to the wind speed: so is the ideal time, inversely
    t2 = ideal_times(route, polar, [course + 90.0], [0.6], 0.0)
    assert abs(t2[0] - t[1] / 2.0) < 1e-6 * t[1]
