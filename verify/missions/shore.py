"""Exact clearance near a boundary: for every raster cell near the shore, the few
boundary segments that can be nearest to any point of the cell.

The bilinear raster (`raster.py`) is off by up to a cell near the shore, where the
distance field has a kink; there the collision verdict and the minimum clearance must be
exact. Offline, for every cell of the raster grid whose corners lie within ``band_m`` of
a boundary, we list every segment of that boundary that can be the nearest one to some
point of the cell; in the step, the boat's cell's segments give the exact signed
distance with a handful of point-to-segment distances, and cells outside the band keep
the raster (their clearance is at least ``band_m`` minus a cell diagonal, far from any
hull margin).

Why the list is complete: let U bound the distance to the boundary over the whole cell
(the smallest corner distance plus the cell diagonal, since a distance is 1-Lipschitz).
The nearest segment of any point p of the cell is at most |d(p)| <= U from p, hence at
most U from the cell, so every segment within U of the cell (shapely's exact
box-to-segment distance) is listed.

Layout (one fixed shape, so one gather per step under vmap): ``index`` [ny-1, nx-1] int32
gives each cell's row of ``table`` (-1: outside every band); ``table`` [rows, K, 5] holds
each segment as its start (ax, ay) and its vector (ex, ey) in metres and its channel (0:
land, 1: the operating area's edge), padded with ``PAD_M``-far degenerate segments. In
the engine the index travels as a third channel of the raster, so the patch gather that
reads the raster also reads the cell's row. The sign comes from the side of the nearest
segment: polygons are oriented with their interior on the left (shapely
``orient_polygons``), so a point left of its nearest segment is inside.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import shapely

from verify.missions.raster import Raster

DEFAULT_BAND_CELLS = 3  # exact within 3 cells of a boundary (75 m at 25 m)
K_LAND = 16  # segments per cell for the land
K_AREA = 4  # and for the operating area's edge (a simple polygon)
PAD_M = 1e7  # where padding segments sit (m): never the nearest
TIE_M = 1e-3  # distances this close count as a tie for the sign (m)


class ShoreTable(NamedTuple):
    index: np.ndarray  # [ny-1, nx-1] int32, row of each cell in ``table``, -1 outside the band
    table: np.ndarray  # [rows, K, 5] float32: ax, ay, ex, ey (m), channel (0 land, 1 area)
    band_m: float


class TooDetailed(ValueError):
    """The coast has more segments near one cell than the table holds."""


def boundary_segments(geom) -> np.ndarray:
    """[n, 4] segments (ax, ay, bx, by) of a polygon's boundary, interior on the left."""
    if geom.is_empty:
        return np.zeros((0, 4))
    geom = shapely.orient_polygons(geom, exterior_cw=False)
    rings = shapely.get_rings(shapely.get_parts(geom))
    segs = []
    for ring in rings:
        c = shapely.get_coordinates(ring)
        segs.append(np.hstack([c[:-1], c[1:]]))
    s = np.vstack(segs)
    return s[np.any(s[:, :2] != s[:, 2:], axis=1)]  # no zero-length pieces


def _cell_candidates(segs: np.ndarray, raster: Raster, band_m: float):
    """(cells, cell index pairs (j, i), segment ids): every segment that may be nearest."""
    v = np.abs(np.asarray(raster.values, np.float64))
    corner_min = np.minimum.reduce([v[:-1, :-1], v[:-1, 1:], v[1:, :-1], v[1:, 1:]])
    res = float(raster.res)
    js, is_ = np.nonzero(corner_min <= band_m)
    if len(js) == 0 or len(segs) == 0:
        return js, is_, np.zeros(0, np.int64), np.zeros(0, np.int64)
    x0, y0 = float(raster.x0) + is_ * res, float(raster.y0) + js * res
    boxes = shapely.box(x0, y0, x0 + res, y0 + res)
    bound = corner_min[js, is_] + res * np.sqrt(2.0)
    lines = shapely.linestrings(segs.reshape(-1, 2, 2))
    tree = shapely.STRtree(lines)
    cell, seg = tree.query(boxes, predicate="dwithin", distance=bound)
    return js, is_, cell, seg


def _finer_resolution(segs, raster: Raster, band_m: float, k: int, worst) -> float:
    """A resolution (m) at which the densest cell's neighbourhood fits ``k`` segments."""
    res = float(raster.res)
    j, i = worst
    for f in (2, 4, 8, 16, 32):
        r = res / f
        x0, y0 = float(raster.x0) + i * res, float(raster.y0) + j * res
        n = f + 1
        gx, gy = np.meshgrid(x0 + r * np.arange(n), y0 + r * np.arange(n))
        lines = shapely.linestrings(segs.reshape(-1, 2, 2))
        d = shapely.distance(shapely.points(gx.ravel(), gy.ravel())[:, None], lines[None, :])
        dmin = d.min(axis=1).reshape(n, n)
        corner_min = np.minimum.reduce([dmin[:-1, :-1], dmin[:-1, 1:], dmin[1:, :-1], dmin[1:, 1:]])
        worst_count = 0
        for jj in range(f):
            for ii in range(f):
                if corner_min[jj, ii] > band_m:
                    continue
                box = shapely.box(x0 + ii * r, y0 + jj * r, x0 + (ii + 1) * r, y0 + (jj + 1) * r)
                near = shapely.distance(box, lines) <= corner_min[jj, ii] + r * np.sqrt(2.0)
                worst_count = max(worst_count, int(near.sum()))
        if worst_count <= k:
            return r
    return res / 64


def _slots(segs, raster, band_m, k, what):
    js, is_, cell, seg = _cell_candidates(segs, raster, band_m)
    counts = np.bincount(cell, minlength=len(js))
    if len(counts) and counts.max() > k:
        worst = int(np.argmax(counts))
        finer = _finer_resolution(segs, raster, band_m, k, (js[worst], is_[worst]))
        x = float(raster.x0) + (is_[worst] + 0.5) * float(raster.res)
        y = float(raster.y0) + (js[worst] + 0.5) * float(raster.res)
        raise TooDetailed(
            f"the {what} has {counts.max()} segments that may be nearest within one "
            f"{float(raster.res):g} m cell (at x={x:.0f}, y={y:.0f} m), more than the {k} the "
            f"exact clearance table holds; use resolution_m = {np.floor(finer * 10) / 10:g} "
            "or finer, or simplify the coastline"
        )
    return js, is_, cell, seg


def build_shore_table(
    land, area, land_sdf: Raster, area_sdf: Raster, band_cells: int = DEFAULT_BAND_CELLS
) -> ShoreTable:
    """The table for a mission's land and operating area, on the grid of their rasters
    (only the rasters' magnitudes are used, so either sign convention will do).

    The table is as wide as the busiest cell needs (at most ``K_LAND + K_AREA``), so a
    simple coast costs few distances per step. Raises `TooDetailed` when some cell has
    more candidate segments than ``K_LAND`` (``K_AREA``).
    """
    res = float(land_sdf.res)
    band_m = band_cells * res
    ny, nx = np.asarray(land_sdf.values).shape[:2]
    parts = []
    for channel, (geom, sdf, k, what) in enumerate(
        (
            (land, land_sdf, K_LAND, "coastline"),
            (area, area_sdf, K_AREA, "operating area's edge"),
        )
    ):
        segs = boundary_segments(geom)
        js, is_, cell, seg = _slots(segs, sdf, band_m, k, what)
        flat = js.astype(np.int64) * (nx - 1) + is_
        parts.append((segs, flat[cell], seg, channel))
    cells = np.concatenate([p[1] for p in parts])
    rows_of = np.unique(cells)
    index = np.full((ny - 1) * (nx - 1), -1, np.int32)
    index[rows_of] = np.arange(len(rows_of), dtype=np.int32)
    row = index[cells]
    seg_xy = np.concatenate([p[0][p[2]] for p in parts]) if len(cells) else np.zeros((0, 4))
    chan = np.concatenate([np.full(len(p[1]), p[3]) for p in parts])
    order = np.lexsort((chan, row))
    row, seg_xy, chan = row[order], seg_xy[order], chan[order]
    slot = np.arange(len(row)) - np.searchsorted(row, row)
    width = int(slot.max()) + 1 if len(slot) else 1
    table = np.zeros((len(rows_of) + 1, width, 5), np.float64)
    table[:, :, :2] = PAD_M
    table[row, slot, :2] = seg_xy[:, :2]
    table[row, slot, 2:4] = seg_xy[:, 2:] - seg_xy[:, :2]
    table[row, slot, 4] = chan
    return ShoreTable(index.reshape(ny - 1, nx - 1), table.astype(np.float32), band_m)


def signed_segment_distance(row, x, y):
    """Exact signed distances (m) from (x, y) to the land and to the area's edge, from one
    cell's row of segments ([K, 5]); positive outside each polygon. Works inside jit.

    Returns ``(land, area)``; a channel with no segment in the row gives about ``PAD_M``.
    """
    ax, ay, ex, ey, chan = (row[:, c] for c in range(5))
    px, py = x - ax, y - ay
    ee = ex * ex + ey * ey
    t = jnp.clip((px * ex + py * ey) / jnp.where(ee > 0.0, ee, 1.0), 0.0, 1.0)
    dx, dy = px - t * ex, py - t * ey
    d = jnp.sqrt(dx * dx + dy * dy)
    # distance to the segment's line, > 0 on its left (inside): at a shared vertex both
    # segments are equally near, and the one whose line is farther tells the side
    perp = (ex * py - ey * px) / jnp.sqrt(jnp.where(ee > 0.0, ee, 1.0))

    def channel(c):
        dc = jnp.where(chan == c, d, 2.0 * PAD_M)
        dmin = jnp.min(dc)
        tied = dc <= dmin + TIE_M
        k = jnp.argmax(jnp.where(tied, jnp.abs(perp), -1.0))
        return jnp.where(perp[k] > 0.0, -dmin, dmin)

    return channel(0.0), channel(1.0)


def with_index(sdf: Raster, shore: ShoreTable) -> Raster:
    """The two-channel raster with the shore index as a third channel (a float: exact up
    to 2**24 rows), so that one patch gather reads both; the last row and column, which
    start no cell, hold -1."""
    ny, nx = sdf.values.shape[:2]
    idx = np.full((ny, nx), -1.0, np.float32)
    idx[:-1, :-1] = shore.index
    return sdf._replace(values=np.concatenate([sdf.values, idx[..., None]], axis=-1))


def clearance(sdf: Raster, table, x, y):
    """Signed distances (m) at (x, y) to land (> 0 in water) and to the area's edge (> 0
    inside): exact within the band, bilinear outside it. ``sdf`` has three channels (land,
    area, shore index: `with_index`). Works inside jit and vmap.
    """
    from verify.missions.raster import bilinear_with_corner

    raster, corner = bilinear_with_corner(sdf, x, y)
    ny, nx = sdf.values.shape[:2]
    fx, fy = (x - sdf.x0) / sdf.res, (y - sdf.y0) / sdf.res
    on_grid = (fx >= 0.0) & (fx < nx - 1) & (fy >= 0.0) & (fy < ny - 1)
    r = jnp.where(on_grid, corner[2], -1.0).astype(jnp.int32)
    land, area = signed_segment_distance(table[jnp.maximum(r, 0)], x, y)
    near = r >= 0
    land = jnp.where(near & (jnp.abs(land) < 0.5 * PAD_M), land, raster[0])
    inside = jnp.where(near & (jnp.abs(area) < 0.5 * PAD_M), -area, raster[1])
    return land, inside
