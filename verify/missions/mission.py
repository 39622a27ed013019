"""Missions: the TOML file, its validation, and the compile into engine arrays.

A mission is the offline part of the paper (section 3.1.1): the land, the operating area,
the start, the target, and the reference points with their ordered headings. See
``docs/missions.md`` for the file format. `load_mission` reads and validates a file
(every problem is one `InputError`); a geographic mission is projected there, once, to
the local metric frame. `compile_mission` turns it into what the engine and the reports
use: padded heading tables in radians, the Voronoi cells clipped to the area, and signed
distance rasters of the land and of the area, and the segment tables that make the
clearance exact near the shore (`shore.py`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Point, Polygon, mapping

from model.angles import bearing_to_math, deg_to_rad, rad_to_deg
from model.boat import BoatParams
from model.controller import ControllerParams
from model.line_following import LineParams
from verify.errors import InputError
from verify.missions.geography import Projection, read_land
from verify.missions.raster import Raster, build_raster
from verify.missions.shore import ShoreTable, build_shore_table
from verify.missions.site_grid import site_grid
from verify.missions.tomlread import Table, load_toml

FRAMES = ("local", "lonlat")
DEFAULT_RESOLUTION_M = 25.0
DEFAULT_HULL_MARGIN_M = 5.0
DUPLICATE_TOL_M = 1e-6

# Controller settings in a mission file: key -> (parameter, file unit -> model unit, bounds).
_deg, _same = deg_to_rad, float
CONTROLLER_KEYS = {
    "rudder_gain": ("rudder_gain", _same, dict(min=0.0, min_open=True)),
    "rudder_max_deg": ("rudder_max", _deg, dict(min=0.0, min_open=True, max=90.0)),
    "sheet_min_deg": ("sheet_min", _deg, dict(min=0.0, max=90.0)),
    "sheet_max_deg": ("sheet_max", _deg, dict(min=0.0, min_open=True, max=90.0)),
    "sweep_n": ("sweep_n", int, None),
    "sweep_stop": ("sweep_stop", _same, dict(min=0.0, max=1.0)),
    "climb_delta_deg": ("climb_delta", _deg, dict(min=0.0, min_open=True, max=45.0)),
    "sail_on_course_deg": ("sail_on_course", _deg, dict(min=0.0, min_open=True, max=180.0)),
    "sail_settle_s": ("sail_settle", _same, dict(min=0.0)),
    "sail_dwell_s": ("sail_dwell", _same, dict(min=0.0, min_open=True)),
    "check_grace_s": ("check_grace", _same, dict(min=0.0)),
    "check_window_s": ("check_window", _same, dict(min=0.0, min_open=True)),
    "check_tol_deg": ("check_tol", _deg, dict(min=0.0, min_open=True, max=180.0)),
    "site_margin_m": ("site_margin", _same, dict(min=0.0)),
    "unpin_after_s": ("unpin_after", _same, dict(min=0.0)),
    "stall_window_s": ("stall_window", _same, dict(min=0.0, min_open=True)),
    "stall_speed_mps": ("stall_speed", _same, dict(min=0.0)),
    "sail_keep_deg": ("sail_keep", _deg, dict(min=0.0, max=180.0)),
    "rudder_ki": ("rudder_ki", _same, dict(min=0.0)),
    "irons_memory_s": ("irons_memory", _same, dict(min=0.0)),
    "irons_sheet_deg": ("irons_sheet", _deg, dict(min=0.0, max=90.0)),
    "irons_clear_deg": ("irons_clear", _deg, dict(min=0.0, max=180.0)),
    "irons_skip_deg": ("irons_skip", _deg, dict(min=0.0, max=180.0)),
    "irons_spread_deg": ("irons_spread", _deg, dict(min=0.0, max=90.0)),
    "check_slow": ("check_slow", _same, dict(min=0.0, max=1.0)),
    "fast_memory_s": ("fast_memory", _same, dict(min=0.0, min_open=True)),
    "resume_heading": ("resume", _same, dict(min=0.0, max=1.0)),
    "keep_heading_deg": ("keep_heading", _deg, dict(min=0.0, max=180.0)),
    "irons_tack": ("irons_tack", _same, dict(min=0.0, max=2.0)),
    "dead_reckoning": ("dead_reckon", _same, dict(min=0.0, max=1.0)),
}
# keys that take one of a few values: the switches 0 (off) or 1 (on), and the levels
SWITCH = (0.0, 1.0)
LEVELS = {"resume_heading": SWITCH, "dead_reckoning": SWITCH, "irons_tack": (0.0, 1.0, 2.0)}


def levels_text(key: str) -> str:
    """What a key of LEVELS may be, for an error message."""
    if LEVELS[key] == SWITCH:
        return "0 (off) or 1 (on)"
    return "one of " + ", ".join(f"{x:g}" for x in LEVELS[key])


PRESETS = ("sailverify", "paper")
KINDS = ("voronoi", "line_following")
# The line follower's settings ([line_following]): key -> (parameter, conversion, bounds).
LINE_KEYS = {
    "corridor_m": ("corridor", _same, dict(min=0.0, min_open=True)),
    "gamma_inf_deg": ("gamma_inf", _deg, dict(min=0.0, min_open=True, max=90.0)),
    "close_hauled_deg": ("close_hauled", _deg, dict(min=0.0, min_open=True, max=180.0)),
    "rudder_max_deg": ("rudder_max", _deg, dict(min=0.0, min_open=True, max=90.0)),
    "sail_beta_deg": ("sail_beta", _deg, dict(min=0.0, min_open=True, max=89.0)),
    "sheet_max_deg": ("sheet_max", _deg, dict(min=0.0, min_open=True, max=90.0)),
    "tack_turn_max_deg": ("tack_turn_max", _deg, dict(min=0.0, max=180.0)),
}
LINE_SWITCHES = ("trim_to_heading", "tack_aid")  # true or false
LINE_PRESETS = ("sailverify", "published")
WAYPOINT_MODES = ("sites", "route")  # or an explicit list of points
# Boat parameters p1..p11 and their bounds (friction and wave torque may be 0).
BOAT_BOUNDS = {f"p{i}": dict(min=0.0) for i in range(1, 12)}
for _k in ("p4", "p5", "p9", "p10"):
    BOAT_BOUNDS[_k] = dict(min=0.0, min_open=True)


@dataclass(frozen=True)
class Site:
    name: str
    point: tuple[float, float]  # local metric (m)
    headings_deg: tuple[float, ...]  # compass bearings, in order
    given: tuple[float, float]  # as written in the file (x, y or lon, lat)
    margin_m: float | None = None  # its own site hysteresis (m); None: the controller's
    # each heading's shore guard (one per heading; None: none): heading k is given up
    # where the boat lies more than guard_m[k] metres (inf: never) from the reference
    # point in the direction guard_deg[k] (compass deg), toward the shore it would reach
    guard_deg: tuple[float, ...] | None = None
    guard_m: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Mission:
    """A validated mission, everything in the local metric frame (x east, y north, m)."""

    name: str
    path: Path
    frame: str  # "local" | "lonlat"
    origin: tuple[float, float] | None  # (lon, lat) of the local frame's origin
    land: object  # shapely (Multi)Polygon
    area: Polygon
    start: tuple[float, float]
    start_heading_deg: float | None
    start_jitter_m: float
    target: tuple[float, float]
    target_radius_m: float
    sites: tuple[Site, ...]
    resolution_m: float
    hull_margin_m: float
    boat: BoatParams
    controller: ControllerParams  # the Voronoi controller's settings
    sha256: str  # of the mission file and the land file it names
    files: tuple[Path, ...] = field(default=())
    kind: str = "voronoi"  # the controller flown: "voronoi" | "line_following"
    line: LineParams = LineParams()  # the line follower's settings
    # its waypoints between the start and the target: "sites" (the reference points in
    # order), "route" (the shortest water route, simplified) or local points (m)
    waypoints: str | tuple = "sites"
    route_clearance_m: float | None = None  # "route": kept this far from land (m)
    # `[guards] buffer_m`: the buffer the sites' shore guards were computed with (m;
    # `sailverify mission guards`), so that design and repair make theirs the same way
    guard_buffer_m: float | None = None


@dataclass(frozen=True)
class CompiledMission:
    """What the engine and the reports use (arrays in the model's convention)."""

    mission: Mission
    points: np.ndarray  # [S, 2] reference points (m)
    headings: np.ndarray  # [S, H] headings (rad, math convention), 0-padded past counts
    counts: np.ndarray  # [S] int32
    cells: tuple  # [S] shapely Polygons: Voronoi cells clipped to the area
    land_sdf: Raster  # signed distance to land (m), > 0 in water
    area_sdf: Raster  # signed distance to the area's edge (m), > 0 inside
    shore: ShoreTable  # boundary segments near each cell: exact clearance near the shore
    compile_s: float
    waypoints: np.ndarray = None  # [W, 2] the line follower's: start, ..., target (m)
    site_grid: object = None  # `site_grid.SiteGrid`: the site lookup's candidates, or None

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.mission.sites]

    @property
    def margins(self) -> np.ndarray | None:
        """[S] each site's own hysteresis (m; NaN: the controller's), None if none has one."""
        own = [s.margin_m for s in self.mission.sites]
        if all(v is None for v in own):
            return None
        return np.array([np.nan if v is None else v for v in own], dtype=np.float64)

    @property
    def guards(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Each heading's shore guard as two [S, H] arrays: its direction (rad, math
        convention) and its distance from the reference point (m; inf past the counts and
        where a site has none); None if no site has one."""
        if all(s.guard_m is None for s in self.mission.sites):
            return None
        direction, distance = np.zeros(self.headings.shape), np.full(self.headings.shape, np.inf)
        for i, s in enumerate(self.mission.sites):
            if s.guard_m is not None:
                direction[i, : len(s.guard_deg)] = bearing_to_math(np.asarray(s.guard_deg))
                distance[i, : len(s.guard_m)] = s.guard_m
        return direction, distance

    def leaving_margins(self, cp=None) -> np.ndarray:
        """[S] the hysteresis of leaving each site (m): its own margin, else the
        ``site_margin`` of ``cp`` (ControllerParams; default: the mission's controller)."""
        cp = self.mission.controller if cp is None else cp
        own = self.margins
        return (
            np.full(len(self.points), float(cp.site_margin))
            if own is None
            else np.where(np.isnan(own), cp.site_margin, own)
        )


# --- loading and validation -------------------------------------------------------------


def _file_hash(paths) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()


NO_SITES = "no [[sites]]: a mission without sites is input to `sailverify design` only"


def load_mission(path, allow_no_sites: bool = False) -> Mission:
    """Read and validate a mission file. Raises `InputError` on the first problem. A
    mission without sites is valid only with ``allow_no_sites`` (design places them)."""
    path = Path(path)
    doc = Table(load_toml(path), path)

    meta = doc.table("mission", required=True)
    name = meta.string("name", required=True)
    frame = meta.string("frame", default="local", choices=FRAMES)
    origin = meta.point("origin")
    meta.done()

    geo = frame == "lonlat"

    def check_lonlat(t: Table, key: str, p):
        if geo and not (-180.0 <= p[0] <= 180.0 and -90.0 <= p[1] <= 90.0):
            raise t.error(key, f"not a longitude, latitude pair in degrees: {p}")
        return p

    if origin is not None:
        if not geo:
            raise meta.error(
                "origin", "only for frame = 'lonlat' (a local frame is its own origin)"
            )
        check_lonlat(meta, "origin", origin)

    area_t = doc.table("area", required=True)
    poly, bbox = area_t.points("polygon"), area_t.numbers("bbox", length=4)
    if (poly is None) == (bbox is None):
        raise area_t.error("polygon", "give either polygon = [[x, y], ...] or bbox = [W, S, E, N]")
    area_t.done()
    if bbox is not None:
        w, s, e, n = bbox
        if not (w < e and s < n):
            raise area_t.error("bbox", f"need W < E and S < N, got {bbox}")
        poly = [(w, s), (e, s), (e, n), (w, n)]
    area_key = "polygon" if bbox is None else "bbox"
    for i, p in enumerate(poly):
        check_lonlat(area_t, f"{area_key}[{i}]", p)
    area_given = Polygon(poly)
    if not area_given.is_valid or area_given.area <= 0:
        raise area_t.error(
            area_key, f"not a simple polygon: {shapely.validation.explain_validity(area_given)}"
        )

    proj = None
    if geo:
        c = area_given.centroid
        proj = Projection(*(origin if origin is not None else (c.x, c.y)))
        origin = proj.origin

    def local(p):
        return tuple(map(float, proj.to_local(*p))) if proj else (float(p[0]), float(p[1]))

    # densified first, so that a box's edges follow the parallels and meridians
    area = proj.geometry(shapely.segmentize(area_given, 0.002)) if proj else area_given

    map_t = doc.table("map")
    land_name = map_t.string("land")
    resolution = map_t.number("resolution_m", DEFAULT_RESOLUTION_M, min=0.0, min_open=True)
    margin = map_t.number("hull_margin_m", DEFAULT_HULL_MARGIN_M, min=0.0)
    map_t.done()
    files = [path]
    land = shapely.MultiPolygon()
    if land_name is not None:
        land_path = (path.parent / land_name).resolve()
        land_given = read_land(land_path, "map.land")
        if geo:
            c = shapely.get_coordinates(land_given)
            if len(c) and ((np.abs(c[:, 0]) > 180).any() or (np.abs(c[:, 1]) > 90).any()):
                raise InputError(land_path, "coordinates", "not lon/lat degrees (frame = 'lonlat')")
        land = proj.geometry(land_given) if proj else land_given
        files.append(land_path)

    def in_water(t: Table, key: str, p, clearance: float = 0.0, what="point"):
        pt = Point(p)
        if not area.covers(pt):
            raise t.error(key, f"{what} lies outside the operating area")
        if not land.is_empty:
            if land.covers(pt):
                raise t.error(key, f"{what} lies on land")
            d = land.distance(pt)
            if d <= clearance:
                raise t.error(
                    key, f"{what} is {d:.1f} m from land, within the hull margin of {clearance:g} m"
                )
        return p

    start_t = doc.table("start", required=True)
    start = in_water(
        start_t,
        "point",
        local(check_lonlat(start_t, "point", start_t.point("point", required=True))),
        margin,
        "start",
    )
    start_heading = start_t.number("heading_deg")
    jitter = start_t.number("jitter_m", 0.0, min=0.0)
    start_t.done()

    target_t = doc.table("target", required=True)
    target = in_water(
        target_t,
        "point",
        local(check_lonlat(target_t, "point", target_t.point("point", required=True))),
        0.0,
        "target",
    )
    radius = target_t.number("radius_m", required=True, min=0.0, min_open=True)
    target_t.done()

    sites, seen_names = [], {}
    if not doc.has("sites") and not allow_no_sites:
        raise doc.error("sites", NO_SITES + ", which places them")
    for t in doc.tables("sites"):
        name_i = t.string("name", required=True)
        if not name_i.strip():
            raise t.error("name", "must not be empty")
        if name_i in seen_names:
            raise t.error("name", f"same name as {seen_names[name_i]}")
        seen_names[name_i] = t.path
        given = check_lonlat(t, "point", t.point("point", required=True))
        p = in_water(t, "point", local(given), 0.0, "reference point")
        headings = t.numbers("headings_deg", required=True)
        if len(headings) < 2:
            raise t.error("headings_deg", f"needs at least 2 headings, got {len(headings)}")
        own_margin = t.number("margin_m", min=0.0)
        guard_deg = t.numbers("guard_deg", length=len(headings))  # one per heading
        guard_m = t.numbers("guard_m", length=len(headings), inf=True)
        if (guard_deg is None) != (guard_m is None):
            missing, given = (
                ("guard_m", "guard_deg") if guard_m is None else ("guard_deg", "guard_m")
            )
            raise t.error(missing, f"needed with {given}")
        t.done()
        for other in sites:
            if math.dist(other.point, p) <= DUPLICATE_TOL_M:
                raise t.error("point", f"same reference point as site {other.name!r}")
        sites.append(
            Site(
                name_i,
                p,
                tuple(headings),
                tuple(given),
                own_margin,
                guard_deg and tuple(guard_deg),
                guard_m and tuple(guard_m),
            )
        )

    guards_t = doc.table("guards")
    guard_buffer = guards_t.number("buffer_m", min=0.0, min_open=True)
    guards_t.done()

    boat_t = doc.table("boat")
    boat = BoatParams(
        **{k: boat_t.number(k, getattr(BoatParams(), k), **b) for k, b in BOAT_BOUNDS.items()}
    )
    boat_t.done()
    controller, kind = _controller(doc.table("controller"))
    lf = doc.table("line_following")
    line, waypoints, route_clearance = line_settings(lf, LineParams())
    if not isinstance(waypoints, str):
        waypoints = tuple(
            in_water(lf, f"waypoints[{i}]", local(check_lonlat(lf, f"waypoints[{i}]", p)), margin)
            for i, p in enumerate(waypoints)
        )
    lf.done()
    if kind == "line_following" and waypoints == "sites" and not sites and not allow_no_sites:
        raise lf.error("waypoints", "no sites to follow: give waypoints or 'route'")
    doc.done()

    return Mission(
        name=name,
        path=path,
        frame=frame,
        origin=origin,
        land=land,
        area=area,
        start=start,
        start_heading_deg=start_heading,
        start_jitter_m=jitter,
        target=target,
        target_radius_m=radius,
        sites=tuple(sites),
        resolution_m=resolution,
        hull_margin_m=margin,
        boat=boat,
        controller=controller,
        sha256=_file_hash(files),
        files=tuple(files),
        kind=kind,
        line=line,
        waypoints=waypoints,
        route_clearance_m=route_clearance,
        guard_buffer_m=guard_buffer,
    )


def line_settings(t: Table, base: LineParams):
    """The [line_following] settings of a mission or a campaign over ``base``:
    ``(LineParams, waypoints, route_clearance_m)``; waypoints as written (a mode or a list
    of points in the file's frame), the caller checks and projects them. A preset
    ("published": the law exactly as published, `model.line_following.PUBLISHED`) comes
    first, then the settings named."""
    from model.line_following import PUBLISHED

    if t.string("preset", choices=LINE_PRESETS) == "published":
        base = base._replace(**PUBLISHED)
    values = {}
    for key in LINE_SWITCHES:
        value, present = t._get(key, None, False)
        if present:
            if not isinstance(value, bool):
                raise t.error(key, "expected true or false")
            values[key] = float(value)
    for key, (param, conv, bounds) in LINE_KEYS.items():
        v = t.number(key, **bounds)
        if v is not None:
            values[param] = conv(v)
    waypoints = "sites"
    if t.has("waypoints"):
        if isinstance(t.data["waypoints"], str):
            waypoints = t.string("waypoints", choices=WAYPOINT_MODES)
        else:
            waypoints = t.points("waypoints", min_length=1)
    clearance = t.number("route_clearance_m", min=0.0)
    return base._replace(**values), waypoints, clearance


def _controller(t: Table) -> tuple[ControllerParams, str]:
    """The [controller] table: the kind flown ("voronoi", the default, or
    "line_following", see [line_following]), the Voronoi controller's preset
    ("sailverify", the default, or "paper": the paper's literal controller, see
    `model.controller.PAPER`), then the settings it names."""
    from model.controller import PAPER

    kind = t.string("kind", default="voronoi", choices=KINDS)
    defaults, values = ControllerParams(), {}
    if t.string("preset", default="sailverify", choices=PRESETS) == "paper":
        defaults = defaults._replace(**PAPER)
    for key, (param, conv, bounds) in CONTROLLER_KEYS.items():
        if bounds is None:  # sweep_n
            v = t.integer(key, min=2, max=1000)
        else:
            v = t.number(key, **bounds)
        if key in LEVELS and v not in (None, *LEVELS[key]):
            raise t.error(key, f"must be {levels_text(key)}, got {v:g}")
        if v is not None:
            values[param] = conv(v)
    t.done()
    cp = defaults._replace(**values)
    if cp.sheet_max <= cp.sheet_min:
        raise t.error(
            "sheet_max_deg", f"must be above sheet_min_deg ({rad_to_deg(cp.sheet_min):g})"
        )
    return cp, kind


# --- compile ----------------------------------------------------------------------------


def nearest_site(points, x, y):
    """Index of the reference point nearest (x, y) (m), for scalars or arrays: the cell a
    position lies in, by the controller's rule (`model.controller.nearest_site`)."""
    points = np.asarray(points, dtype=np.float64)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    d2 = (x[..., None] - points[:, 0]) ** 2 + (y[..., None] - points[:, 1]) ** 2
    return np.argmin(d2, axis=-1)


def voronoi_cells(points: np.ndarray, area: Polygon) -> list:
    """The Voronoi cell of each point, clipped to the area (same order as the points)."""
    if len(points) == 0:
        return []
    if len(points) == 1:
        return [area]
    regions = shapely.voronoi_polygons(MultiPoint([tuple(p) for p in points]), extend_to=area)
    cells = []
    for p in points:
        pt = Point(p)
        cell = next(g for g in regions.geoms if g.covers(pt))
        cells.append(cell.intersection(area))
    return cells


def held_region(points: np.ndarray, i: int, margin: float, area: Polygon, rays: int = 720):
    """Where a boat that holds site i keeps it (clipped to the area): no other reference
    point is ``margin`` metres nearer than point i (the controller's site hysteresis).
    With margin 0, the Voronoi cell; wider, it reaches past the cell's edges.

    Along a ray from point i the difference d_i - d_j never decreases, so the region is
    star-shaped about point i: on the ray of direction u it ends where d_i - d_j = margin
    for the first j, at r = (|v|^2 - margin^2) / (2 (u.v - margin)) with v = p_j - p_i
    (only where u.v > margin; elsewhere j never takes over). A polygon through ``rays``
    such points."""
    p = np.asarray(points, float)
    minx, miny, maxx, maxy = area.bounds
    far = 2.0 * math.hypot(maxx - minx, maxy - miny)
    a = np.linspace(0.0, 2.0 * math.pi, rays, endpoint=False)
    u = np.column_stack([np.cos(a), np.sin(a)])
    v = np.delete(p, i, axis=0) - p[i]  # [S-1, 2]
    uv = u @ v.T  # [rays, S-1]
    vv = np.sum(v * v, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(
            (uv > margin) & (vv > margin * margin),
            (vv - margin * margin) / (2.0 * (uv - margin)),
            far,
        )
    r = np.minimum(r.min(axis=1, initial=far), far)
    ring = p[i] + u * r[:, None]
    return Polygon(ring).intersection(area)


def compile_mission(m: Mission) -> CompiledMission:
    """Arrays for the engine: headings in radians, cells, clearance rasters. Timed."""
    t0 = time.perf_counter()
    points = np.array([s.point for s in m.sites], dtype=np.float64)
    counts = np.array([len(s.headings_deg) for s in m.sites], dtype=np.int32)
    headings = np.zeros((len(m.sites), int(counts.max(initial=2))), dtype=np.float64)
    for i, s in enumerate(m.sites):
        headings[i, : counts[i]] = [bearing_to_math(b) for b in s.headings_deg]
    try:
        land_sdf = build_raster(m.land, m.area.bounds, m.resolution_m)
        area_sdf = build_raster(m.area, m.area.bounds, m.resolution_m, sign=-1.0)
        shore = build_shore_table(m.land, m.area, land_sdf, area_sdf)
    except ValueError as e:
        raise InputError(m.path, "map.resolution_m", str(e)) from None
    cm = CompiledMission(
        mission=m,
        points=points,
        headings=headings,
        counts=counts,
        cells=tuple(voronoi_cells(points, m.area)),
        land_sdf=land_sdf,
        area_sdf=area_sdf,
        shore=shore,
        compile_s=0.0,
    )
    return dataclasses.replace(
        cm,
        waypoints=line_waypoints(cm),
        site_grid=site_grid(points, m.area.bounds),
        compile_s=time.perf_counter() - t0,
    )


def line_waypoints(cm: CompiledMission) -> np.ndarray:
    """[W, 2] the line follower's waypoints (m): the start, the mission's waypoints (the
    reference points in order, the simplified water route, or the listed points), the
    target."""
    m = cm.mission
    if m.waypoints == "route":
        from verify.engine.ideal import clear_route

        clearance = m.route_clearance_m
        if clearance is None:
            clearance = max(2.0 * m.line.corridor, m.hull_margin_m)
        route = clear_route(cm, clearance)
        if route is None:
            raise InputError(
                m.path, "line_following.waypoints", "no water route from the start to the target"
            )
        return route
    inner = cm.points if m.waypoints == "sites" else np.asarray(m.waypoints, float)
    pts = np.vstack([np.asarray(m.start, float)[None], inner.reshape(-1, 2), m.target])
    # a leg needs a direction: drop waypoints that repeat the one before
    keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-6]
    return pts[keep]


# --- geometry for reports ---------------------------------------------------------------


def write_geometry(cm: CompiledMission, folder) -> None:
    """The compiled mission as reports read it: GeoJSON in the local metric frame + JSON.

    Files: land.geojson, area.geojson, cells.geojson (one Feature per site, in order),
    sites.geojson (reference points with name and headings) and mission.json (frame,
    origin, start, target, margins, hash). Coordinates are metres, x east, y north, around
    ``origin`` (lon, lat) for geographic missions.
    """
    from verify.atomic import atomic_path

    m = cm.mission
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)

    def feature(geom, **props):
        return {"type": "Feature", "properties": props, "geometry": mapping(geom)}

    docs = {
        "land.geojson": [feature(p) for p in getattr(m.land, "geoms", [m.land]) if not p.is_empty],
        "area.geojson": [feature(m.area)],
        "cells.geojson": [
            feature(c, site=i, name=s.name, area_m2=c.area)
            for i, (c, s) in enumerate(zip(cm.cells, m.sites, strict=True))
        ],
        "sites.geojson": [
            feature(Point(s.point), site=i, name=s.name, headings_deg=list(s.headings_deg))
            for i, s in enumerate(m.sites)
        ],
    }
    for name, features in docs.items():
        with atomic_path(folder / name) as tmp:
            tmp.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    info = {
        "name": m.name,
        "frame": m.frame,
        "origin_lonlat": m.origin,
        "sha256": m.sha256,
        "start": m.start,
        "start_heading_deg": m.start_heading_deg,
        "start_jitter_m": m.start_jitter_m,
        "target": m.target,
        "target_radius_m": m.target_radius_m,
        "hull_margin_m": m.hull_margin_m,
        "resolution_m": m.resolution_m,
        "raster_shape": list(cm.land_sdf.values.shape),
    }
    with atomic_path(folder / "mission.json") as tmp:
        tmp.write_text(json.dumps(info, indent=2))
