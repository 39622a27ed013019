"""The paper's 5-state sailboat (Xiao, Sliwka, Jaulin 2011, section 2.3), explicit Euler.

State ``(x, y, theta, v, omega)``: position of the centre of gravity G (m, local ENU),
heading theta (rad, math convention), tangential speed through the water v (m/s) and
angular velocity omega (rad/s). Inputs: rudder angle ``u1`` (rad) and mainsheet length
``u2`` (rad: the largest sail angle the sheet allows). Wind: speed ``a`` (m/s) and
direction ``psi`` it blows toward (rad). Everything is a pure function over NamedTuple
pytrees, so it jits and vmaps as it is.

Two edges are handled on purpose rather than left to floating point:

* Slack sail. When ``gamma = cos(theta - psi) + cos(u2) <= 0`` the sheet is loose and
  the sail flaps in the wind: the paper sets ``delta_s = pi - theta + psi``, which makes
  ``f_s = p4*a*sin(pi)``. We return ``f_s = 0`` exactly there (``sin(pi)`` is 1e-16, not 0,
  in floating point), so a flapping sail gives exactly zero thrust and zero sail torque.
* Dead downwind. ``sign(sin(theta - psi))`` is 0 when the boat points straight downwind,
  which would put the sail on the centre line and stop the boat for no physical reason.
  We use ``sign(0) = +1`` (the sail is out on one side, as it would be on a real boat),
  so thrust is continuous through the gybe; only the sail's yaw torque changes sign.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from model import trig
from model.angles import wrap_pi


class BoatParams(NamedTuple):
    """Boat parameters p1..p11 of the paper; defaults are the paper's boat (section 4).

    p11 is not given in the paper: it scales the random wave torque and is a campaign
    variable (0 = calm water).
    """

    p1: float = 0.1  # drift coefficient: leeway speed per unit wind speed (-)
    p2: float = 100.0  # tangential friction between hull and water (N s/m)
    p3: float = 500.0  # angular friction between hull and water (N m s/rad)
    p4: float = 1500.0  # sail lift coefficient (N s/m: force per m/s of wind)
    p5: float = 70.0  # rudder lift coefficient (N s/m: force per m/s of boat speed)
    p6: float = 1.1  # distance from G to the mast along the hull (m)
    p7: float = 1.4  # distance from the mast to the sail's centre of effort (m)
    p8: float = 2.0  # distance from G to the rudder (m)
    p9: float = 1000.0  # mass (kg)
    p10: float = 2000.0  # moment of inertia about G (kg m^2)
    p11: float = 0.0  # wave torque: std of the random yaw torque per step (N m)


class BoatState(NamedTuple):
    """Boat state; each field is a scalar or an [N] array for a batch."""

    x: jnp.ndarray  # east (m)
    y: jnp.ndarray  # north (m)
    theta: jnp.ndarray  # heading (rad, math convention)
    v: jnp.ndarray  # speed through the water along the hull (m/s)
    omega: jnp.ndarray  # yaw rate (rad/s, counter-clockwise positive)


def sail(theta, psi, u2, a, p: BoatParams):
    """Sail angle delta_s (rad) and sail force f_s (N) for a given sheet length u2 (rad).

    Returns ``(delta_s, f_s, slack)``; ``slack`` is True where the sail flaps (f_s == 0).
    """
    rel = theta - psi
    gamma = trig.cos(rel) + trig.cos(u2)
    slack = gamma <= 0.0
    side = jnp.where(trig.sin(rel) >= 0.0, 1.0, -1.0)  # sign(0) = +1: see module docstring
    delta_s = jnp.where(slack, jnp.pi - rel, side * u2)
    f_s = jnp.where(slack, 0.0, p.p4 * a * trig.sin(rel + delta_s))
    return delta_s, f_s, slack


def derivatives(s: BoatState, u1, u2, a, psi, wave, p: BoatParams) -> BoatState:
    """Time derivatives of the state (paper, section 2.3).

    ``wave`` is the paper's rand(t): a standard normal draw, scaled here by p11.
    """
    delta_s, f_s, _ = sail(s.theta, psi, u2, a, p)
    f_r = p.p5 * s.v * trig.sin(u1)
    return BoatState(
        x=s.v * trig.cos(s.theta) + p.p1 * a * trig.cos(psi),
        y=s.v * trig.sin(s.theta) + p.p1 * a * trig.sin(psi),
        theta=s.omega,
        v=(f_s * trig.sin(delta_s) - f_r * trig.sin(u1) - p.p2 * s.v) / p.p9,
        omega=(
            f_s * (p.p6 - p.p7 * trig.cos(delta_s))
            - p.p8 * f_r * trig.cos(u1)
            - p.p3 * s.omega
            + p.p11 * wave
        )
        / p.p10,
    )


def euler_step(s: BoatState, u1, u2, a, psi, wave, p: BoatParams, dt) -> BoatState:
    """One explicit Euler step of length dt (s).

    The heading is wrapped to [-pi, pi) so that a boat that turns circles for hours keeps
    full float32 precision in theta; the dynamics only see cos and sin of it.
    """
    d = derivatives(s, u1, u2, a, psi, wave, p)
    return BoatState(
        x=s.x + dt * d.x,
        y=s.y + dt * d.y,
        theta=wrap_pi(s.theta + dt * d.theta),
        v=s.v + dt * d.v,
        omega=s.omega + dt * d.omega,
    )
