"""Signed distance rasters and their bilinear lookup inside jit.

A raster holds the exact signed distance to a geometry's boundary at the nodes of a
regular grid (node (i, j) at ``(x0 + i*res, y0 + j*res)``), positive outside the geometry
and negative inside. Between nodes it is interpolated bilinearly; since a distance field
is 1-Lipschitz, the interpolation error is below the cell diagonal everywhere (tested
against shapely's exact distance). Outside the grid the lookup clamps to the edge.

Land rasters are positive in water; the operating area's raster is negated so that it is
positive inside the area.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import shapely

MAX_CELLS = 12_500_000  # 50 MB of float32
SEGMENT_VERTICES = 4
FAR_M = 1e7  # the distance to a boundary that does not exist (m)


class Raster(NamedTuple):
    values: jnp.ndarray  # [ny, nx] signed distance (m)
    x0: jnp.ndarray  # x of node (0, 0) (m)
    y0: jnp.ndarray  # y of node (0, 0) (m)
    res: jnp.ndarray  # node spacing (m)


def grid_shape(bounds, res: float, margin_cells: int = 4):
    """(x0, y0, nx, ny) of a grid covering ``bounds`` (minx, miny, maxx, maxy) with a margin."""
    minx, miny, maxx, maxy = bounds
    x0, y0 = minx - margin_cells * res, miny - margin_cells * res
    nx = int(np.ceil((maxx + margin_cells * res - x0) / res)) + 1
    ny = int(np.ceil((maxy + margin_cells * res - y0) / res)) + 1
    return x0, y0, nx, ny


def signed_distance(geom, x, y) -> np.ndarray:
    """Exact signed distance (m) from points to the boundary of ``geom``: > 0 outside."""
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if geom.is_empty:
        # no boundary at all (open water): far, but finite, so that interpolation stays finite
        return np.full(x.shape, FAR_M)
    coords = []
    for line in getattr(geom.boundary, "geoms", [geom.boundary]):
        c = np.asarray(line.coords)
        for k in range(0, len(c) - 1, SEGMENT_VERTICES):
            coords.append(c[k : k + SEGMENT_VERTICES + 1])
    pieces = [shapely.LineString(c) for c in coords]
    tree = shapely.STRtree(pieces)

    def nearest(chunk):
        pts = shapely.points(x[chunk], y[chunk])
        return tree.query_nearest(pts, return_distance=True, all_matches=False)[1]

    # GEOS releases the GIL: one chunk per core
    chunks = np.array_split(np.arange(len(x)), max(1, min(os.cpu_count() or 1, len(x) // 50_000)))
    with ThreadPoolExecutor(len(chunks)) as pool:
        dist = np.concatenate(list(pool.map(nearest, chunks))) if len(x) else np.zeros(0)
    shapely.prepare(geom)
    inside = shapely.contains_xy(geom, x, y)
    return np.where(inside, -dist, dist)


def build_raster(geom, bounds, res: float, sign: float = 1.0, field: str = "raster") -> Raster:
    """Raster of ``sign * signed_distance(geom)`` over ``bounds`` at spacing ``res`` (m)."""
    x0, y0, nx, ny = grid_shape(bounds, res)
    if nx * ny > MAX_CELLS:
        raise ValueError(
            f"{nx} x {ny} cells at {res:g} m exceed {MAX_CELLS:,} (50 MB); use a coarser "
            f"resolution, at least {res * np.sqrt(nx * ny / MAX_CELLS):.1f} m"
        )
    gx, gy = np.meshgrid(x0 + res * np.arange(nx), y0 + res * np.arange(ny))
    values = sign * signed_distance(geom, gx, gy).reshape(ny, nx)
    return Raster(values.astype(np.float32), np.float64(x0), np.float64(y0), np.float64(res))


def bilinear(r: Raster, x, y):
    """Interpolated raster value at (x, y) (m); works inside jit and vmap.

    ``values`` may carry trailing channels ([ny, nx, C]: several fields on one grid); the
    2 x 2 patch around the point is fetched with one dynamic slice (one gather per lookup
    under vmap, the costly part on a CPU) and the result has the channels' shape.
    """
    return bilinear_with_corner(r, x, y)[0]


def bilinear_with_corner(r: Raster, x, y):
    """`bilinear`, and the raw values at the patch's lower-left node (the cell's own data)."""
    ny, nx = r.values.shape[:2]
    fx = jnp.clip((x - r.x0) / r.res, 0.0, nx - 1.0)
    fy = jnp.clip((y - r.y0) / r.res, 0.0, ny - 1.0)
    i = jnp.clip(jnp.floor(fx).astype(jnp.int32), 0, nx - 2)
    j = jnp.clip(jnp.floor(fy).astype(jnp.int32), 0, ny - 2)
    tx, ty = fx - i, fy - j
    extra = r.values.shape[2:]
    zeros = (jnp.zeros((), jnp.int32),) * len(extra)
    patch = jax.lax.dynamic_slice(r.values, (j, i, *zeros), (2, 2, *extra))
    bottom = (1.0 - tx) * patch[0, 0] + tx * patch[0, 1]
    top = (1.0 - tx) * patch[1, 0] + tx * patch[1, 1]
    return (1.0 - ty) * bottom + ty * top, patch[0, 0]


def stack(*rasters: Raster) -> Raster:
    """Several rasters on the same grid as one raster with channels (one lookup for all)."""
    first = rasters[0]
    for r in rasters[1:]:
        same = r.values.shape == first.values.shape and (r.x0, r.y0, r.res) == (
            first.x0,
            first.y0,
            first.res,
        )
        if not same:
            raise ValueError("rasters on different grids cannot be stacked")
    return first._replace(values=np.stack([r.values for r in rasters], axis=-1))
