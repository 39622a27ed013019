"""Shore guards: where each heading of a site must be given up before it reaches land.

A heading that is safe from most of its cell can still reach the shore from a corner of
it (or from the water past the cell's edge that the site's hysteresis holds): the
offline heading test counts such a heading unsafe only from that part of the cell, and
a list gives it up only when the part is large (`layout.SAFE_LISTED`). A boat ends on any
heading of its list (the first two stall, a wind shift), and the course check passes a
heading that makes way all the way to the shore: those runs were the shipped missions'
collisions.

A guard is a half-plane per heading: heading k is given up where the fix lies more than
``guard_m[k]`` metres from the reference point in the direction ``guard_deg[k]``
(`model.controller.within_guard`: one dot product on board, exported to C with the
table), and the controller takes the next heading within its guard. It is chosen offline
from every raster node where a boat can hold the site (its cell and the water its margin
adds past the edge): a node is in danger on a heading when the heading, sailed within
+-`layout.STEERING_ERROR_DEG`, comes within the hull margin plus a raster cell of land
(or of the area's edge) in the next `BUFFER_M` metres. Of the directions on a
`DIRECTION_STEP_DEG` grid, the guard takes the one whose half-plane through the nearest
node in danger leaves the fewest nodes out of danger beyond it: for a straight shore,
the direction of its normal, which gives up the heading only along that shore. No node
in danger: no guard (inf).
"""

from __future__ import annotations

import math

import numpy as np

from model.angles import bearing_offset, bearing_to_math
from verify.analysis.audit import wind_ranges
from verify.design.layout import STEERING_ERROR_DEG, Margins, clearance

# how far ahead of the boat the land must be for a heading to be given up (m): the boat
# turns onto its next heading in a few boat lengths, and its fix is a few metres off
BUFFER_M = 60.0
DIRECTION_STEP_DEG = 5.0


class Guards(Margins):
    """The shore guards of a site's headings, from where a boat holds the site (its cell
    and the water its margin adds past the edge)."""

    def held_nodes(self, i: int, margin: float):
        """(x, y) (m) of the raster nodes in water where a boat holds site i, its cell and
        ``margin`` metres past its edge."""
        clear, points = self.clear, self.points
        edge = self.cm.mission.hull_margin_m + clear.res
        span = self.cell_r[i] + margin + clear.res
        box = (np.abs(self.xs - points[i, 0]) <= span) & (np.abs(self.ys - points[i, 1]) <= span)
        bx, by = self.xs[box], self.ys[box]
        held = self._held(i, bx, by, margin, clear.res) & (clear.values[box] > edge)
        return bx[held], by[held]

    def of(self, i: int, headings_deg, margin: float, buffer_m: float = BUFFER_M):
        """([H] compass deg, [H] m) the guard of each heading of site i's list (compass
        deg; distance inf: no guard), the site held ``margin`` metres past its edge."""
        clear, points = self.clear, self.points
        edge = self.cm.mission.hull_margin_m + clear.res
        hx, hy = self.held_nodes(i, margin)
        px, py = hx - points[i, 0], hy - points[i, 1]
        steps = np.arange(0.25 * clear.res, buffer_m + 0.25 * clear.res, 0.25 * clear.res)
        errs = np.array([-1.0, 0.0, 1.0]) * STEERING_ERROR_DEG
        grid = np.arange(0.0, 360.0, DIRECTION_STEP_DEG)
        ux, uy = np.cos(bearing_to_math(grid)), np.sin(bearing_to_math(grid))
        along = px[None, :] * ux[:, None] + py[None, :] * uy[:, None]  # [directions, nodes]
        directions, distances = [], []
        for h in headings_deg:
            th = bearing_to_math(float(h) + errs)
            qx = hx[None, :, None] + np.cos(th)[:, None, None] * steps
            qy = hy[None, :, None] + np.sin(th)[:, None, None] * steps
            danger = (clear.at(qx, qy) <= edge).any(axis=(0, 2))
            if not danger.any():
                directions.append(0.0)
                distances.append(math.inf)
                continue
            # each direction's half-plane through its nearest node in danger, less three
            # quarters of a raster cell (every point nearer that node than any other is
            # inside too), and the nodes out of danger it gives up
            c = np.where(danger[None, :], along, np.inf).min(axis=1) - 0.75 * clear.res
            lost = ((along > c[:, None]) & ~danger[None, :]).sum(axis=1)
            k = int(np.argmin(lost))
            directions.append(float(grid[k]))
            distances.append(float(np.floor(c[k])))
        return directions, distances

    def cornered_share(self, i, headings_deg, guards, margin: float, no_go_deg, winds_deg):
        """[W] the share of the water where a boat holds site i (``margin`` m past its
        edge) that its list (compass deg) with ``guards`` ((compass deg, m) per heading)
        leaves cornered in each wind (FROM, compass deg): no heading both sailable and
        within its guard there (`cornered`)."""
        hs = np.asarray(headings_deg, float)
        direction, distance = (np.asarray(v, float) for v in guards)
        hx, hy = self.held_nodes(i, margin)
        th = bearing_to_math(direction)
        along = (hx - self.points[i, 0])[None, :] * np.cos(th)[:, None]
        along = along + (hy - self.points[i, 1])[None, :] * np.sin(th)[:, None]
        free = np.isinf(distance)[:, None] | (along <= distance[:, None])  # [H, nodes]
        off = np.abs(bearing_offset(hs[None, :], np.asarray(winds_deg, float)[:, None]))
        sailable = off > no_go_deg + STEERING_ERROR_DEG  # [winds, H]
        # where some heading is within its guard, in winds where some heading is sailable
        # (the water past every guard, and the winds none of the list can sail, are
        # another flaw, which the controller meets without guards)
        stuck = ~(sailable[:, :, None] & free[None, :, :]).any(axis=1)  # [winds, nodes]
        stuck &= sailable.any(axis=1)[:, None] & free.any(axis=0)[None, :]
        return stuck.mean(axis=1) if stuck.shape[1] else np.zeros(len(off))


class GuardBook:
    """The shore guards of the lists a design search tries, each computed once: a search
    of a mission with guards must judge each list with the guards it will be written
    with (on Brest the guards took the collisions of wide margins away; a list judged
    without them is another controller). ``guards``: `Guards` of the plan's points."""

    def __init__(self, guards: Guards, buffer_m: float):
        self.guards, self.buffer_m, self.cm = guards, float(buffer_m), guards.cm
        self._memo: dict = {}

    @staticmethod
    def _key(i, headings_deg, margin) -> tuple:
        return int(i), tuple(float(h) for h in headings_deg), float(margin)

    def of(self, i: int, headings_deg, margin: float):
        """`Guards.of` site i with this list, held ``margin`` metres past its edge."""
        key = self._key(i, headings_deg, margin)
        if key not in self._memo:
            self._memo[key] = self.guards.of(*key, self.buffer_m)
        return self._memo[key]

    def keep(self, mission, margins) -> None:
        """Take the guards written in ``mission`` (whose sites are the first of the book's
        points; ``margins``: [S] how far past its edge a boat holds each, m) for its own
        lists: a list the search keeps flies as it did."""
        for i, s in enumerate(mission.sites):
            own = (s.guard_deg, s.guard_m)
            if s.guard_m is None:
                own = ([0.0] * len(s.headings_deg), [math.inf] * len(s.headings_deg))
            self._memo[self._key(i, s.headings_deg, margins[i])] = tuple(map(list, own))

    def table(self, lists, margins, width: int):
        """([S, width] direction, rad math convention; [S, width] distance, m, inf: none)
        of the lists (compass deg) held by ``margins`` (m), as `model.controller.
        make_lookup` takes them."""
        direction, distance = np.zeros((len(lists), width)), np.full((len(lists), width), np.inf)
        for i, (hs, mg) in enumerate(zip(lists, margins, strict=True)):
            d, c = self.of(i, hs, mg)
            direction[i, : len(d)] = bearing_to_math(np.asarray(d, float))
            distance[i, : len(c)] = c
        return direction, distance


def mission_guards(cm, buffer_m: float = BUFFER_M):
    """The guards (compass deg, m) of every heading of every site of the compiled mission
    ``cm``, each site held by its own margin (else the controller's): two lists of lists,
    in the sites' order."""
    g = Guards(cm, cm.points, clearance(cm))
    margins = cm.leaving_margins()
    out = [
        g.of(i, s.headings_deg, float(margins[i]), buffer_m) for i, s in enumerate(cm.mission.sites)
    ]
    return [d for d, _ in out], [c for _, c in out]


def cornered(cm, guard_deg, guard_m, no_go_deg: float, wind_step_deg: float = 5.0):
    """Where a site's guards leave no way out. For each site of the compiled mission
    ``cm`` with guards (``guard_deg``, ``guard_m``: compass deg and m per heading, None
    for a site without, as `guard_keys` gives them): the winds (FROM, compass deg, on a
    ``wind_step_deg`` grid) in which its list has a sailable heading (more than
    ``no_go_deg`` plus `layout.STEERING_ERROR_DEG` off the wind: nearer, a boat crawls
    and stalls) but some water where a boat holds the site, and may hold some heading,
    has none both sailable and within its guard, and the largest share of that water so
    cornered. There the controller holds a
    heading past its guard (the wind's estimate comes first) or lies in irons by the
    shore: such runs end on it. Returns {site name: (wind ranges [[from, to], ...] deg,
    share)} for the sites cornered in some wind, the largest share first."""
    g = Guards(cm, cm.points, clearance(cm))
    margins = cm.leaving_margins()
    winds = np.arange(0.0, 360.0, wind_step_deg)
    out = {}
    for i, site in enumerate(cm.mission.sites):
        if guard_m[i] is None:
            continue
        guards = (guard_deg[i], guard_m[i])
        share = g.cornered_share(i, site.headings_deg, guards, float(margins[i]), no_go_deg, winds)
        if share.any():
            out[site.name] = (wind_ranges(winds.tolist(), share > 0), float(share.max()))
    return dict(sorted(out.items(), key=lambda kv: -kv[1][1]))


def guard_keys(cm, buffer_m: float = BUFFER_M) -> dict:
    """The mission file's ``guard_deg`` and ``guard_m`` of every site of ``cm`` (None for
    a site none of whose headings needs a guard), for `mission_file.write_with_site_keys`."""
    keys = [site_guard_keys(d, c) for d, c in zip(*mission_guards(cm, buffer_m), strict=True)]
    return {"guard_deg": [d for d, _ in keys], "guard_m": [c for _, c in keys]}


def site_guard_keys(guard_deg, guard_m) -> tuple:
    """One site's (guard_deg, guard_m) as the mission file writes them: (None, None) where
    no heading's guard acts (every distance inf)."""
    if not np.isfinite(guard_m).any():
        return None, None
    return guard_deg, guard_m


def buffer_of(mission) -> float:
    """The buffer (m) a mission's guards are computed with: its [guards] buffer_m, else
    `BUFFER_M`."""
    return BUFFER_M if mission.guard_buffer_m is None else mission.guard_buffer_m
