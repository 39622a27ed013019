"""Where a designed mission's sites go and which headings they get: the sailor's part.

Everything here is geometry on the mission's clearance raster, no engine:

* A cost to go (`Field`): the length of the shortest water path from every raster node to
  the target, each metre weighed up near the shore (``1 + SHORE_PENALTY`` times at the
  shore, falling to 1 at ``shore_scale`` metres off it), so that its descent keeps to the
  middle of a channel and points off a nearby shore.
* Sites (`place_sites`): a greedy variable-spacing placement over the water that can
  reach the target. The spacing is finest along the route (where the start's and the
  target's costs add up to little more than the route's), grows away from it, and never
  exceeds the local clearance, so that a cell does not reach across land to another
  shore or span two channels; a site at the target and a ring round it send a boat that
  misses the circle back to it.
* Headings (`heading_scores`, `best_lists`): for every site and every candidate heading
  (every ``HEADING_STEP_DEG``), how safe it is from points all over the cell (sailed
  within +-``STEERING_ERROR_DEG``, it must leave the cell before it comes within the
  hull margin plus a raster cell of land or of the area's edge) and how much it makes
  good on the cost to go; for every wind on a 5 degree grid, how fast that is (the
  polar's speed at that angle off the wind, nothing inside the no-go zone and a margin).
  An ordered list is worth, for each wind, what its first sailable heading is worth (the
  controller takes the headings in order until one holds its course): the best lists
  of three that steer differently are the site's candidates, from which the engine then
  chooses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from model.angles import bearing_offset, bearing_to_math

SHORE_PENALTY = 3.0  # extra cost per metre at the shore (falls to 0 at shore_scale)
HEADING_STEP_DEG = 10.0  # candidate headings: every 10 degrees
STEERING_ERROR_DEG = 12.0  # a heading must be safe when steered this far off (the audit's)
# a heading this close to the no-go zone counts as unsailable. The paper's boat makes
# little way there: 20 deg outside its no-go angle (25 deg) its polar gives 18 % of its
# top speed, and the campaign's boats on the Solent sailed 30 to 35 deg off the wind at a
# median 0.30 times the wind's speed, against 1.9 at 45 to 50. With 8 deg, a list's first
# sailable heading in a head wind was often such a crawl, the boats lay in irons on it
# (623 of 787 failures of a Solent design), and the design validated at 61.6 % arrival;
# with 20, 71.0 and 84.7 % in two designs (docs/design.md)
SAIL_MARGIN_DEG = 20.0
WIND_STEP_DEG = 5.0
MAX_RAY_STEPS = 300
FAR_SPACING = 6.0  # far from the route, sites are up to this many route spacings apart
SAFE_LISTED = 0.9  # lists whose every heading is safe from this much of the cell come first
UNSAFE = -10.0  # worth of a heading that can reach land, per unit of unsafe fraction
NONE_SAILABLE = -5.0  # worth of a wind for which no heading of the list can be sailed
TRY_COST = 0.05  # worth lost for each unsailable heading tried first (a boat steered into
# the wind stops, and with no way on nothing turns it: in irons)


@dataclass(frozen=True)
class Field:
    """A scalar field on the raster's nodes (node (i, j) at x0 + i res, y0 + j res)."""

    values: np.ndarray  # [ny, nx]
    x0: float
    y0: float
    res: float

    def at(self, x, y) -> np.ndarray:
        """Value at the nearest node (inf outside the raster)."""
        ny, nx = self.values.shape
        i = np.rint((np.asarray(x) - self.x0) / self.res).astype(np.int64)
        j = np.rint((np.asarray(y) - self.y0) / self.res).astype(np.int64)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        v = self.values[np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1)]
        return np.where(inside, v, np.inf if v.dtype.kind == "f" else -1)

    def xy(self) -> tuple[np.ndarray, np.ndarray]:
        ny, nx = self.values.shape
        return np.meshgrid(self.x0 + self.res * np.arange(nx), self.y0 + self.res * np.arange(ny))


def clearance(cm) -> Field:
    """Distance (m) to the nearer of land and the area's edge, at each node."""
    v = np.minimum(np.asarray(cm.land_sdf.values), np.asarray(cm.area_sdf.values))
    return Field(v, float(cm.land_sdf.x0), float(cm.land_sdf.y0), float(cm.land_sdf.res))


def shore_scale(cm) -> float:
    """How far off the shore the cost to go stops caring (m): a tenth of the straight
    distance from start to target, between 4 raster cells and 500 m."""
    d = math.dist(cm.mission.start, cm.mission.target)
    return float(np.clip(0.1 * d, 4.0 * cm.mission.resolution_m, 500.0))


def cost_to_go(cm, source, penalty: float = SHORE_PENALTY) -> Field:
    """Shore-weighted water distance (m) from ``source`` (a point, m) to every node; inf
    where no water path leads (or on land)."""
    from verify.engine.ideal import water_graph

    clear = clearance(cm)
    scale = shore_scale(cm)
    cost = 1.0 + penalty * np.clip(1.0 - clear.values / scale, 0.0, 1.0) ** 2
    g = water_graph(cm, cost)
    d = dijkstra(g.graph, directed=False, indices=g.node(source))
    return Field(d.reshape(g.ok.shape), g.x0, g.y0, g.res)


def place_sites(cm, to_target: Field, from_start: Field, spacing_m: float) -> np.ndarray:
    """[S, 2] reference points (m): the target first, then greedily over the reachable
    water (clear of the hull margin by two raster cells), nearest the route first; a
    candidate is taken when no site is nearer than the local spacing: ``spacing_m`` on
    the route, growing with the detour through the point, at most the clearance there
    (but not under 3 raster cells) near the route, and finer near the target."""
    m = cm.mission
    clear = clearance(cm)
    res = clear.res
    stride = max(1, int(spacing_m / (3.0 * res)))
    xs, ys = clear.xy()
    sl = (slice(None, None, stride), slice(None, None, stride))
    x, y = xs[sl].ravel(), ys[sl].ravel()
    c = clear.values[sl].ravel()
    dt, ds = to_target.values[sl].ravel(), from_start.values[sl].ravel()
    route_len = float(to_target.at(*m.start))
    keep = np.isfinite(dt) & (c > m.hull_margin_m + 2.0 * res)
    x, y, c, dt, ds = x[keep], y[keep], c[keep], dt[keep], ds[keep]
    detour = np.where(np.isfinite(ds), ds + dt - route_len, 4.0 * route_len)
    s = spacing_m * (1.0 + np.clip(detour / (3.0 * spacing_m), 0.0, FAR_SPACING - 1.0))
    # near the route, no cell reaches across land: the spacing stays under the clearance
    near_route = detour < 2.0 * spacing_m
    s = np.where(near_route, np.minimum(s, np.maximum(c, 3.0 * res)), s)
    to_target_m = np.hypot(x - m.target[0], y - m.target[1])
    near_target = np.maximum(m.target_radius_m, 0.6 * to_target_m)
    s = np.minimum(s, np.maximum(near_target, 3.0 * res))
    order = np.argsort(detour + 1e-3 * to_target_m, kind="stable")
    cell = float(np.max(s))
    grid: dict[tuple[int, int], list[int]] = {}
    pts: list[tuple[float, float]] = []

    def free(px, py, r):
        gi, gj = int(px // cell), int(py // cell)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                for k in grid.get((gi + di, gj + dj), ()):
                    if (pts[k][0] - px) ** 2 + (pts[k][1] - py) ** 2 < r * r:
                        return False
        return True

    def add(px, py):
        grid.setdefault((int(px // cell), int(py // cell)), []).append(len(pts))
        pts.append((float(px), float(py)))

    add(*m.target)
    for k in order:
        if free(x[k], y[k], s[k]):
            add(x[k], y[k])
    return np.array(pts)


def owners(points, field: Field) -> np.ndarray:
    """[ny, nx] index of the nearest reference point of every node (the Voronoi cell)."""
    from scipy.spatial import cKDTree

    xs, ys = field.xy()
    _, idx = cKDTree(points).query(np.column_stack([xs.ravel(), ys.ravel()]))
    return idx.reshape(xs.shape)


def cell_samples(i: int, points, owner: np.ndarray, clear: Field, margin: float, n: int = 64):
    """Up to ``n`` water points (m) spread over cell i (its reference point first)."""
    jj, ii = np.nonzero((owner == i) & (clear.values > margin))
    x, y = _spread(clear.x0 + clear.res * ii, clear.y0 + clear.res * jj, n - 1)
    return np.vstack([points[i], np.column_stack([x, y])])


@dataclass(frozen=True)
class HeadingScores:
    """For one site: candidate headings, their safety and their worth for each wind."""

    headings_deg: np.ndarray  # [H] compass bearings
    safe: np.ndarray  # [H] fraction of (cell point, steering error) pairs that stay clear
    progress: np.ndarray  # [H] cost to go made good per metre sailed (about -1 .. 1)
    sailable: np.ndarray  # [H, W] bool: outside the no-go zone and its margin
    worth: np.ndarray  # [H, W] speed (of the fastest) x progress, less UNSAFE x unsafe fraction


def polar_speed(mission):
    """The steady speed as a fraction of the fastest, as a function of the angle off the
    wind (deg); the paper's model makes it the same at every wind speed."""
    from verify.engine.ideal import Polar

    p = Polar(mission)
    twa, rel = np.degrees(p.theta), p.speed / np.max(p.speed)
    return lambda a: np.interp(np.abs(a), twa, rel, left=0.0, right=rel[-1])


def heading_scores(cm, i, points, owner, clear: Field, to_target: Field, no_go_deg, speed):
    """`HeadingScores` of site i of ``points`` (cells from ``owner``); ``speed`` is
    `polar_speed` of the mission."""
    m = cm.mission
    margin = m.hull_margin_m + clear.res
    samples = cell_samples(i, points, owner, clear, margin)
    radius = float(np.max(np.hypot(*(samples - points[i]).T))) + clear.res
    # half a raster cell per step, but at most MAX_RAY_STEPS (memory: a far cell is large)
    step = max(0.5 * clear.res, 2.0 * radius / MAX_RAY_STEPS)
    steps = np.arange(0.0, 2.0 * radius + step, step)
    headings = np.arange(0.0, 360.0, HEADING_STEP_DEG)
    errs = np.array([-STEERING_ERROR_DEG, 0.0, STEERING_ERROR_DEG])
    th = bearing_to_math(headings[:, None] + errs[None, :])  # [H, E]
    ux, uy = np.cos(th), np.sin(th)
    # [H, E, P, K] points along each ray
    qx = samples[None, None, :, 0, None] + ux[..., None, None] * steps
    qy = samples[None, None, :, 1, None] + uy[..., None, None] * steps
    inside = Field(owner, clear.x0, clear.y0, clear.res).at(qx, qy) == i
    in_target = np.hypot(qx - m.target[0], qy - m.target[1]) <= m.target_radius_m
    # the stretch of the ray before it first leaves the cell (or reaches the target)
    before = np.cumprod(inside & ~in_target, axis=-1).astype(bool)
    bad = before & (clear.at(qx, qy) <= margin)
    safe = 1.0 - bad.any(axis=-1).mean(axis=(1, 2))
    look = max(0.5 * radius, 4.0 * clear.res)
    u0x, u0y = ux[:, 1, None], uy[:, 1, None]
    d0 = to_target.at(samples[:, 0], samples[:, 1])[None, :]
    d1 = to_target.at(samples[None, :, 0] + look * u0x, samples[None, :, 1] + look * u0y)
    # a sample cut off from the target (d0 infinite) counts as no progress whatever d1 is
    reached = np.isfinite(d0)
    d0 = np.where(reached, d0, 0.0)
    made = np.clip(np.where(np.isfinite(d1), d0 - d1, -2.0 * look) / look, -2.0, 2.0)
    progress = np.mean(np.where(reached, made, 0.0), axis=1)
    winds = np.arange(0.0, 360.0, WIND_STEP_DEG)
    off = np.abs(bearing_offset(headings[:, None], winds[None, :]))  # TWA
    sailable = off > no_go_deg + SAIL_MARGIN_DEG
    worth = speed(off) * progress[:, None] + UNSAFE * (1.0 - safe[:, None])
    return HeadingScores(headings, safe, progress, sailable, worth)


def unsailable_winds(headings_deg, no_go_deg: float, step_deg: float = 1.0) -> np.ndarray:
    """The winds (compass deg they come from, on a ``step_deg`` grid) for which no heading
    of the list (compass deg) is more than ``no_go_deg`` off the wind: the audit's test
    (`verify.analysis.audit`), where a boat of that cell lies in irons for good."""
    winds = np.arange(0.0, 360.0, step_deg)
    off = np.abs(bearing_offset(np.asarray(headings_deg, float)[:, None], winds[None, :]))
    return winds[~(off > no_go_deg).any(axis=0)]


def list_worth(hs: HeadingScores, lists: np.ndarray, weights=None) -> np.ndarray:
    """Mean worth over the wind grid of ordered heading lists ([T, L] indices into the
    candidates): for each wind, the worth of the first sailable heading of the list,
    less TRY_COST for each heading tried before it; NONE_SAILABLE if none is.
    ``weights`` [W] (summing to 1): a weighted mean instead."""
    value = np.full((lists.shape[0], hs.sailable.shape[1]), NONE_SAILABLE)
    for k in range(lists.shape[1] - 1, -1, -1):  # the first sailable one wins: go backward
        s = hs.sailable[lists[:, k]]
        value = np.where(s, hs.worth[lists[:, k]] - TRY_COST * k, value)
    return value.mean(axis=1) if weights is None else value @ weights


def best_lists(
    hs: HeadingScores, n: int = 8, length: int = 3, min_gap_deg: float = 30.0, weights=None
):
    """The ``n`` best ordered lists of ``length`` candidate headings, at least
    ``min_gap_deg`` apart, that steer differently: ([n, length] compass bearings, [n]
    worths), best first; ``weights`` [W]: their worth weighted over the wind grid
    (`list_worth`), to favour the winds in which boats fail.

    Lists with a sailable heading in every wind of the grid come first (the paper's
    headings "spread wider than the no-go angle"): a list's worth loses only the few
    winds it leaves without one, where a boat would lie in irons for good (a Brest design
    listed [40, 10, 70] in a cove open to the NE, which the audit failed). Among them, lists whose
    every heading is safe from nearly all of the cell (`SAFE_LISTED`) come first, best
    first: a boat can end on any heading of its list (the course check moves
    it on whenever one does not make way), while a list's worth counts each heading only
    in the winds where it is the first sailable one, so a third heading that sails onto
    the shore from half of the cell would cost it little (on the Brest mission designed
    without this, 18 of 128 sites listed one, safe from 51 to 64 % of the cell, and the
    boats that collided sailed such headings). Then the lists of headings that are some
    use (safe from at least half of the cell, or the safest there are); where too few of
    them are far enough apart (a cell hemmed in by land), of all headings, the worth
    weighing their danger. Each list kept steers a heading at least `DISTINCT_DEG` away
    from every better list's for at least `DISTINCT_WINDS` winds of the grid (or sails
    where it cannot): lists that differ by a heading step here and there behave alike,
    and a search among them would not find the other tack that a cell's neighbours
    need."""
    h = len(hs.headings_deg)
    useful = np.nonzero((hs.safe >= 0.5) | (hs.safe == hs.safe.max()))[0]
    idx = _spread_lists(useful, h, length, min_gap_deg)
    if len(idx) == 0:
        idx = _spread_lists(np.arange(h), h, length, min_gap_deg)
    w = list_worth(hs, idx, weights)
    safe = hs.safe[idx].min(axis=1) >= SAFE_LISTED
    covers = hs.sailable[idx].any(axis=1).all(axis=1)  # a sailable heading in every wind
    order = np.lexsort((-w, ~safe, ~covers))  # covering, then all-safe first; best first
    idx, w = idx[order], w[order]
    top, kept = [], []  # indices of the lists kept, and what they steer ([W] each)
    # in blocks, best first: the lists kept are near the top, and a site has tens of
    # thousands of lists (comparing them all with each kept one took most of the time of
    # a design's set-up); a list before the one kept stays unlike-free: the same choice
    for start in range(0, len(idx), UNLIKE_BLOCK):
        block = _steered(hs, idx[start : start + UNLIKE_BLOCK])  # compass deg, NaN: none
        apart = np.full(len(block), np.inf)
        for one in kept:
            apart = np.minimum(apart, _unlike(block, one))
        while len(top) < n:
            free = np.nonzero(apart >= DISTINCT_WINDS)[0]
            if len(free) == 0:
                break
            top.append(start + int(free[0]))  # the best list not like any kept
            kept.append(block[free[0]])
            apart = np.minimum(apart, _unlike(block, kept[-1]))
        if len(top) == n:
            break
    return hs.headings_deg[idx[top]], w[top]


def safer_list(hs: HeadingScores, headings_deg, min_gap_deg: float = 30.0):
    """The list ``headings_deg`` (compass deg) with each heading that can reach land from
    more than a tenth of the cell (safe < `SAFE_LISTED`; a boat can end on any heading of
    its list, and the course check passes a heading that makes way all the way to the
    shore) replaced, in its place in the order, by the candidate heading safe from the
    cell that makes the list worth most, at least ``min_gap_deg`` from the others, the list
    keeping a sailable heading in every wind that it had one for. Returns the list (the
    same one where nothing is unsafe or no safe heading fits)."""
    step = hs.headings_deg[1] - hs.headings_deg[0]
    index = lambda h: int(round(h / step)) % len(hs.headings_deg)  # noqa: E731
    idx = [index(h) for h in headings_deg]
    covered = hs.sailable[idx].any(axis=0)
    for k in range(len(idx)):
        if hs.safe[idx[k]] >= SAFE_LISTED:
            continue
        others = [j for m, j in enumerate(idx) if m != k]
        best, worth = None, -np.inf
        for c in np.nonzero(hs.safe >= SAFE_LISTED)[0]:
            gaps = np.abs(bearing_offset(hs.headings_deg[c], hs.headings_deg[others]))
            if len(others) and gaps.min() < min_gap_deg:
                continue
            trial = idx[:k] + [int(c)] + idx[k + 1 :]
            if (covered & ~hs.sailable[trial].any(axis=0)).any():
                continue  # a wind the list could sail in would have no heading left
            w = float(list_worth(hs, np.array([trial]))[0])
            if w > worth:
                best, worth = int(c), w
        if best is not None:
            idx[k] = best
    return [float(hs.headings_deg[j]) for j in idx]


# two lists steer alike unless, for this many winds of the grid, their headings are this
# far apart (or one list has a sailable heading and the other none)
DISTINCT_WINDS = 6
DISTINCT_DEG = 25.0
UNLIKE_BLOCK = 1024  # lists compared at a time


def _steered(hs: HeadingScores, lists: np.ndarray) -> np.ndarray:
    """[T, W] the heading (compass deg) each list steers in each wind of the grid: its
    first sailable one; NaN where none is."""
    ok = hs.sailable[lists]  # [T, L, W]
    first = np.argmax(ok, axis=1)
    heads = hs.headings_deg[np.take_along_axis(lists, first, axis=1)]
    return np.where(ok.any(axis=1), heads, np.nan)


def _unlike(steer: np.ndarray, one: np.ndarray) -> np.ndarray:
    """[T] for how many winds each row of ``steer`` steers unlike ``one`` ([W])."""
    d = np.abs(bearing_offset(steer, one))
    differ = np.where(
        np.isnan(steer) | np.isnan(one), np.isnan(steer) != np.isnan(one), d >= DISTINCT_DEG
    )
    return differ.sum(axis=1)


def _spread_lists(pool, h: int, length: int, min_gap_deg: float) -> np.ndarray:
    """[T, length] ordered index lists from ``pool`` (of ``h`` candidates round the
    circle) whose headings are pairwise at least ``min_gap_deg`` apart."""
    idx = np.array(np.meshgrid(*[pool] * length, indexing="ij")).reshape(length, -1).T
    gap = HEADING_STEP_DEG * np.abs((idx[:, :, None] - idx[:, None, :] + h // 2) % h - h // 2)
    off_diag = ~np.eye(length, dtype=bool)
    return idx[np.all(np.where(off_diag, gap >= min_gap_deg, True), axis=(1, 2))]


# the site hysteresis a designed site may get (m), narrowest first: the controller's
# default keeps GPS noise along an edge from flipping the site; the widest lets a beat in
# open water tack a kilometre apart
MARGINS_M = (15.0, 40.0, 80.0, 150.0, 250.0, 400.0)
SAMPLES = 256  # start points a margin is checked from, past the cell's edge


def site_margins(cm, points, lists, clear: Field, cap: float = math.inf, floor=0.0) -> np.ndarray:
    """[S] the widest margin of `MARGINS_M` (at most ``cap``, m) each site of ``points``
    can be given with its heading list (compass deg, in ``lists``), see `Margins`; never
    under ``floor`` (m: the controller's own margin, which these replace)."""
    g = Margins(cm, points, clear)
    return np.array([g.given(i, lists[i], cap, floor) for i in range(len(points))])


def capped(cap: float) -> float:
    """The widest of `MARGINS_M` not over ``cap`` (m; the narrowest if all are)."""
    return max([v for v in MARGINS_M if v <= cap] or [MARGINS_M[0]])


class Margins:
    """How wide each site's hysteresis can be made without a boat holding it onto land.

    A boat leaves site i only once another reference point is the margin nearer than
    its own, so it holds i's headings that far past the cell's edge. A margin is
    acceptable when no heading of the site's list, sailed within
    +-``STEERING_ERROR_DEG`` from anywhere a boat can be while it holds the site, comes
    within the hull margin plus a raster cell of land or of the area's edge outside the
    cell itself before the boat leaves the site: the margin must not take a boat near
    land that the cell keeps it off (inside the cell, the offline heading scores weigh
    the danger of each heading)."""

    def __init__(self, cm, points, clear: Field):
        from scipy.spatial import cKDTree

        self.cm, self.points, self.clear = cm, np.asarray(points, float), clear
        self.xs, self.ys = clear.xy()
        near, owner = cKDTree(self.points).query(
            np.column_stack([self.xs.ravel(), self.ys.ravel()])
        )
        self.owner = owner.reshape(self.xs.shape)
        self.near = Field(near.reshape(self.xs.shape), clear.x0, clear.y0, clear.res)
        r = np.hypot(self.xs - self.points[self.owner, 0], self.ys - self.points[self.owner, 1])
        self.cell_r = np.zeros(len(self.points))
        np.maximum.at(self.cell_r, self.owner.ravel(), r.ravel())
        self._cache: dict = {}

    def widest(self, i: int, headings_deg) -> float:
        """The widest acceptable margin of `MARGINS_M` for site i with these headings (m;
        the narrowest when none is)."""
        key = (int(i), tuple(float(h) for h in headings_deg))
        if key not in self._cache:
            self._cache[key] = self._widest(*key)
        return self._cache[key]

    def given(self, i: int, headings_deg, cap: float = math.inf, floor: float = 0.0) -> float:
        """The margin site i gets with these headings (m): `widest`, at most the widest of
        `MARGINS_M` under ``cap``, never under ``floor`` (the controller's own margin,
        which it replaces)."""
        return max(min(self.widest(i, headings_deg), capped(cap)), floor)

    def _widest(self, i: int, headings_deg) -> float:
        m, clear, points = self.cm.mission, self.clear, self.points
        edge = m.hull_margin_m + clear.res
        errs = np.array([-1.0, 0.0, 1.0]) * STEERING_ERROR_DEG
        th = bearing_to_math(np.asarray(headings_deg, float)[:, None] + errs).ravel()
        cell = Field(self.owner, clear.x0, clear.y0, clear.res)
        best = MARGINS_M[0]
        for margin in MARGINS_M:
            reach = self.cell_r[i] + margin + clear.res
            box = (np.abs(self.xs - points[i, 0]) <= reach) & (
                np.abs(self.ys - points[i, 1]) <= reach
            )
            bx, by = self.xs[box], self.ys[box]
            held = self._held(i, bx, by, margin) & (clear.values[box] > edge)
            # start points: the water past the cell's edge that the margin adds (thin:
            # where the danger is), and fewer from the cell itself
            inside = self.owner[box] == i
            sx, sy = (
                np.concatenate(v)
                for v in zip(
                    _spread(bx[held & ~inside], by[held & ~inside], SAMPLES),
                    _spread(bx[held & inside], by[held & inside], SAMPLES // 4),
                    strict=True,
                )
            )
            step = max(0.5 * clear.res, 2.0 * reach / MAX_RAY_STEPS)
            steps = np.arange(0.0, 2.0 * reach + step, step)
            qx = sx[None, :, None] + np.cos(th)[:, None, None] * steps  # [rays, points, steps]
            qy = sy[None, :, None] + np.sin(th)[:, None, None] * steps
            free = np.hypot(qx - m.target[0], qy - m.target[1]) > m.target_radius_m
            near_land = clear.at(qx, qy) <= edge
            held_q = self._held(i, qx, qy, margin, clear.res)
            wide = np.cumprod(held_q & free, axis=-1).astype(bool)
            # land approached outside the cell itself: only the margin took the boat there
            beyond = cell.at(qx, qy) != i
            if np.any(wide & near_land & beyond):
                break
            best = margin
        return best

    def _held(self, i, x, y, margin, slack=0.0) -> np.ndarray:
        """Whether a boat in site i at (x, y) (m) still holds it: no reference point is
        more than ``margin`` nearer than its own. The nearest distance is read at the
        nearest raster node; ``slack`` (m) widens the region by that error, off the
        nodes (a wider region is the safer side)."""
        own = np.hypot(x - self.points[i, 0], y - self.points[i, 1])
        return own - self.near.at(x, y) < margin + slack


def _spread(x, y, n: int):
    """At most ``n`` of the points (x, y), spread evenly through their order."""
    if len(x) > n:
        pick = np.linspace(0, len(x) - 1, n).round().astype(int)
        x, y = x[pick], y[pick]
    return x, y
