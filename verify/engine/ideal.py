"""The ideal time to the target: what no boat of this polar could beat, per scenario.

A timeout says something about a mission only if the boat could have arrived. The bound:
the shortest water route from the start to the target (8-connected shortest path over the
raster nodes whose clearance exceeds the hull margin), sailed at the polar's best speed
made good along each of its legs, with perfect tacking and the wind's drift, at the
scenario's mean wind.

The paper's model makes the steady speed proportional to the wind speed (force and drag
are both linear), so the polar is computed once at a = 1 m/s and scaled. The best speed
made good toward a direction phi off the wind's FROM bearing is the support function of
the polar curve, max over true wind angles theta of v(theta) cos(theta - phi), which is
what perfect tacking between two headings achieves; the drift p1 a blows downwind and
adds -p1 a cos(phi). A leg that no heading makes good (downwind drift beating the boat
is impossible with this polar; an unsailable leg is not) gives an infinite ideal time.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from model.angles import bearing_offset, deg_to_rad


class WaterGraph(NamedTuple):
    """The raster nodes clear of land by the hull margin inside the area, 8-connected."""

    graph: object  # scipy CSR matrix: edge lengths (m), times the mean node cost
    ok: np.ndarray  # [ny, nx] bool: node is water clear of the hull margin
    x0: float
    y0: float
    res: float

    def node(self, p) -> int:
        """Index of the usable node nearest the point p (m)."""
        ny, nx = self.ok.shape
        gx, gy = self.x0 + self.res * np.arange(nx), self.y0 + self.res * np.arange(ny)
        d = (gx[None, :] - p[0]) ** 2 + (gy[:, None] - p[1]) ** 2
        return int(np.argmin(np.where(self.ok, d, np.inf)))

    def xy(self, nodes) -> np.ndarray:
        """[k, 2] positions (m) of node indices."""
        j, i = np.divmod(np.asarray(nodes), self.ok.shape[1])
        return np.column_stack([self.x0 + self.res * i, self.y0 + self.res * j])


def water_graph(cm, node_cost=None, clearance_m=None) -> WaterGraph:
    """The graph of `WaterGraph`; ``node_cost`` ([ny, nx], >= 1) weighs each edge by the
    mean cost of its two nodes (e.g. to keep a route off the shore); ``clearance_m`` keeps
    only the nodes this far from land (default: the hull margin)."""
    m = cm.mission
    land, area = np.asarray(cm.land_sdf.values), np.asarray(cm.area_sdf.values)
    res, x0, y0 = float(cm.land_sdf.res), float(cm.land_sdf.x0), float(cm.land_sdf.y0)
    ny, nx = land.shape
    ok = (land > max(m.hull_margin_m, clearance_m or 0.0)) & (area > 0.0)
    cost = np.ones((ny, nx)) if node_cost is None else np.asarray(node_cost, float)
    ids = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, w = [], [], []
    for dj, di in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each undirected edge once
        src = (slice(0, ny - dj), slice(max(0, -di), nx - max(0, di)))
        dst = (slice(dj, ny), slice(max(0, di), nx - max(0, -di)))
        both = ok[src] & ok[dst]
        rows.append(ids[src][both])
        cols.append(ids[dst][both])
        mean_cost = 0.5 * (cost[src][both] + cost[dst][both])
        w.append(res * math.hypot(dj, di) * mean_cost)
    graph = coo_matrix(
        (np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(ny * nx,) * 2
    ).tocsr()
    return WaterGraph(graph, ok, x0, y0, res)


def water_route(cm, clearance_m=None) -> np.ndarray | None:
    """[k, 2] points (m) of the shortest water route from the start to the target, or
    None when no route keeps clear of land inside the area (by the hull margin, or by
    ``clearance_m``; its ends join the nearest nodes that clear)."""
    m = cm.mission
    g = water_graph(cm, clearance_m=clearance_m)
    start, target = g.node(m.start), g.node(m.target)
    dist, pred = dijkstra(g.graph, directed=False, indices=start, return_predecessors=True)
    if not np.isfinite(dist[target]):
        return None
    path, k = [], target
    while k != start and k >= 0:
        path.append(k)
        k = pred[k]
    path.append(start)
    pts = np.vstack([m.start, g.xy(path[::-1]), m.target])
    # fewer, longer legs: simplifying a shortest path only shortens it (still a bound)
    return np.asarray(shapely.LineString(pts).simplify(g.res).coords)


def clear_route(cm, clearance_m: float) -> np.ndarray | None:
    """Waypoints (m) for a line follower: the shortest route whose nodes keep
    ``clearance_m`` from land, simplified to within half of that (so that its legs keep
    at least half of it), from the start to the target. Where no route keeps that much,
    half as much is tried, down to the hull margin; None when even that has none."""
    c = float(clearance_m)
    while True:
        route = water_route(cm, c)
        if route is not None:
            return np.asarray(shapely.LineString(route).simplify(0.5 * c).coords)
        if c <= cm.mission.hull_margin_m:
            return None
        c = max(0.5 * c, cm.mission.hull_margin_m)


class Polar:
    """The boat's polar at a = 1 m/s: best speed made good along a leg (m/s per m/s)."""

    def __init__(self, mission, step_deg: float = 2.0):
        from model.polar import polar_table

        cp = mission.controller
        twa = tuple(np.arange(0.0, 180.0 + 1e-9, step_deg))
        t = polar_table(1.0, twa, mission.boat, cp.rudder_max, cp.sheet_min, cp.sheet_max)
        good = np.isfinite(t["speed_mps"])
        self.theta = deg_to_rad(t["twa_deg"][good])
        self.speed = t["speed_mps"][good]
        self.drift = float(mission.boat.p1)

    def vmg(self, phi):
        """Best speed made good (m/s at a = 1) toward directions ``phi`` (rad) off the
        wind's FROM bearing, with perfect tacking and the drift."""
        phi = np.abs(np.asarray(phi, float))[..., None]
        best = np.max(self.speed * np.cos(self.theta - phi), axis=-1)
        return best - self.drift * np.cos(phi[..., 0])


def ideal_times(route, polar: Polar, wind_from_deg, wind_speed_mps, radius_m: float):
    """Ideal time (s) along ``route`` for each scenario's mean wind (arrays)."""
    wind_from = np.asarray(wind_from_deg, float)
    a = np.asarray(wind_speed_mps, float)
    if route is None:
        return np.full(wind_from.shape, np.inf)
    d = np.diff(route, axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    length[-1] = max(length[-1] - radius_m, 0.0)  # arriving means entering the circle
    bearing = np.degrees(np.arctan2(d[:, 0], d[:, 1]))  # compass bearing of each leg
    phi = deg_to_rad(bearing_offset(bearing[None, :], wind_from[:, None]))
    vmg = polar.vmg(phi) * a[:, None]
    with np.errstate(divide="ignore"):
        t = np.where(vmg > 0.0, length[None, :] / np.where(vmg > 0.0, vmg, 1.0), np.inf)
    return t.sum(axis=1)
