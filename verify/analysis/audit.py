"""Audit a mission before deployment: static checks of the heading assignment per site,
and a deterministic sweep of every wind direction through the engine.

Checks (each per site, with the paper's remarks):

* geometry: reference point in water and in the area, at least two headings (the start
  and the target are checked the same way);
* sailability (remark 3.1): with the boat's no-go half-angle from its polar, the wind
  directions for which none of the site's headings can be sailed;
* obstacles (remark 3.4): a heading that, followed from the reference point, comes within
  the hull margin of land before the boat leaves the site (its cell, widened by the site
  hysteresis: a boat keeps a site until another reference point is the margin nearer);
* progress (remark 3.3): each heading, followed from the reference point, leads into
  another cell, onto land, or out of the area. For each wind on a grid the controller
  takes the first sailable heading, which gives each cell a successor; a cell from which
  the successors never reach the target's cell (land, the area's edge, no sailable
  heading, or a cycle) fails for that wind. Only cells on some route from the start count
  toward the verdict; the others are listed.
* wind sweep: one deterministic run (no waves, no sensor noise) from the start for every
  wind direction on the grid, a few wind speeds (a campaign's, with ``--campaign``) and
  several start headings, each failure with its cause; the paper claims arrival "in any
  given wind direction". Runs that start head to wind and stay in irons are excused. Each
  run has a fair horizon, as the shipped campaigns do: ``SWEEP_HORIZON_FACTOR`` times its
  ideal time (the polar's best time along the water route in that wind), capped at a day
  (a fixed two hours, the horizon before, was 1.1 ideal times for a 3 km beat in a
  0.25 m/s wind, so that a sound mission failed every light-wind beat).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from model.angles import bearing_offset, deg_to_rad, rad_to_deg
from verify.missions.mission import nearest_site

LAND, OUT, STUCK = "land", "out of the area", "no sailable heading"
# A boat holds its heading only to within a few degrees (the sail's torque against a
# proportional rudder leaves up to 8 deg, waves more): headings are followed from the
# entry points with this much error either way.
STEERING_ERROR_DEG = 12.0
# The sweep's fair horizon, as the shipped campaigns': this many ideal times a run.
SWEEP_HORIZON_FACTOR = 4.0


def _angle_diff(a, b):
    """Absolute difference of two bearings (deg), in [0, 180]."""
    return np.abs(bearing_offset(np.asarray(a), b))


def wind_ranges(winds, bad) -> list[list[float]]:
    """Contiguous wind ranges [from, to] (deg) where ``bad`` holds, on a circular grid."""
    winds, bad = list(winds), list(bad)
    if not any(bad):
        return []
    if all(bad):
        return [[0.0, 360.0]]
    k = bad.index(False)  # start just after a good direction, so no range wraps the seam
    order = list(range(k + 1, len(winds))) + list(range(k + 1))
    out, cur = [], None
    for i in order:
        if bad[i]:
            cur = [winds[i], winds[i]] if cur is None else [cur[0], winds[i]]
        elif cur is not None:
            out.append(cur)
            cur = None
    if cur is not None:
        out.append(cur)
    return [[float(a), float(b)] for a, b in out]


def _ray(point, bearing_deg, length):
    b = deg_to_rad(bearing_deg)
    return LineString([point, (point[0] + length * math.sin(b), point[1] + length * math.cos(b))])


def _shore(cm):
    """The land grown by the hull margin (what a heading must not reach), computed once."""
    m = cm.mission
    return None if m.land.is_empty else m.land.buffer(m.hull_margin_m)


def held_regions(cm) -> list:
    """Per site, where a boat keeps it (`verify.missions.mission.held_region`): its
    Voronoi cell widened by its own margin (``margin_m``), or by the controller's
    ``site_margin`` where it has none. A boat holds the site's heading that far past the
    cell's edge, so that is where its headings must keep clear of land."""
    from verify.missions.mission import held_region

    area = cm.mission.area
    return [
        cm.cells[i] if margin <= 0.0 else held_region(cm.points, i, margin, area)
        for i, margin in enumerate(cm.leaving_margins())
    ]


def follow(cm, i: int, bearing: float, shore, origin=None, region=None):
    """Where heading ``bearing`` leads from site i's reference point (or from ``origin``,
    a point of its cell) while the boat holds the site: (successor, exit distance, land
    distance). ``shore`` is `_shore(cm)`, computed once by the caller; ``region`` where
    the boat holds the site (`held_regions`; default: its Voronoi cell).

    successor is a site index, LAND (land within the hull margin before the boat leaves
    the site) or OUT (it leaves the site at the area's edge)."""
    m = cm.mission
    p = cm.points[i] if origin is None else np.asarray(origin, float)
    minx, miny, maxx, maxy = m.area.bounds
    ray = _ray(tuple(p), bearing, 2.0 * math.hypot(maxx - minx, maxy - miny))
    inside = ray.intersection(cm.cells[i] if region is None else region)
    parts = [g for g in getattr(inside, "geoms", [inside]) if g.length > 0]
    exit_d = min(
        (
            Point(p).distance(Point(g.coords[-1]))
            for g in parts
            if Point(g.coords[0]).distance(Point(p)) < 1e-6
        ),
        default=0.0,
    )
    land_d = math.inf
    if shore is not None:
        hit = ray.intersection(shore)
        if not hit.is_empty:
            land_d = min(Point(p).distance(Point(c)) for c in shapely.get_coordinates(hit))
    if land_d <= exit_d:
        return LAND, exit_d, land_d
    b = deg_to_rad(bearing)
    beyond = (p[0] + (exit_d + 1.0) * math.sin(b), p[1] + (exit_d + 1.0) * math.cos(b))
    if not m.area.covers(Point(beyond)):
        return OUT, exit_d, land_d
    return int(nearest_site(cm.points, *beyond)), exit_d, land_d


def entry_points(cm, i: int, shore, spacing_m: float | None = None) -> np.ndarray:
    """Points where boats enter cell i: along its edges with other cells (not the area's
    edge), in water clear of the hull margin, 1 m inside the cell; [n, 2] (m)."""
    m = cm.mission
    cell = cm.cells[i]
    inner = cell.boundary.difference(m.area.boundary.buffer(1.0))
    if inner.is_empty:
        return np.zeros((0, 2))
    spacing = spacing_m or max(4.0 * m.resolution_m, inner.length / 24.0)
    pts = []
    for line in getattr(inner, "geoms", [inner]):
        n = max(1, int(line.length // spacing))
        for k in range(n):
            q = line.interpolate((k + 0.5) * line.length / n)
            d = np.asarray(cm.points[i]) - np.array([q.x, q.y])
            inside = np.array([q.x, q.y]) + d / max(np.hypot(*d), 1e-9)
            if cell.covers(Point(inside)) and (shore is None or not shore.covers(Point(inside))):
                pts.append(inside)
    return np.array(pts).reshape(-1, 2)


def static_checks(cm, no_go_deg: float, wind_step_deg: float = 5.0) -> dict:
    """Geometry, sailability, obstacles and progress, per site.

    Progress is checked from the reference point and from the points where boats enter
    the cell: a boat that comes in at an edge and steers the cell's first sailable
    heading, within ``STEERING_ERROR_DEG``, must not reach land before it leaves the cell
    (leaving the area is left to the sweep: near the target's cell it is a near miss).
    From the reference point a heading is followed until the boat leaves the site (the
    cell widened by the site's margin, `held_regions`); from an entry point, to the
    cell's edge (a boat that enters there was itself held by the margin of the cell it
    came from: the edge stands for both).
    """
    m = cm.mission
    shore = _shore(cm)
    names = [s.name for s in m.sites]
    fine = np.arange(0.0, 360.0, 1.0)
    grid = np.arange(0.0, 360.0, wind_step_deg)
    target_cell = int(nearest_site(cm.points, *m.target))
    start_cell = int(nearest_site(cm.points, *m.start))
    held = held_regions(cm)
    leads = [
        [follow(cm, i, h, shore, region=held[i]) for h in s.headings_deg]
        for i, s in enumerate(m.sites)
    ]
    # from the entry points: for each site and heading, the entry points whose ray ends on
    # land or at the area's edge inside the cell
    edge_fail = []
    for i, s in enumerate(m.sites):
        pts = entry_points(cm, i, shore)
        per_heading = []
        for h in s.headings_deg:
            bad = [
                (p, what)
                for p in pts
                for err in (-STEERING_ERROR_DEG, 0.0, STEERING_ERROR_DEG)
                for what in [follow(cm, i, h + err, shore, origin=p)[0]]
                if what == LAND
            ]
            per_heading.append(bad)
        edge_fail.append(per_heading)

    def sailable(i, w):
        return [bool(_angle_diff(h, w) > no_go_deg) for h in m.sites[i].headings_deg]

    # successor of each cell for each wind on the grid: the first sailable heading's cell
    succ = {}
    for w in grid:
        for i in range(len(names)):
            ok = sailable(i, w)
            k = ok.index(True) if True in ok else None
            succ[(w, i)] = STUCK if k is None else leads[i][k][0]

    def outcome(w, i):
        seen = []
        while True:
            if i == target_cell:
                return "reaches the target", seen + [i]
            if i in seen:
                return "cycle", seen + [i]
            seen.append(i)
            nxt = succ[(w, i)]
            if not isinstance(nxt, int):
                return nxt, seen
            i = nxt

    on_route = set()
    for w in grid:
        _, path = outcome(w, start_cell)
        on_route.update(path)
    on_route.add(start_cell)

    sites = []
    for i, s in enumerate(m.sites):
        pt = Point(s.point)
        in_water = m.area.covers(pt) and (m.land.is_empty or not m.land.covers(pt))
        bad_wind = [not any(sailable(i, w)) for w in fine]
        aground = [
            {"heading_deg": h, "land_at_m": round(lead[2], 1), "cell_exit_at_m": round(lead[1], 1)}
            for h, lead in zip(s.headings_deg, leads[i], strict=True)
            if lead[0] == LAND
        ]
        fails = {}
        for w in grid:
            ok = sailable(i, w)
            k = ok.index(True) if True in ok else None
            if k is not None and edge_fail[i][k]:
                p, _ = edge_fail[i][k][0]
                key = (
                    f"entering at ({p[0]:.0f}, {p[1]:.0f}) m, heading {s.headings_deg[k]:g}"
                    f" +-{STEERING_ERROR_DEG:g} reaches land inside the cell"
                    f" ({len(edge_fail[i][k])} entry points)"
                )
                fails.setdefault(key, []).append(float(w))
            what, path = outcome(w, i)
            if what != "reaches the target":
                key = (
                    what
                    if what != "cycle"
                    else "cycle through " + " -> ".join(names[j] for j in path)
                )
                fails.setdefault(key, []).append(float(w))
        progress = [
            {"reason": k, "winds_deg": wind_ranges(grid, [w in v for w in grid])}
            for k, v in fails.items()
        ]
        checks = {
            "geometry": in_water and len(s.headings_deg) >= 2,
            "sailability": not any(bad_wind),
            "obstacles": not aground,
            "progress": not progress or i not in on_route,
        }
        sites.append(
            {
                "site": i,
                "name": s.name,
                "on_route": i in on_route,
                "leads": [
                    {
                        "heading_deg": h,
                        "to": names[lead[0]] if isinstance(lead[0], int) else lead[0],
                    }
                    for h, lead in zip(s.headings_deg, leads[i], strict=True)
                ],
                "unsailable_winds_deg": wind_ranges(fine, bad_wind),
                "aground": aground,
                "progress_failures": progress,
                "checks": checks,
                "verdict": "pass" if all(checks.values()) else "fail",
            }
        )
    return {
        "sites": sites,
        "target_site": names[target_cell],
        "start_site": names[start_cell],
        "no_go_half_angle_deg": no_go_deg,
    }


DEFAULT_SPEEDS = (0.25, 0.35, 0.45)  # m/s: the shipped campaigns' range
START_HEADINGS = (0.0, 90.0, 180.0, 270.0)  # compass bearings the sweep also starts from


def sweep_scenarios(cm, wind_step_deg=5.0, speeds=DEFAULT_SPEEDS, horizon_max_s=86400.0, dt=0.1):
    """The sweep's runs as scenarios: (campaign, columns), one run for each wind
    direction, wind speed and start heading (the mission's and the four cardinal ones: a
    boat is put in the water pointing anywhere, head to wind included), no waves, no
    noise, each with ``SWEEP_HORIZON_FACTOR`` ideal times (at most ``horizon_max_s``)."""
    from verify.engine.campaign import Campaign, _default_start_heading

    m = cm.mission
    winds = np.arange(0.0, 360.0, wind_step_deg)
    headings = sorted({float(_default_start_heading(m)) % 360.0, *START_HEADINGS})
    w, a, h = (
        x.ravel() for x in np.meshgrid(winds, np.asarray(speeds, float), np.asarray(headings))
    )
    n = len(w)
    zero, full = np.zeros(n), lambda v: np.full(n, float(v))  # noqa: E731
    cols = {
        "scenario_id": np.arange(n),
        "wind_from_deg": w,
        "wind_speed_mps": a,
        "wind_shift_sigma_deg": zero,
        "wind_shift_tau_s": full(600.0),
        "wind_gust_sigma_mps": zero,
        "wind_gust_tau_s": full(30.0),
        "wave_p11": zero,
        "gps_sigma_m": zero,
        "gps_dropout_rate_hz": zero,
        "gps_outage_mean_s": full(10.0),
        "compass_sigma_deg": zero,
        "compass_bias_deg": zero,
        "compass_dropout_rate_hz": zero,
        "compass_outage_mean_s": full(10.0),
        "start_offset_m": zero,
        "start_heading_deg": h,
        "start_x_m": full(m.start[0]),
        "start_y_m": full(m.start[1]),
        # a perfect vane (read by the line follower only)
        "vane_sigma_deg": zero,
        "vane_bias_deg": zero,
        "vane_dropout_rate_hz": zero,
        "vane_outage_mean_s": full(10.0),
        "vane_stuck_rate_per_h": zero,
        "vane_stuck_at_s": full(np.inf),
    }
    campaign = Campaign(
        "audit", m.path, m, n, 0, horizon_max_s, dt, n, 10.0, {}, m.sha256,
        horizon_factor=SWEEP_HORIZON_FACTOR,
    )  # fmt: skip
    return campaign, cols


def head_to_wind(start_heading_deg, wind_from_deg, no_go_deg):
    """Whether a run starts inside the no-go zone (with no waves it stays in irons
    whatever the controller does: the audit excuses such runs when they do)."""
    return _angle_diff(start_heading_deg, wind_from_deg) < no_go_deg


def wind_sweep(cm, wind_step_deg=5.0, speeds=DEFAULT_SPEEDS, horizon_max_s=86400.0, dt=0.1):
    """Deterministic engine runs of `sweep_scenarios`; each failed run carries its cause."""
    import jax

    from verify.engine import simulate as E
    from verify.engine.causes import classify
    from verify.engine.ideal import Polar, water_route
    from verify.engine.runner import horizons

    m = cm.mission
    campaign, cols = sweep_scenarios(cm, wind_step_deg, speeds, horizon_max_s, dt)
    n = campaign.scenarios
    w, a, h = (cols[k] for k in ("wind_from_deg", "wind_speed_mps", "start_heading_deg"))
    lanes = E.lanes(n)
    ctx = E.make_context(cm, dt, campaign.horizon_steps)
    keys, params, start, padding, _ = E.prepare_batch(campaign, cm, range(n), lanes, cols=cols)
    _, steps = horizons(campaign, cm, (water_route(cm), Polar(m)), cols, lanes)
    carry = E.init_carry(start, params, ctx, padding, steps)
    segment = E.make_segment(campaign.block_steps)
    carry, _ = E.run_to_end(
        segment, carry, keys, params, ctx, campaign.horizon_steps, campaign.block_steps, n
    )
    rec = jax.tree.map(lambda x: np.asarray(x)[:n], carry.rec)
    end = jax.tree.map(lambda x: np.asarray(x)[:n], carry.sim.boat)
    names = [s.name for s in m.sites]
    end_site = nearest_site(cm.points, end.x, end.y)
    outcome = np.array([E.OUTCOMES.get(int(o), "running") for o in rec.outcome])
    cause = classify(
        outcome, rec.irons_max, rec.pinned_max, rec.site_returns, rec.min_target, m.target_radius_m
    )
    runs = [
        {
            "wind_from_deg": float(w[k]),
            "wind_speed_mps": float(a[k]),
            "start_heading_deg": float(h[k]),
            "outcome": str(outcome[k]),
            "cause": str(cause[k]),
            "end_time_s": float(rec.end_step[k] * dt),
            "horizon_s": float(steps[k] * dt),
            "end_site": names[int(end_site[k])],
        }
        for k in range(n)
    ]
    return runs


def sweep_speeds(campaign=None) -> tuple[tuple[float, ...], str]:
    """Wind speeds for the sweep and where they come from: the campaign's wind speed
    (a fixed value, the ends and middle of a range, or the choices), else the defaults."""
    if campaign is None:
        return DEFAULT_SPEEDS, "defaults (give --campaign to use a campaign's)"
    d = campaign.dists["wind_speed_mps"]
    if d.kind == "uniform":
        lo, hi = d.values
        speeds = (lo, 0.5 * (lo + hi), hi)
    else:
        speeds = tuple(sorted(set(d.values)))
    return tuple(float(v) for v in speeds), f"campaign {campaign.path}"


def no_go_deg(cm) -> float:
    """The no-go half-angle (deg) of the mission's boat under its controller's sheets."""
    from model.polar import no_go_angle

    c = cm.mission.controller
    return float(
        rad_to_deg(no_go_angle(1.0, cm.mission.boat, c.rudder_max, c.sheet_min, c.sheet_max))
    )


def audit(cm, wind_step_deg=5.0, speeds=DEFAULT_SPEEDS, horizon_max_s=86400.0, sweep=True):
    """All checks; returns the audit as a JSON-ready dict with an overall verdict."""
    nogo = no_go_deg(cm)
    result = static_checks(cm, nogo, wind_step_deg)
    m = cm.mission
    result["mission"] = {"name": m.name, "sha256": m.sha256}
    if any(s.guard_m is not None for s in m.sites):
        from verify.design.guard import cornered

        # where to look, not a verdict: a mission with guards near every shore has many
        corner = cornered(
            cm, [s.guard_deg for s in m.sites], [s.guard_m for s in m.sites], nogo, wind_step_deg
        )
        result["cornered"] = [
            {"site": k, "winds_deg": w, "share": round(v, 4)} for k, (w, v) in corner.items()
        ]
    if sweep:
        runs = wind_sweep(cm, wind_step_deg, speeds, horizon_max_s)
        # A boat put in the water head to wind (inside the no-go zone) with no waves stays
        # there whatever any controller does (the sail is slack, the rudder has no water
        # speed): such runs are named, and excused from the verdict.
        for r in runs:
            r["excused"] = bool(
                r["cause"] == "in_irons"
                and head_to_wind(r["start_heading_deg"], r["wind_from_deg"], nogo)
            )
        result["sweep"] = runs
        arrived = [r for r in runs if r["outcome"] == "reached" or r["excused"]]
        result["sweep_summary"] = {
            "runs": len(runs),
            "reached": len(arrived),
            "speeds_mps": list(speeds),
            "excused_in_irons_at_start": sum(r["excused"] for r in runs),
            "start_headings_deg": sorted({r["start_heading_deg"] for r in runs}),
            "causes": {
                c: sum(r["cause"] == c for r in runs)
                for c in sorted({r["cause"] for r in runs})
                if c
            },
            "failed_winds_deg": sorted(
                {r["wind_from_deg"] for r in runs if r["outcome"] != "reached" and not r["excused"]}
            ),
        }
    site_ok = all(s["verdict"] == "pass" for s in result["sites"])
    sweep_ok = not sweep or result["sweep_summary"]["reached"] == len(result["sweep"])
    result["verdict"] = "pass" if site_ok and sweep_ok else "fail"
    return result
