"""The boat's polar: steady speed through the water against the true wind angle.

For a true wind angle ``twa`` (0 = bow into the wind, pi = dead downwind) a steady state
is a straight course, ``omega = 0``, with constant speed: ``dv/dt = 0`` and
``domega/dt = 0`` in the model's own equations (`model.boat.derivatives`). For a sheet
``u2`` and rudder ``u1``, ``dv/dt`` is affine in v, so ``dv/dt = 0`` gives the speed
``v*(u1, u2) = f_s sin(delta_s) / (p2 + p5 sin^2 u1)``; the rudder that holds the heading
is then a root of ``domega/dt(v*, u1) = 0`` with ``|u1| <= rudder_max``. Among the sheets
in ``[sheet_min, sheet_max]`` the polar keeps the one with the largest ``v*`` (a grid,
refined to ``sheet_step`` around the best), and polishes the rudder root with Brent's
method, so every point is an equilibrium of the model to ~1e-12 (the residuals are
returned).

Where no sheet gives a rudder root with positive speed, no steady state exists (the boat
cannot hold that course): that is the no-go zone. The no-go half-angle is the smallest
angle from which every larger angle up to dead downwind has a steady state.

All forces scale with the wind speed a and v* with them, so speeds scale exactly with a
and the sheet and rudder do not depend on it. Computed in float64.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq

from model.angles import deg_to_rad, rad_to_deg
from model.boat import BoatParams, BoatState, derivatives, sail
from model.controller import ControllerParams

_DEFAULT_CP = ControllerParams()


class SteadyState(NamedTuple):
    twa: float  # true wind angle (rad)
    speed: float  # speed through the water (m/s); nan where none exists
    sheet: float  # mainsheet u2 (rad)
    rudder: float  # rudder u1 (rad) that holds the heading
    residual_v: float  # dv/dt at that point (m/s^2)
    residual_omega: float  # domega/dt at that point (rad/s^2)


def _speed_and_torque(twa, u1, u2, a, p: BoatParams):
    """v*(u1, u2) and domega/dt there, for a boat at true wind angle twa (wind toward psi=0)."""
    theta = jnp.pi - twa
    delta_s, f_s, _ = sail(theta, 0.0, u2, a, p)
    v = f_s * jnp.sin(delta_s) / (p.p2 + p.p5 * jnp.sin(u1) ** 2)
    s = BoatState(x=0.0 * v, y=0.0 * v, theta=theta + 0.0 * v, v=v, omega=0.0 * v)
    d = derivatives(s, u1, u2, a, 0.0, 0.0, p)
    return v, d.omega, d.v


_grid_eval = jax.jit(_speed_and_torque)


def _fastest(twa, a, p, u1, u2):
    """Fastest (speed, sheet, rudder bracket) over a grid of sheets u2 and rudders u1, or None."""
    U2, U1 = np.meshgrid(u2, u1, indexing="ij")
    v, g, _ = (np.asarray(t) for t in _grid_eval(twa, U1, U2, a, p))
    # A root of g between neighbouring rudder values, with the boat moving forward.
    cross = (np.sign(g[:, :-1]) != np.sign(g[:, 1:])) | (g[:, :-1] == 0.0)
    cross &= (v[:, :-1] > 0.0) & (v[:, 1:] > 0.0)
    if not cross.any():
        return None
    # For each sheet the smallest-|rudder| root (least drag), then the fastest sheet.
    mid = np.abs(0.5 * (u1[:-1] + u1[1:]))
    cost = np.where(cross, mid[None, :], np.inf)
    rows = np.arange(len(u2))
    j = np.argmin(cost, axis=1)
    # speed at the root, interpolated inside its bracket, so rows compare fairly
    g0, g1 = g[rows, j], g[rows, j + 1]
    w = np.divide(g0, g0 - g1, out=np.zeros_like(g0), where=g0 != g1)
    v_root = v[rows, j] + w * (v[rows, j + 1] - v[rows, j])
    v_at = np.where(np.isfinite(cost[rows, j]), v_root, -np.inf)
    i = int(np.argmax(v_at))
    return float(u2[i]), float(u1[j[i]]), float(u1[j[i] + 1])


def steady_state(
    twa: float,
    a: float = 1.0,
    p: BoatParams = BoatParams(),
    rudder_max: float = _DEFAULT_CP.rudder_max,
    sheet_min: float = _DEFAULT_CP.sheet_min,
    sheet_max: float = _DEFAULT_CP.sheet_max,
    sheet_step: float = deg_to_rad(0.05),
    rudder_step: float = deg_to_rad(0.1),
) -> SteadyState:
    """Fastest steady state at true wind angle ``twa`` (rad) in wind of speed ``a`` (m/s).

    The sheet is found on a 10x coarser grid first, then on ``sheet_step`` around it.
    Remembered per arguments: every engine, evaluator and audit of a process asks for
    the same polar, and a point costs a few hundred grid evaluations.
    """
    p = BoatParams(*(float(v) for v in p))
    floats = (rudder_max, sheet_min, sheet_max, sheet_step, rudder_step)
    return _steady_state(float(twa), float(a), p, *(float(v) for v in floats))


@functools.lru_cache(maxsize=8192)
def _steady_state(twa, a, p, rudder_max, sheet_min, sheet_max, sheet_step, rudder_step):
    with jax.enable_x64(True):
        u1 = np.linspace(-rudder_max, rudder_max, 2 * round(rudder_max / rudder_step) + 1)
        coarse = np.append(np.arange(sheet_min, sheet_max, 10 * sheet_step), sheet_max)
        best = _fastest(twa, a, p, u1, coarse)
        if best is not None:
            lo = max(sheet_min, best[0] - 10 * sheet_step)
            hi = min(sheet_max, best[0] + 10 * sheet_step)
            best = _fastest(twa, a, p, u1, np.linspace(lo, hi, 21))
        if best is None:
            return SteadyState(twa, math.nan, math.nan, math.nan, math.nan, math.nan)
        sheet, lo, hi = best

        def torque(x):
            return float(_grid_eval(twa, x, sheet, a, p)[1])

        rudder = lo if torque(lo) == 0.0 else brentq(torque, lo, hi, xtol=1e-14, rtol=1e-14)
        speed, res_omega, res_v = (float(t) for t in _grid_eval(twa, rudder, sheet, a, p))
    return SteadyState(twa, speed, sheet, float(rudder), res_v, res_omega)


def polar(
    a: float = 1.0,
    twa_deg=tuple(range(0, 181, 5)),
    p: BoatParams = BoatParams(),
    rudder_max: float = _DEFAULT_CP.rudder_max,
    sheet_min: float = _DEFAULT_CP.sheet_min,
    sheet_max: float = _DEFAULT_CP.sheet_max,
) -> list[SteadyState]:
    """Steady states at each true wind angle in ``twa_deg`` (degrees)."""
    return [steady_state(deg_to_rad(t), a, p, rudder_max, sheet_min, sheet_max) for t in twa_deg]


def no_go_angle(
    a: float = 1.0,
    p: BoatParams = BoatParams(),
    rudder_max: float = _DEFAULT_CP.rudder_max,
    sheet_min: float = _DEFAULT_CP.sheet_min,
    sheet_max: float = _DEFAULT_CP.sheet_max,
    step_deg: float = 5.0,
    tol_deg: float = 0.05,
) -> float:
    """No-go half-angle (rad): the smallest twa from which every larger one is sailable.

    Scans down from dead downwind in ``step_deg`` steps to the first angle without a
    steady state, then bisects the boundary to ``tol_deg``. Returns pi if even dead
    downwind has no steady state.
    """

    def ok(t_deg):
        s = steady_state(deg_to_rad(t_deg), a, p, rudder_max, sheet_min, sheet_max)
        return math.isfinite(s.speed)

    if not ok(180.0):
        return math.pi
    good = 180.0
    while good - step_deg >= 0.0 and ok(good - step_deg):
        good -= step_deg
    bad = good - step_deg
    if bad < 0.0:
        return 0.0
    while good - bad > tol_deg:
        mid = 0.5 * (good + bad)
        if ok(mid):
            good = mid
        else:
            bad = mid
    return deg_to_rad(good)


def polar_table(
    a: float = 1.0,
    twa_deg=tuple(range(0, 181, 5)),
    p: BoatParams = BoatParams(),
    rudder_max: float = _DEFAULT_CP.rudder_max,
    sheet_min: float = _DEFAULT_CP.sheet_min,
    sheet_max: float = _DEFAULT_CP.sheet_max,
) -> dict[str, np.ndarray]:
    """The polar as columns (units in the names); NaN where no steady state exists.

    ``vmg_mps`` is the velocity made good into the wind, ``speed * cos(twa)`` (negative
    when running); ``dv_dt`` and ``domega_dt`` are the model's derivatives at the point.
    """
    pts = polar(a, twa_deg, p, rudder_max, sheet_min, sheet_max)
    col = lambda f: np.array([f(s) for s in pts], dtype=float)  # noqa: E731
    speed = col(lambda s: s.speed)
    twa = np.array(twa_deg, dtype=float)
    return {
        "twa_deg": twa,
        "speed_mps": speed,
        "sheet_rad": col(lambda s: s.sheet),
        "rudder_rad": col(lambda s: s.rudder),
        "sheet_deg": rad_to_deg(col(lambda s: s.sheet)),
        "rudder_deg": rad_to_deg(col(lambda s: s.rudder)),
        "vmg_mps": speed * np.cos(deg_to_rad(twa)),
        "dv_dt": col(lambda s: s.residual_v),
        "domega_dt": col(lambda s: s.residual_omega),
    }
