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

from model.angles import bearing_to_math
from verify.design.layout import STEERING_ERROR_DEG, Margins, clearance

# how far ahead of the boat the land must be for a heading to be given up (m): the boat
# turns onto its next heading in a few boat lengths, and its fix is a few metres off
BUFFER_M = 60.0
DIRECTION_STEP_DEG = 5.0


class Guards(Margins):
    """The shore guards of a site's headings, from where a boat holds the site (its cell
    and the water its margin adds past the edge)."""

    def of(self, i: int, headings_deg, margin: float, buffer_m: float = BUFFER_M):
        """([H] compass deg, [H] m) the guard of each heading of site i's list (compass
        deg; distance inf: no guard), the site held ``margin`` metres past its edge."""
        m, clear, points = self.cm.mission, self.clear, self.points
        edge = m.hull_margin_m + clear.res
        span = self.cell_r[i] + margin + clear.res
        box = (np.abs(self.xs - points[i, 0]) <= span) & (np.abs(self.ys - points[i, 1]) <= span)
        bx, by = self.xs[box], self.ys[box]
        held = self._held(i, bx, by, margin, clear.res) & (clear.values[box] > edge)
        hx, hy = bx[held], by[held]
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


def guard_keys(cm, buffer_m: float = BUFFER_M) -> dict:
    """The mission file's ``guard_deg`` and ``guard_m`` of every site of ``cm`` (None for
    a site none of whose headings needs a guard), for `mission_file.write_with_site_keys`."""
    dd, cc = mission_guards(cm, buffer_m)
    some = [bool(np.isfinite(c).any()) for c in cc]
    return {
        "guard_deg": [d if s else None for d, s in zip(dd, some, strict=True)],
        "guard_m": [c if s else None for c, s in zip(cc, some, strict=True)],
    }
