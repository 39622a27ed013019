"""A point boat that sails a plan's heading lists in a steady wind: the design's cheap judge.

The engine's deterministic sweep costs minutes a round on a large coast, so a 15-minute
design there judges a few dozen heading changes with it. Most of a designed mission's
failures on a beat are decided by geometry that needs no dynamics: how each cell's list
hands the boat on to the next (a beat that ping-pongs across one border on two headings
30 m apart, a cell whose first sailable heading leads into a cell that sends the boat
straight back). This model sees that, in seconds for thousands of runs.

The boat moves along its heading at the polar's steady speed, with the wind's drift, and
no dynamics. A heading within the no-go angle plus the layout's margin is given up for the
next of the list after `STALL_S` (the controller's stall check, a boat that turns into the
wind loses its way first); a site change follows the nearest reference point with the
site's hysteresis (a new site must be its margin nearer) and takes the new site's first
heading, or the one the controller's ``resume`` or ``keep_heading`` keep; with
``irons_memory``, a heading within ``irons_skip`` of the wind is skipped for that long
after a stall. A turn of more than 45 deg costs `TURN_S` (the path of the turn is not
sailed: a gybe that sweeps through the next cell is not seen). A step that comes within
the hull margin of land or of the area's edge ends in a collision, one into the target
circle in an arrival. Times are those of the campaign's mean wind (the paper's model
makes every speed proportional to the wind's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.angles import bearing_offset
from verify.design import layout as L

# What a stall and a turn cost the engine's boats, fitted to its times: on the validation
# scenarios of a Solent design (600 of 2048, the point boat on each one's wind and start),
# the engine took 1.07 to 1.14 times the point boat's time off the wind; on a beat 1.37
# to 1.60 with 60 and 10 s, 1.18 to 1.31 with 150 and 60 s (1.11 to 1.25 with 240 and 60).
# On a Marseille design 60 and 10 s already fitted its beats (0.94 to 1.20), and 240 and
# 60 made the point boat slower than the engine (0.77). These are in between.
STALL_S = 90.0  # time lost to a heading inside the no-go zone before the next one (s)
TURN_S = 30.0  # time lost to a heading change of more than 45 deg (s): the turn
SHIFT_PERIOD_S = 1800.0  # a shifting wind swings once in this time (s)
STEP_CELLS = 1.5  # a step sails at most this many raster cells
REACHED, COLLIDED, TIMED_OUT = 1, 2, 3


@dataclass(frozen=True)
class Course:
    """What the point boat needs of a mission: its clearance, its sites and its polar."""

    clear: L.Field  # distance to land or the area's edge (m)
    owner: L.Field  # index of the nearest site at each node
    points: np.ndarray  # [S, 2] reference points (m)
    target: tuple
    radius_m: float
    hull_m: float
    speed: object  # fraction of the fastest speed, of the angle off the wind (deg)
    top_mps: float  # the fastest steady speed at the mean wind (m/s)
    drift_mps: float  # the wind's drift at the mean wind (m/s)
    no_go_deg: float

    @staticmethod
    def of(sailor, points, wind_mps: float) -> Course:
        from verify.engine.ideal import Polar

        m = sailor.cm.mission
        polar = Polar(m)
        owner = L.owners(points, sailor.clear)
        c = sailor.clear
        return Course(
            c,
            L.Field(owner, c.x0, c.y0, c.res),
            np.asarray(points, float),
            tuple(m.target),
            float(m.target_radius_m),
            float(m.hull_margin_m),
            sailor.speed,
            float(np.max(polar.speed)) * wind_mps,
            polar.drift * wind_mps,
            sailor.no_go_deg,
        )


@dataclass(frozen=True)
class Controller:
    """The controller settings the point boat follows (compass deg and s)."""

    resume: bool = False
    keep_heading_deg: float = 0.0
    irons_memory_s: float = 0.0
    irons_skip_deg: float = 30.0

    @staticmethod
    def of(params, extra: dict) -> Controller:
        """From a mission's `ControllerParams` with a plan's overrides (``extra``)."""
        p = params._replace(**extra)
        return Controller(
            bool(p.resume), math.degrees(p.keep_heading), p.irons_memory, math.degrees(p.irons_skip)
        )


@dataclass
class Runs:
    """The outcome of each lane: status (`REACHED`, `COLLIDED`, `TIMED_OUT`), end time
    (s), end position (m) and the time spent in each site ([N, S], s)."""

    status: np.ndarray
    time_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    time_in: np.ndarray


def sail(
    course: Course,
    tables: np.ndarray,
    margins: np.ndarray,
    lane_table: np.ndarray,
    wind_from_deg: np.ndarray,
    start: np.ndarray,
    horizon_s: np.ndarray,
    ctl: Controller = Controller(),
    shift_deg: np.ndarray | None = None,
) -> Runs:
    """Sail every lane to its end. ``tables`` [C, S, H]: heading lists (compass deg, NaN
    past a list's end), ``margins`` [C, S]: each site's hysteresis (m), ``lane_table`` [N]:
    the table of each lane; ``wind_from_deg`` [N], ``start`` [N, 2] (m), ``horizon_s`` [N];
    ``shift_deg`` [N]: the wind swings this far either side of its direction, once every
    `SHIFT_PERIOD_S` (a slow shift: a heading near the no-go zone stalls for part of it)."""
    n = len(lane_table)
    counts = np.sum(np.isfinite(tables), axis=2)
    top = np.nan_to_num(tables)
    dt = STEP_CELLS * course.clear.res / course.top_mps
    w0 = np.asarray(wind_from_deg, float)
    swing = np.zeros(n) if shift_deg is None else np.asarray(shift_deg, float)
    x, y = start[:, 0].astype(float).copy(), start[:, 1].astype(float).copy()
    site = course.owner.at(x, y).astype(np.int64)
    k = np.zeros(n, np.int64)
    t = np.zeros(n)
    lost = np.zeros(n)  # time still to lose before the boat moves (s): stall or turn
    stalled = np.zeros(n)  # time spent stalled on the current heading (s)
    wind_known = np.full(n, -np.inf)  # until when the wind is known from a stall (s)
    left_site, left_k = np.full(n, -1), np.zeros(n, np.int64)
    status = np.zeros(n, np.int8)
    time_in = np.zeros((n, len(course.points)))
    tx, ty = course.target
    a = np.arange(n)
    while len(a):
        c, s = lane_table[a], site[a]
        wa = w0[a] + swing[a] * np.sin(2.0 * np.pi * t[a] / SHIFT_PERIOD_S)
        h = top[c, s, k[a]]
        off = np.abs(bearing_offset(h, wa))
        sailable = off > course.no_go_deg + L.SAIL_MARGIN_DEG
        waiting = lost[a] > 0.0
        lost[a] = np.maximum(lost[a] - dt, 0.0)
        stuck = ~sailable & ~waiting
        stalled[a] = np.where(stuck, stalled[a] + dt, 0.0)
        give_up = stuck & (stalled[a] >= STALL_S)
        if ctl.irons_memory_s > 0:
            wind_known[a] = np.where(give_up, t[a] + ctl.irons_memory_s, wind_known[a])
        moving = sailable & ~waiting
        v = course.top_mps * course.speed(off) * moving
        r = np.radians(h)
        ox, oy = x[a], y[a]
        rw = np.radians(wa)  # the drift blows downwind
        x[a] = ox + dt * (v * np.sin(r) - course.drift_mps * np.sin(rw) * moving)
        y[a] = oy + dt * (v * np.cos(r) - course.drift_mps * np.cos(rw) * moving)
        mx, my = 0.5 * (ox + x[a]), 0.5 * (oy + y[a])
        hit = (course.clear.at(x[a], y[a]) <= course.hull_m) | (
            course.clear.at(mx, my) <= course.hull_m
        )
        home = (np.hypot(x[a] - tx, y[a] - ty) <= course.radius_m) | (
            np.hypot(mx - tx, my - ty) <= course.radius_m
        )
        time_in[a, s] += dt
        t[a] += dt
        known = t[a] < wind_known[a]
        nk = k[a].copy()
        if give_up.any():
            g = give_up
            nk[g] = _next(top, counts, c[g], s[g], nk[g], wa[g], ctl, known[g])
        # a site change: the nearest reference point, its margin nearer than the own one
        j = course.owner.at(x[a], y[a]).astype(np.int64)
        j = np.where(j < 0, s, j)
        own = np.hypot(x[a] - course.points[s, 0], y[a] - course.points[s, 1])
        new = np.hypot(x[a] - course.points[j, 0], y[a] - course.points[j, 1])
        moved = (j != s) & (new < own - margins[c, s])
        k2 = nk.copy()
        if moved.any():
            e, m = a[moved], moved
            first = _entry(top, counts, c[m], j[m], h[m], ctl, left_site[e], left_k[e])
            skipped = _skip(top, counts, c[m], j[m], first, wa[m], ctl)
            k2[m] = np.where(known[m], skipped, first)
            left_site[e], left_k[e] = s[m], nk[m]
            site[e] = j[m]
        turned = np.abs(bearing_offset(top[c, site[a], k2], h)) > 45.0
        lost[a] = np.where(turned & (moving | give_up), TURN_S, lost[a])
        stalled[a] = np.where(k2 != k[a], 0.0, stalled[a])
        k[a] = k2
        status[a] = np.where(
            hit, COLLIDED, np.where(home, REACHED, np.where(t[a] >= horizon_s[a], TIMED_OUT, 0))
        )
        a = a[status[a] == 0]
    return Runs(status, t, x, y, time_in)


def _next(top, counts, c, s, k, w, ctl, known):
    """The heading index after ``k`` of site s's list (after the last, the first), past
    those within ``irons_skip`` of the wind where it is ``known``."""
    nk = (k + 1) % counts[c, s]
    return np.where(known, _skip(top, counts, c, s, nk, w, ctl), nk)


def _skip(top, counts, c, s, k, w, ctl):
    """From index k on, in the list's order, the first heading not within ``irons_skip``
    of the wind (k itself when every heading is that near)."""
    out = k.copy()
    found = np.zeros(len(k), bool)
    for step in range(top.shape[2]):
        kk = (k + step) % counts[c, s]
        far = np.abs(bearing_offset(top[c, s, kk], w)) >= ctl.irons_skip_deg
        out = np.where(~found & far, kk, out)
        found |= far
    return out


def _entry(top, counts, c, j, h, ctl, left_site, left_k):
    """The heading index a boat takes on entering site j on heading h: the first,
    unless ``resume`` brings it back to the one it held when it last left j, or
    ``keep_heading`` keeps the listed heading nearest h."""
    first = np.zeros(len(j), np.int64)
    if ctl.keep_heading_deg > 0:
        gaps = np.abs(bearing_offset(top[c, j], h[:, None]))
        gaps = np.where(np.arange(top.shape[2])[None, :] < counts[c, j][:, None], gaps, np.inf)
        near = np.argmin(gaps, axis=1)
        first = np.where(np.min(gaps, axis=1) <= ctl.keep_heading_deg, near, first)
    if ctl.resume:
        first = np.where(left_site == j, left_k, first)
    return first
