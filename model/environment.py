"""Wind and waves, pure functions of their state, parameters and pre-drawn noise.

The wind is a constant mean (speed ``a0``, direction ``psi0``) plus two independent
Ornstein-Uhlenbeck processes: a slow direction shift (rad) and a speed gust (m/s). Each
process is given by its stationary standard deviation ``sigma`` and time constant ``tau``
and advanced with the exact OU transition, so its statistics do not depend on dt:

    x' = x * exp(-dt/tau) + sigma * sqrt(1 - exp(-2 dt/tau)) * n,   n ~ N(0, 1)

The wave torque is the paper's ``p11 * rand(t)``; it lives in the boat's derivatives
(`model.boat`), and this module only documents that its ``rand(t)`` is one standard
normal draw per step (``StepNoise.wave``).

Randomness comes in as standard normal draws; nothing here holds a key.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class WindParams(NamedTuple):
    """Wind of one scenario. Angles in the model's convention (see `model.angles`)."""

    a0: float = 1.0  # mean wind speed (m/s); the model's boat makes about 5..8 a (see polar)
    psi0: float = 0.0  # mean direction the wind blows TOWARD (rad, math convention)
    shift_sigma: float = 0.0  # stationary std of the direction shift (rad)
    shift_tau: float = 600.0  # time constant of the direction shift (s), > 0
    gust_sigma: float = 0.0  # stationary std of the speed gusts (m/s)
    gust_tau: float = 30.0  # time constant of the gusts (s), > 0


class WindState(NamedTuple):
    """Current deviations from the mean wind."""

    shift: jnp.ndarray  # direction deviation (rad)
    gust: jnp.ndarray  # speed deviation (m/s)


def wind_init(like) -> WindState:
    """Calm start: the wind begins at its mean. ``like`` gives shape and dtype."""
    zero = jnp.zeros_like(like)
    return WindState(shift=zero, gust=zero)


def ou_step(x, sigma, tau, dt, n):
    """Exact Ornstein-Uhlenbeck transition over dt (s) with a standard normal draw n."""
    decay = jnp.exp(-dt / tau)
    return x * decay + sigma * jnp.sqrt(1.0 - decay * decay) * n


def wind_step(w: WindState, p: WindParams, dt, n_shift, n_gust) -> WindState:
    """Advance both OU processes by dt (s)."""
    return WindState(
        shift=ou_step(w.shift, p.shift_sigma, p.shift_tau, dt, n_shift),
        gust=ou_step(w.gust, p.gust_sigma, p.gust_tau, dt, n_gust),
    )


def wind_now(w: WindState, p: WindParams):
    """The wind the boat feels: ``(a, psi)``, speed (m/s, never negative) and toward-angle (rad)."""
    return jnp.maximum(p.a0 + w.gust, 0.0), p.psi0 + w.shift
