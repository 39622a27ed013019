"""Candidates for the nearest reference point, per square of a grid: the controller's site
lookup in a few distances instead of one per site.

The controller's site is the reference point nearest the GPS fix (lower index on a tie).
With a hundred sites that search is half of the engine's step (measured: 2.2 against
4.6 M boat-steps/s with the search cut to 6 sites). Offline, for each square of a grid
over the operating area, the table lists every site whose Voronoi cell meets the square
(grown by `SLACK_M`); in the step the boat's square is looked up and only its candidates
are compared. The nearest site over all sites is among them (its cell holds the fix), the
distances are computed exactly as the full search does and the candidates are in
ascending order, so the argmin, ties included, is the same index: the table changes the
cost, never the result (tests/test_site_grid.py checks it against the full search).

Positions off the grid use the square at its edge: the edge squares reach ten times the
area's size (at least `FAR_MIN_M`) beyond the area, so their lists hold every site
whose cell reaches out there. A boat never gets that far (a run ends as escaped when the
boat leaves the area, and a GPS fix is metres from the boat); the lists are exact within
that distance. Where GEOS cannot make the Voronoi cells (degenerate layouts) there is no
table and the full search serves.

The grid's square is the largest (from a quarter of the area's longer side, halving) whose
longest list is at most `MAX_CANDIDATES`, within `MAX_ENTRIES`; where none is, the one
with the shortest longest list, unless that list holds more than half the sites. With no
more sites than `MAX_CANDIDATES` there is no table: the full search is as cheap.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import shapely

MAX_CANDIDATES = 8  # sites compared per step (list length)
MAX_ENTRIES = 2_097_152  # squares x list length: 8 MB of int32 at most
MIN_SQUARE_M = 5.0
# A square is grown by this before its cells are listed: the engine computes in float32,
# so a fix near a square's edge or a cell's edge may be placed on the other side by a few
# millimetres (1 m holds for positions up to thousands of kilometres from the origin).
SLACK_M = 1.0
FAR_MIN_M = 1e5  # the edge squares reach at least this far beyond the area (m)


class SiteGrid(NamedTuple):
    """The lists (see the module docstring). Square (i, j) spans x in
    [x0 + i * size, x0 + (i + 1) * size), y likewise; ``candidates[j, i]`` its list."""

    candidates: np.ndarray  # [ny, nx, K] int32 site indices, ascending, padded by the last
    x0: float  # (m)
    y0: float  # (m)
    size: float  # side of a square (m)
    points: np.ndarray  # [S, 2] the reference points it was made for (m): a check


def _cells(points: np.ndarray, far: float) -> list:
    """Each point's Voronoi cell out to beyond ``far`` (m), in the points' order."""
    env = shapely.box(*(points.min(0) - 2 * far), *(points.max(0) + 2 * far))
    regions = shapely.voronoi_polygons(shapely.MultiPoint(points), extend_to=env)
    polys = shapely.get_parts(regions)
    poly, point = shapely.STRtree(shapely.points(points)).query(polys, predicate="covers")
    order = np.full(len(points), -1)
    order[point] = poly
    if (order < 0).any():
        raise shapely.errors.GEOSException("a reference point outside every Voronoi cell")
    return [polys[k] for k in order]


def _lists(tree, bounds, size, far):
    """[ny, nx] lists of the sites whose cell meets each grown square, and (x0, y0)."""
    minx, miny, maxx, maxy = bounds
    nx = max(1, int(np.ceil((maxx - minx) / size)))
    ny = max(1, int(np.ceil((maxy - miny) / size)))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    lo_x, lo_y = minx + i * size - SLACK_M, miny + j * size - SLACK_M
    hi_x, hi_y = lo_x + size + 2 * SLACK_M, lo_y + size + 2 * SLACK_M
    lo_x[:, 0], lo_y[0, :] = minx - far, miny - far
    hi_x[:, -1], hi_y[-1, :] = maxx + far, maxy + far
    boxes = shapely.box(lo_x.ravel(), lo_y.ravel(), hi_x.ravel(), hi_y.ravel())
    square, site = tree.query(boxes, predicate="intersects")
    counts = np.bincount(square, minlength=nx * ny)
    return square, site, counts, (nx, ny), (minx, miny)


def site_grid(points, bounds) -> SiteGrid | None:
    """The table for reference points ``points`` ([S, 2], m) over ``bounds`` (minx, miny,
    maxx, maxy, m; the operating area's), or None where the full search is as cheap."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) <= MAX_CANDIDATES:
        return None
    side = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    far = max(FAR_MIN_M, 10.0 * side)
    try:
        tree = shapely.STRtree(_cells(points, far))
    except shapely.errors.GEOSException:
        return None
    size, best = side / 4.0, None
    while size >= MIN_SQUARE_M:
        square, site, counts, shape, origin = _lists(tree, bounds, size, far)
        if counts.size * counts.max() > MAX_ENTRIES:
            break
        if best is None or counts.max() < best[2].max():
            best = (square, site, counts, shape, origin, size)
        if counts.max() <= MAX_CANDIDATES:
            break
        size /= 2.0
    if best is None or 2 * int(best[2].max()) > len(points):  # hardly better than the full search
        return None
    square, site, counts, (nx, ny), (x0, y0), size = best
    width = int(counts.max())
    order = np.lexsort((site, square))  # by square, then ascending site
    square, site = square[order], site[order]
    start = np.r_[0, np.cumsum(counts)[:-1]]
    rank = np.arange(len(site)) - start[square]
    lists = np.zeros((nx * ny, width), np.int32)
    lists[square, rank] = site
    # pad with the list's last site: a repeated candidate changes no argmin
    last = lists[np.arange(nx * ny), counts - 1]
    pad = np.arange(width)[None, :] >= counts[:, None]
    lists = np.where(pad, last[:, None], lists)
    return SiteGrid(lists.reshape(ny, nx, width), float(x0), float(y0), float(size), points)
