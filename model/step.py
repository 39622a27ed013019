"""One simulation step as a short pipeline: environment, sensors, controller, dynamics.

Traced state (`SimState`) is kept apart from parameters (`SimParams`) and from the
step's randomness (`StepNoise`, pre-drawn or drawn from a key by `draw_noise`), so the
step is a pure function that jits, vmaps over scenarios and scans over time. The checks
against a mission (reached, collision, ...) are a stage of the campaign engine, which
knows the map.

Order inside a step of length dt (s):

1. wind: both OU processes advance, giving this step's wind (a, psi);
2. sensors: the outage chains advance, then GPS and compass read the boat's state;
3. controller: one tick on those readings: the Voronoi controller (`model.controller`)
   has no wind input; the line follower (`model.line_following`) also reads a wind vane,
   which is simulated only for it (its noise, from its own stream, is then part of
   `StepNoise`);
4. dynamics: one Euler step of the boat under the commands, the wind and the wave torque.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from model.boat import BoatParams, BoatState, euler_step
from model.controller import (
    ControllerOutput,
    ControllerParams,
    ControllerState,
    Lookup,
    controller_init,
    controller_step,
)
from model.environment import WindParams, WindState, wind_init, wind_now, wind_step
from model.line_following import LineParams, LineState, Route, line_init, line_step
from model.sensors import (
    Readings,
    SensorNoise,
    SensorParams,
    SensorState,
    VaneNoise,
    VaneParams,
    VaneReading,
    VaneState,
    sense,
    sense_vane,
    sensors_init,
    vane_init,
)


class SimState(NamedTuple):
    boat: BoatState
    wind: WindState
    sensors: SensorState
    ctrl: ControllerState | LineState
    vane: VaneState | None = None  # the line follower's wind vane (None: no vane)


class SimParams(NamedTuple):
    """The controller's kind is the type of ``controller``: `ControllerParams` (Voronoi,
    with a `Lookup`) or `LineParams` (line following, with a `Route` and a vane)."""

    boat: BoatParams
    wind: WindParams
    sensors: SensorParams
    controller: ControllerParams | LineParams
    lookup: Lookup | Route
    vane: VaneParams | None = None


class StepNoise(NamedTuple):
    """All randomness of one step (standard normals, and uniforms in [0, 1))."""

    sensors: SensorNoise
    wave: jnp.ndarray  # standard normal: the paper's rand(t)
    wind_shift: jnp.ndarray  # standard normal
    wind_gust: jnp.ndarray  # standard normal
    vane: VaneNoise | None = None  # only where a vane is simulated


class StepInfo(NamedTuple):
    """What happened during a step, for recording and checks."""

    readings: Readings
    control: ControllerOutput
    wind_speed: jnp.ndarray  # a (m/s)
    wind_psi: jnp.ndarray  # psi (rad, toward)
    vane: VaneReading | None = None


def uses_vane(cp) -> bool:
    """Whether a controller of these parameters reads the wind vane (its kind, static)."""
    return isinstance(cp, LineParams)


def sim_init(boat: BoatState, cp: ControllerParams | LineParams) -> SimState:
    """Start of a run: mean wind, sensors up, controller with no site yet."""
    line = uses_vane(cp)
    return SimState(
        boat=boat,
        wind=wind_init(boat.x),
        sensors=sensors_init(boat.x),
        ctrl=line_init(boat.x) if line else controller_init(boat.x, cp),
        vane=vane_init(boat.x) if line else None,
    )


def step(state: SimState, noise: StepNoise, params: SimParams, dt):
    """Advance the whole system by dt (s). Returns ``(SimState, StepInfo)``."""
    wind = wind_step(state.wind, params.wind, dt, noise.wind_shift, noise.wind_gust)
    a, psi = wind_now(wind, params.wind)
    readings, sensors = sense(state.sensors, state.boat, params.sensors, dt, noise.sensors)
    if uses_vane(params.controller):
        seen, vane = sense_vane(state.vane, psi, params.vane, dt, noise.vane)
        ctrl, control = line_step(state.ctrl, readings, seen, params.lookup, params.controller, dt)
    else:
        seen, vane = None, state.vane
        ctrl, control = controller_step(state.ctrl, readings, params.lookup, params.controller, dt)
    u = control.commands
    boat = euler_step(state.boat, u.rudder, u.sheet, a, psi, noise.wave, params.boat, dt)
    return SimState(boat, wind, sensors, ctrl, vane), StepInfo(readings, control, a, psi, seen)


def draw_noise(key, shape=(), dtype=jnp.float32, vane=False) -> StepNoise:
    """Draw one step's `StepNoise` from a JAX key (shape: a batch shape, () for one boat);
    with ``vane``, the vane's noise too (from a key of its own: the rest is unchanged)."""
    kn, ku = jax.random.split(key)
    n = jax.random.normal(kn, (6, *shape), dtype)
    u = jax.random.uniform(ku, (2, *shape), dtype)
    vn = None
    if vane:
        kv_n, kv_u = jax.random.split(jax.random.fold_in(key, 1))
        vn = VaneNoise(
            n=jax.random.normal(kv_n, shape, dtype), u=jax.random.uniform(kv_u, shape, dtype)
        )
    return StepNoise(
        sensors=SensorNoise(gps_nx=n[0], gps_ny=n[1], gps_u=u[0], compass_n=n[2], compass_u=u[1]),
        wave=n[3],
        wind_shift=n[4],
        wind_gust=n[5],
        vane=vn,
    )


def rollout(state: SimState, noises: StepNoise, params: SimParams, dt):
    """Scan `step` over pre-drawn noise with a leading time axis. Returns final state and infos."""
    return jax.lax.scan(lambda s, n: step(s, n, params, dt), state, noises)


def cast_floats(tree, dtype):
    """Cast every floating leaf (and Python float) of a pytree to dtype; integers stay integers.

    Parameters are written as Python floats; under x64 they would silently become float64
    and promote a float32 run, so everything goes through here before it enters jit.
    """

    def cast(leaf):
        if isinstance(leaf, bool):
            return leaf
        if isinstance(leaf, float) or jnp.issubdtype(jnp.result_type(leaf), jnp.floating):
            return jnp.asarray(leaf, dtype)
        return leaf

    return jax.tree.map(cast, tree)
