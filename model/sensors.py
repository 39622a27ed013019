"""GPS and compass: noisy readings with outages. There is no wind sensor.

Each sensor is either up or down; the state flips as a two-state Markov chain sampled
once per step: an up sensor fails with probability ``1 - exp(-rate * dt)`` (``rate`` is
outages per second) and a down sensor recovers with probability ``1 - exp(-dt / mean)``
(``mean`` is the mean outage duration in seconds). The flip happens first, then the
reading is taken, so a sensor that fails this step gives no reading this step.

A reading is always computed (finite), and ``*_ok`` says whether the controller may use
it; the controller never looks at a reading whose flag is False.

Randomness comes in as pre-drawn standard normals and uniforms in [0, 1).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from model.angles import wrap_pi
from model.boat import BoatState


class SensorParams(NamedTuple):
    """Sensor quality. Defaults are a perfect GPS and compass."""

    gps_sigma: float = 0.0  # std of GPS position noise, per axis (m)
    gps_dropout_rate: float = 0.0  # GPS outages per second (1/s)
    gps_outage_mean: float = 10.0  # mean GPS outage duration (s), > 0
    compass_sigma: float = 0.0  # std of compass noise (rad)
    compass_bias: float = 0.0  # constant compass bias (rad), added to the true heading
    compass_dropout_rate: float = 0.0  # compass outages per second (1/s)
    compass_outage_mean: float = 10.0  # mean compass outage duration (s), > 0


class SensorState(NamedTuple):
    """Whether each sensor is up."""

    gps_ok: jnp.ndarray  # bool
    compass_ok: jnp.ndarray  # bool


class Readings(NamedTuple):
    """What the on-board controller receives each tick: GPS and compass, nothing else."""

    gps_x: jnp.ndarray  # east (m)
    gps_y: jnp.ndarray  # north (m)
    gps_ok: jnp.ndarray  # bool: a fix this tick
    compass: jnp.ndarray  # heading (rad, math convention, wrapped to [-pi, pi))
    compass_ok: jnp.ndarray  # bool: a compass reading this tick


class SensorNoise(NamedTuple):
    """Pre-drawn randomness for one step."""

    gps_nx: jnp.ndarray  # standard normal
    gps_ny: jnp.ndarray  # standard normal
    gps_u: jnp.ndarray  # uniform [0, 1): outage chain
    compass_n: jnp.ndarray  # standard normal
    compass_u: jnp.ndarray  # uniform [0, 1): outage chain


def sensors_init(like) -> SensorState:
    """Both sensors up. ``like`` gives the shape."""
    up = jnp.ones(jnp.shape(like), dtype=bool)
    return SensorState(gps_ok=up, compass_ok=up)


def _markov(ok, u, rate, mean, dt):
    """Next up/down state of one sensor."""
    p_fail = -jnp.expm1(-rate * dt)
    p_recover = -jnp.expm1(-dt / mean)
    return jnp.where(ok, u >= p_fail, u < p_recover)


def sense(st: SensorState, boat: BoatState, p: SensorParams, dt, n: SensorNoise):
    """Update the outage chains, then read the sensors. Returns ``(Readings, SensorState)``."""
    gps_ok = _markov(st.gps_ok, n.gps_u, p.gps_dropout_rate, p.gps_outage_mean, dt)
    compass_ok = _markov(
        st.compass_ok, n.compass_u, p.compass_dropout_rate, p.compass_outage_mean, dt
    )
    readings = Readings(
        gps_x=boat.x + p.gps_sigma * n.gps_nx,
        gps_y=boat.y + p.gps_sigma * n.gps_ny,
        gps_ok=gps_ok,
        compass=wrap_pi(boat.theta + p.compass_bias + p.compass_sigma * n.compass_n),
        compass_ok=compass_ok,
    )
    return readings, SensorState(gps_ok=gps_ok, compass_ok=compass_ok)


# --- the wind vane (read by the line-following controller only) -------------------------


class VaneParams(NamedTuple):
    """Wind vane quality. Defaults are a perfect vane that never fails.

    The vane reads the direction the wind blows toward (psi, rad), as the line-following
    controller of Jaulin and Le Bars uses it. Besides noise, bias and outages (the same
    Markov chain as GPS and compass), a vane can stick: from ``stuck_at`` (s into the
    run) on, the reading freezes at its last value, and it still says it is good (a stuck
    vane looks healthy to the controller; an outage does not)."""

    sigma: float = 0.0  # std of vane noise (rad)
    bias: float = 0.0  # constant vane bias (rad)
    dropout_rate: float = 0.0  # vane outages per second (1/s)
    outage_mean: float = 10.0  # mean vane outage duration (s), > 0
    stuck_at: float = float("inf")  # time the vane sticks (s); inf: never


class VaneState(NamedTuple):
    ok: jnp.ndarray  # bool: up (the outage chain)
    last: jnp.ndarray  # the last reading (rad), where a stuck vane stays
    t: jnp.ndarray  # time since the start (s)


class VaneReading(NamedTuple):
    vane: jnp.ndarray  # psi read by the vane (rad, toward, wrapped to [-pi, pi))
    vane_ok: jnp.ndarray  # bool: a vane reading this tick


class VaneNoise(NamedTuple):
    n: jnp.ndarray  # standard normal
    u: jnp.ndarray  # uniform [0, 1): outage chain


def vane_init(like) -> VaneState:
    """Up, reading 0, at time 0. ``like`` gives the shape and dtype."""
    zero = jnp.zeros_like(like)
    return VaneState(ok=jnp.ones(jnp.shape(like), dtype=bool), last=zero, t=zero)


def sense_vane(st: VaneState, psi, p: VaneParams, dt, n: VaneNoise):
    """Update the outage chain, then read the vane (psi: the wind's toward-angle, rad).
    Returns ``(VaneReading, VaneState)``."""
    ok = _markov(st.ok, n.u, p.dropout_rate, p.outage_mean, dt)
    t = st.t + dt
    fresh = wrap_pi(psi + p.bias + p.sigma * n.n)
    value = jnp.where(t >= p.stuck_at, st.last, fresh)
    return VaneReading(vane=value, vane_ok=ok), VaneState(ok=ok, last=value, t=t)
