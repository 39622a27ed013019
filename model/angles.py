"""Angle conventions: the one place where angles change convention.

Inside `model/` every angle is in radians, mathematical convention: counter-clockwise
from east (x axis), exactly as in the paper's equations. The wind angle ``psi`` is the
direction the wind blows TOWARD (the drift term ``p1*a*(cos psi, sin psi)`` pushes the
boat that way).

In every file a person reads or writes (missions, campaigns, reports, command line):

* headings are compass bearings in degrees: 0 = north, 90 = east, clockwise;
* wind is the meteorological FROM bearing in degrees: wind from 270 (west) blows toward
  the east, i.e. ``psi = 0``.

The functions only use arithmetic and ``%``, so they work unchanged on Python floats,
numpy arrays and traced JAX arrays (all three use floored modulo).
"""

from __future__ import annotations

import math

PI = math.pi
TWO_PI = 2.0 * math.pi
_DEG = math.pi / 180.0


def wrap_pi(angle):
    """Wrap an angle in radians to [-pi, pi)."""
    return (angle + PI) % TWO_PI - PI


def wrap_360(deg):
    """Wrap an angle in degrees to [0, 360)."""
    return deg % 360.0


def bearing_offset(a_deg, b_deg):
    """Signed difference ``a - b`` of two bearings (degrees), in [-180, 180)."""
    return (a_deg - b_deg + 180.0) % 360.0 - 180.0


def bearing_to_math(bearing_deg):
    """Compass bearing (degrees, 0 = north, clockwise) -> math angle (radians, CCW from east)."""
    return wrap_pi((90.0 - bearing_deg) * _DEG)


def math_to_bearing(theta_rad):
    """Math angle (radians, CCW from east) -> compass bearing in degrees, in [0, 360)."""
    return wrap_360(90.0 - theta_rad / _DEG)


def wind_from_to_psi(wind_from_deg):
    """Wind FROM bearing (degrees) -> psi, the math angle it blows TOWARD (radians)."""
    return bearing_to_math(wind_from_deg + 180.0)


def psi_to_wind_from(psi_rad):
    """psi (radians, math angle the wind blows toward) -> wind FROM bearing in degrees, [0, 360)."""
    return wrap_360(math_to_bearing(psi_rad) + 180.0)


def true_wind_angle(theta_rad, psi_rad):
    """Angle between the bow and the direction the wind comes from, radians in [0, pi].

    0 = bow straight into the wind, pi = dead downwind. Same on both tacks.
    """
    return abs(wrap_pi(theta_rad - psi_rad - PI))


def deg_to_rad(deg):
    """Plain degrees -> radians (angle differences: tolerances, no-go cones, rudder limits)."""
    return deg * _DEG


def rad_to_deg(rad):
    """Plain radians -> degrees (angle differences)."""
    return rad / _DEG
