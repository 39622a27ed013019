"""The line-following controller of Jaulin and Le Bars, which needs a wind vane.

The classic controller that the paper's wind-independent strategy replaces ("A simple
controller for line following of sailboats", Jaulin and Le Bars, 2012-2013), written
from its published form as the public ports of it write it. Per tick, with m the last GPS
fix, the leg from waypoint a to waypoint b, psi the vane's reading (where the wind blows
toward), theta the compass:

- cross-track error e = det((b - a) / |b - a|, m - a) (m, > 0 left of the line);
- the tack q: past half the corridor (|e| > r/2) q = sign(e), else kept;
- phi = angle of b - a; nominal heading theta* = phi - (2 gamma_inf / pi) atan(e / r);
- close-hauled when theta* is in the no-go zone (cos(psi - theta*) + cos(zeta) < 0) or,
  inside the corridor (|e| < r), when the line itself is (cos(psi - phi) + cos(zeta) < 0):
  theta_bar = pi + psi - q zeta; else theta_bar = theta*;
- rudder: delta_r_max sin(theta - theta_bar) when cos(theta - theta_bar) >= 0, else
  delta_r_max sign(sin(theta - theta_bar)); a positive rudder turns the boat clockwise, as
  in the paper's model and in Jaulin's, so the sign needs no change;
- sail: u2 = (pi / 2) ((cos(psi - theta_bar) + 1) / 2) ^ k with k = log(pi / (2 beta)) /
  log 2 (the later variant: the sail is beta across the wind; beta = pi / 4 gives k = 1,
  the first published law).

Changes for the paper's boat. Jaulin's boat has a rudder that beats its sail; the paper's
(p4 = 1500 sail lift against p5 = 70 rudder lift) has a sail whose yaw torque beats the
rudder at the boat's speeds, and the law as published seldom gets it anywhere. Each change
is a setting; ``[line_following] preset = "published"`` (`PUBLISHED`) turns them all off.
Measured on an open-water sweep (3 km to a 150 m circle, every 30 deg of wind at 0.25,
0.35, 0.45 m/s, 4 start headings, no waves: `tests/test_line_following.py`'s mission),
runs that arrive out of 144: 12 as published, 49 with the first change below, 94 with
the second, 127 with all three.

- ``sheet_max`` (60 deg): the law's sheet is capped there. Dead downwind it eases to 90
  deg, where the sail's arm (p6 - p7 cos 90 deg = 1.1 m; 0.4 m at 60 deg) turns the boat
  up into the wind against a locked rudder.
- ``trim_to_heading``: the law reads the compass instead of theta_bar, so the sail is set
  for where the boat points (a sheet set for a heading 100 deg away stalls or pins it).
- ``tack_aid``: a turn whose short way passes through the wind is a tack; the sheet is
  eased to ``sheet_max`` through it (with a tight sheet this boat has lee helm: at 60 deg
  off the wind the sail held the bow against a locked rudder; eased, the centre of effort
  moves ahead of G and the sail turns the bow through the wind). A turn through the wind
  of more than ``tack_turn_max`` goes the long way round instead (a boat that far from
  the other tack has too little way left by the time its bow reaches the wind). And a
  beat that begins inside the corridor starts on the tack the boat is already on (q is
  otherwise arbitrary there, and the wrong one asks for a tack from rest).

The leg advances to the next waypoint once the boat is past b: (b - a) . (m - b) > 0.
Without a GPS fix the last fix is used; without a compass the rudder holds; without a
vane reading (an outage) the last reading is used. A stuck vane is not seen: its reading
looks good (see `model.sensors.VaneParams`).

What the engine records: ``site`` is the mission's Voronoi cell the last fix lies in (the
line follower does not steer by the cells; the record uses them so that failures are
attributed to the same sites as the Voronoi controller's), ``heading_idx`` is the leg,
``heading_switched`` a change of tack, ``target`` theta_bar.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from model import trig
from model.angles import wrap_pi
from model.controller import WAIT, Commands, ControllerOutput, nearest_site
from model.sensors import Readings, VaneReading


class Route(NamedTuple):
    """The line follower's table: its waypoints and the mission's reference points."""

    waypoints: jnp.ndarray  # [W, 2] (m, local ENU): the start, ..., the target; W >= 2
    points: jnp.ndarray  # [S, 2] the mission's reference points (m), for the record only


class LineParams(NamedTuple):
    """Every number of the line follower, with its default and unit."""

    corridor: float = 30.0  # r: the corridor's half-width (m), > 0
    gamma_inf: float = math.pi / 4  # approach angle far from the line (rad)
    close_hauled: float = math.pi / 3  # zeta: close-hauled angle off the wind (rad)
    rudder_max: float = math.pi / 4  # delta_r_max (rad)
    sail_beta: float = math.pi / 4  # beta: sail angle across the wind (rad), in (0, pi/2)
    # the changes for the paper's boat (see above; 1.0 on, 0.0 off)
    sheet_max: float = math.pi / 3  # the law's mainsheet is capped here (rad)
    trim_to_heading: float = 1.0  # the sail law reads the compass, not theta_bar
    tack_aid: float = 1.0  # tack with the sheet eased, start a beat on the tack one is on
    tack_turn_max: float = math.radians(150.0)  # a larger turn goes the long way (rad)


# The law exactly as published (`[line_following] preset = "published"`).
PUBLISHED = dict(sheet_max=math.pi / 2, trim_to_heading=0.0, tack_aid=0.0)


class LineState(NamedTuple):
    """Everything the line follower remembers between ticks."""

    site: jnp.ndarray  # int32, cell of the last fix (-1 before the first), for the record
    leg: jnp.ndarray  # int32, leg k runs from waypoint k to waypoint k + 1
    q: jnp.ndarray  # the tack: +1.0 or -1.0
    x: jnp.ndarray  # last fix (m)
    y: jnp.ndarray
    fixed: jnp.ndarray  # bool: a fix was ever received
    wind: jnp.ndarray  # last vane reading (rad, toward)
    rudder: jnp.ndarray  # last rudder command (rad), held without compass
    beating: jnp.ndarray  # bool: close-hauled at the last tick

    @property
    def heading_idx(self):
        """The leg, where the Voronoi controller's records keep the heading index."""
        return self.leg


def line_init(like) -> LineState:
    """State before the first tick. ``like`` (a float array) gives shape and dtype."""
    zero = jnp.zeros_like(like)
    izero = jnp.zeros(jnp.shape(like), dtype=jnp.int32)
    return LineState(
        site=izero - 1,
        leg=izero,
        q=zero + 1.0,
        x=zero,
        y=zero,
        fixed=izero > 0,
        wind=zero,
        rudder=zero,
        beating=izero > 0,
    )


def sail_law(psi, theta_bar, lp: LineParams):
    """The mainsheet u2 (rad) for the wind's toward-angle psi and the heading theta_bar."""
    k = jnp.log(jnp.pi / (2.0 * lp.sail_beta)) / jnp.log(2.0)
    law = 0.5 * jnp.pi * (0.5 * (trig.cos(psi - theta_bar) + 1.0)) ** k
    return jnp.minimum(law, lp.sheet_max)


def line_step(ls: LineState, r: Readings, v: VaneReading, route: Route, lp: LineParams, dt):
    """One tick. Returns ``(LineState, ControllerOutput)``. ``dt`` is unused (the law has
    no memory in time) but kept for the same signature as `model.controller`."""
    del dt
    x = jnp.where(r.gps_ok, r.gps_x, ls.x)
    y = jnp.where(r.gps_ok, r.gps_y, ls.y)
    fixed = ls.fixed | r.gps_ok
    psi = jnp.where(v.vane_ok, v.vane, ls.wind)
    last = route.waypoints.shape[0] - 2

    def ends(leg):
        return route.waypoints[leg], route.waypoints[leg + 1]

    a, b = ends(ls.leg)
    past = (b[0] - a[0]) * (x - b[0]) + (b[1] - a[1]) * (y - b[1]) > 0.0
    leg = jnp.where(fixed & past & (ls.leg < last), ls.leg + 1, ls.leg).astype(jnp.int32)
    a, b = ends(leg)
    length = jnp.hypot(b[0] - a[0], b[1] - a[1])
    ux, uy = (b[0] - a[0]) / length, (b[1] - a[1]) / length
    e = ux * (y - a[1]) - uy * (x - a[0])
    outside = fixed & (jnp.abs(e) > 0.5 * lp.corridor)
    phi = jnp.arctan2(uy, ux)
    nominal = phi - (2.0 * lp.gamma_inf / jnp.pi) * jnp.arctan(e / lp.corridor)
    cz = trig.cos(lp.close_hauled)
    beat = (trig.cos(psi - nominal) + cz < 0.0) | (
        (jnp.abs(e) < lp.corridor) & (trig.cos(psi - phi) + cz < 0.0)
    )
    # a beat that begins inside the corridor starts on the tack the boat is on
    side = jnp.where(wrap_pi(r.compass - psi - jnp.pi) >= 0.0, -1.0, 1.0)
    same_tack = (lp.tack_aid > 0.5) & beat & ~ls.beating & r.compass_ok
    q = jnp.where(outside, jnp.sign(e), jnp.where(same_tack, side, ls.q))
    theta_bar = wrap_pi(jnp.where(beat, jnp.pi + psi - q * lp.close_hauled, nominal))
    d = r.compass - theta_bar
    steer = jnp.where(
        trig.cos(d) >= 0.0, lp.rudder_max * trig.sin(d), lp.rudder_max * jnp.sign(trig.sin(d))
    )
    # a turn whose short way (-d) passes through the wind's eye: a tack, or the long way
    eye = wrap_pi(psi + jnp.pi - r.compass)
    turn = wrap_pi(-d)
    crosses = (
        (lp.tack_aid > 0.5) & r.compass_ok & (eye * turn > 0.0) & (jnp.abs(eye) < jnp.abs(turn))
    )
    tacking = crosses & (jnp.abs(turn) <= lp.tack_turn_max)
    steer = jnp.where(crosses & ~tacking, lp.rudder_max * jnp.sign(turn), steer)
    rudder = jnp.where(r.compass_ok, steer, ls.rudder)
    # before the first fix there is no line to follow: rudder amidships
    rudder = jnp.where(fixed, rudder, 0.0)
    trim = jnp.where((lp.trim_to_heading > 0.5) & r.compass_ok, r.compass, theta_bar)
    sheet = jnp.where(tacking, lp.sheet_max, sail_law(psi, trim, lp))
    site = jnp.where(fixed, nearest_site(x, y, route.points), ls.site).astype(jnp.int32)
    new = LineState(site, leg, q, x, y, fixed, psi, rudder, beat)
    no = jnp.zeros(jnp.shape(rudder), dtype=bool)
    out = ControllerOutput(
        commands=Commands(rudder=rudder, sheet=sheet),
        site=site,
        heading_idx=leg,
        phase=jnp.zeros(jnp.shape(leg), jnp.int32) + WAIT,
        target=theta_bar,
        site_changed=(site != ls.site) & (ls.site >= 0),
        heading_switched=q != ls.q,
        sweep_started=no,
    )
    return new, out
