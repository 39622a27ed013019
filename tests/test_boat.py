"""Analytic checks of the boat model (paper, section 2.3) and of its two handled edges."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model.angles import deg_to_rad
from model.boat import BoatParams, BoatState, derivatives, euler_step, sail
from model.controller import ControllerParams, make_lookup
from model.environment import WindParams
from model.sensors import SensorParams
from model.step import SimParams, cast_floats, draw_noise, rollout, sim_init

P = BoatParams()


def _boat(theta=0.0, v=0.0, omega=0.0):
    f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    return BoatState(x=f(0.0), y=f(0.0), theta=f(theta), v=f(v), omega=f(omega))


def test_slack_range_is_exactly_sheet_at_or_beyond_the_true_wind_angle():
    # twa = pi - (theta - psi); the sail is tight iff u2 < twa (gamma = cos u2 - cos twa).
    twa, u2 = np.meshgrid(np.linspace(0.0, math.pi, 181), np.linspace(0.0, math.pi / 2, 91))
    a = 2.0
    _, f_s, slack = sail(jnp.asarray(math.pi - twa), 0.0, jnp.asarray(u2), a, P)
    f_s, slack = np.asarray(f_s), np.asarray(slack)
    clear = np.abs(u2 - twa) > 1e-9  # away from the boundary itself (floating point)
    assert np.array_equal(slack[clear], (u2 >= twa)[clear])
    assert np.all(f_s[slack] == 0.0)  # exactly zero, not sin(pi) = 1e-16
    # tight: the sail sits at u2 and pulls p4 a sin(twa - u2)
    tight = ~slack & clear
    assert np.allclose(f_s[tight], P.p4 * a * np.sin(twa - u2)[tight], rtol=1e-12, atol=1e-9)


def test_flapping_sail_gives_no_thrust_and_no_sail_torque():
    rng = np.random.default_rng(1)
    for _ in range(200):
        psi = rng.uniform(-math.pi, math.pi)
        twa = rng.uniform(0.0, 1.2)
        u2 = rng.uniform(twa, math.pi / 2)  # sheet beyond the wind angle: slack
        theta = psi + math.pi - twa * rng.choice([-1, 1])
        s = _boat(theta, v=rng.uniform(0, 5), omega=rng.normal(0, 0.1))
        u1 = rng.uniform(-0.7, 0.7)
        d = derivatives(s, u1, u2, 1.5, psi, 0.0, P)
        f_r = P.p5 * float(s.v) * math.sin(u1)
        # only hull friction and rudder act on v and omega
        assert float(d.v) == pytest.approx(
            (-f_r * math.sin(u1) - P.p2 * float(s.v)) / P.p9, rel=1e-12
        )
        expect_w = (-P.p8 * f_r * math.cos(u1) - P.p3 * float(s.omega)) / P.p10
        assert float(d.omega) == pytest.approx(expect_w, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("psi", [0.0, 1.0, -2.5, math.pi / 2])
def test_dead_downwind_sail_goes_out_and_the_boat_moves(psi):
    u2, a = 0.6, 1.0
    delta_s, f_s, slack = sail(jnp.float64(psi), psi, u2, a, P)  # theta == psi exactly
    assert float(jnp.sin(jnp.float64(psi) - psi)) == 0.0  # the sign(0) case really occurs
    assert not bool(slack) and float(delta_s) == pytest.approx(u2)  # sign(0) = +1
    thrust = float(f_s * jnp.sin(delta_s))
    assert thrust == pytest.approx(P.p4 * a * math.sin(u2) ** 2, rel=1e-12)
    # continuous through the edge: slightly to either side gives the same thrust
    for eps in (1e-9, -1e-9):
        ds, fs, _ = sail(jnp.float64(psi + eps), psi, u2, a, P)
        assert float(fs * jnp.sin(ds)) == pytest.approx(thrust, rel=1e-6)
    # from rest, dead downwind with the rudder straight, the boat gathers way (with
    # sign(0) = 0 it would sit still for ever: no thrust, no torque)
    s, step = _boat(theta=psi), jax.jit(lambda s: euler_step(s, 0.0, u2, a, psi, 0.0, P, 0.1))
    for _ in range(600):
        s = step(s)
    assert float(s.v) > 2.0 and math.hypot(float(s.x), float(s.y)) > 100.0


def test_speed_scales_with_wind_and_drift_is_p1_a():
    s = _boat(theta=0.3, v=0.0)
    d1 = derivatives(s, 0.0, 0.5, 1.0, 2.0, 0.0, P)
    d2 = derivatives(s, 0.0, 0.5, 2.0, 2.0, 0.0, P)
    assert float(d2.v) == pytest.approx(2 * float(d1.v), rel=1e-12)
    # at v = 0 the boat only drifts, p1 * a toward psi
    assert float(d1.x) == pytest.approx(P.p1 * math.cos(2.0)) and float(d1.y) == pytest.approx(
        P.p1 * math.sin(2.0)
    )


def test_euler_step_is_state_plus_dt_times_derivative():
    s = _boat(theta=0.7, v=2.0, omega=0.05)
    d = derivatives(s, 0.1, 0.4, 1.2, -0.5, 0.3, P._replace(p11=100.0))
    n = euler_step(s, 0.1, 0.4, 1.2, -0.5, 0.3, P._replace(p11=100.0), 0.2)
    for f in ("x", "y", "v", "omega"):
        assert float(getattr(n, f)) == pytest.approx(float(getattr(s, f) + 0.2 * getattr(d, f)))
    assert float(n.theta) == pytest.approx(0.7 + 0.2 * 0.05)


# Halving dt: explicit Euler is first order, so the end point moves by O(dt). The closed
# loop adds controller events that shift by up to one tick. Documented tolerances, for
# 10 minutes of sailing (about 1.5 km here): 0.5 % of the distance sailed with fixed
# commands, 1 % in closed loop (measured: 0.17 % and 0.12 %).
DT_HALVING_TOL_OPEN = 0.005
DT_HALVING_TOL_CLOSED = 0.01


def _open_loop_end(dt):
    s = _boat(theta=1.0)
    step = jax.jit(lambda s: euler_step(s, -0.05, 0.6, 0.3, -0.8, 0.0, P, dt))
    for _ in range(round(600 / dt)):
        s = step(s)
    return np.array([float(s.x), float(s.y)])


def test_halving_dt_open_loop():
    a, b = _open_loop_end(0.1), _open_loop_end(0.05)
    dist = np.linalg.norm(b)
    assert dist > 500.0
    assert np.linalg.norm(a - b) < DT_HALVING_TOL_OPEN * dist


def _closed_loop_end(dt):
    heading = deg_to_rad(70.0)
    params = cast_floats(
        SimParams(
            boat=BoatParams(),
            wind=WindParams(a0=0.3, psi0=heading - deg_to_rad(100.0)),
            sensors=SensorParams(),
            controller=ControllerParams(),
            lookup=make_lookup([[0.0, 0.0]], [[heading, heading + 1.5]], [2], jnp.float64),
        ),
        jnp.float64,
    )
    n = round(600 / dt)
    noises = jax.vmap(lambda k: draw_noise(k, (), jnp.float64))(
        jax.random.split(jax.random.key(0), n)
    )
    s0 = sim_init(_boat(theta=heading), params.controller)
    final, info = jax.jit(rollout)(
        s0, noises, params, dt
    )  # noise is unused: perfect sensors, p11 = 0
    assert not bool(jnp.any(info.control.heading_switched))
    return np.array([float(final.boat.x), float(final.boat.y)])


def test_halving_dt_closed_loop():
    a, b = _closed_loop_end(0.1), _closed_loop_end(0.05)
    dist = np.linalg.norm(b)
    assert dist > 500.0
    assert np.linalg.norm(a - b) < DT_HALVING_TOL_CLOSED * dist
