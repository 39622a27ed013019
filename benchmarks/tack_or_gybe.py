"""Can the paper's boat change tack? A tack (through the wind) against a gybe (away from it).

The boat sails close-hauled and steady at ``--from-twa`` degrees off the wind; the rudder
then steers it, as the controller's proportional law does (gain ``rudder_gain``, lock
``rudder_max``), to the same angle on the other tack, either the short way (through the
wind: a tack) or the long way round (through dead downwind: a gybe), with the sheet held
at one length the whole time. Calm water, steady wind, no sensor noise: the model alone.

A manoeuvre succeeds when the bow is within 10 deg of the new heading and the boat has
at least half its steady close-hauled speed back, within ``--horizon`` seconds. Printed per
wind speed and sheet: the time it took and the ground it lost to leeward (m; the start
to the end of the manoeuvre, along the wind), or "fails".

    python benchmarks/tack_or_gybe.py [--from-twa 55] [--horizon 900]

Measured (see docs/design.md, "Changing tack"): in light air (0.1 and 0.2 m/s, the lake's
campaign) no tack succeeds at any sheet: the boat loses its way before the bow crosses
the wind and lies in irons; at 0.3 to 0.45 m/s only with the sheet near 30 deg. Gybes
succeed with the sheet at 30 to 60 deg, losing 10 to 140 m to leeward. So in light air
every change of tack that the Voronoi controller makes costs a gybe's circle.
"""

from __future__ import annotations

import argparse
import math

import jax
import jax.numpy as jnp
import numpy as np

from model.angles import deg_to_rad, wrap_pi
from model.boat import BoatParams, BoatState, euler_step
from model.controller import ControllerParams
from model.polar import steady_state

DT = 0.1  # s, the campaigns' step
SPEEDS = (0.1, 0.2, 0.3, 0.45)  # m/s, the model's wind speed
SHEETS_DEG = (15, 20, 30, 45, 60)


def manoeuvre(a, sheet, v0, twa, through_wind, steps, p: BoatParams, cp: ControllerParams):
    """(succeeded, time s, leeward loss m) of one change of tack; the wind blows toward -y."""
    psi = -0.5 * jnp.pi
    start = 0.5 * jnp.pi - twa  # starboard close-hauled (math convention, upwind = +y)
    target = 0.5 * jnp.pi + twa
    s0 = BoatState(x=0.0 * a, y=0.0 * a, theta=start + 0.0 * a, v=v0, omega=0.0 * a)

    def step(carry, _):
        s, done, y_done = carry
        e = wrap_pi(target - s.theta)
        # the long way round: the error taken through the other half of the circle
        e = jnp.where(through_wind, e, jnp.where(e > 0.0, e - 2.0 * jnp.pi, e))
        u1 = -jnp.clip(cp.rudder_gain * e, -cp.rudder_max, cp.rudder_max)
        s = euler_step(s, u1, sheet, a, psi, 0.0, p, DT)
        ok = (jnp.abs(wrap_pi(target - s.theta)) < deg_to_rad(10.0)) & (s.v > 0.5 * v0)
        first = ok & ~done
        y_done = jnp.where(first, s.y, y_done)
        return (s, done | ok, y_done), first

    init = (s0, jnp.zeros_like(a, bool), 0.0 * a)
    (_, done, y_done), firsts = jax.lax.scan(step, init, None, length=steps)
    t = (jnp.argmax(firsts, axis=0) + 1) * DT
    return done, t, -y_done


def table(twa_deg: float, horizon_s: float) -> list[dict]:
    """One row per wind speed, sheet and way round."""
    p, cp = BoatParams(), ControllerParams()
    twa = deg_to_rad(twa_deg)
    run = jax.jit(manoeuvre, static_argnums=(5, 6, 7))
    rows = []
    for a in SPEEDS:
        v0 = steady_state(twa, a, p).speed
        if math.isnan(v0):
            raise SystemExit(f"no steady state {twa_deg:g} deg off a wind of {a:g} m/s")
        grid = [(s, w) for s in SHEETS_DEG for w in (True, False)]
        sheet = jnp.asarray([deg_to_rad(s) for s, _ in grid])
        way = jnp.asarray([w for _, w in grid])
        full = jnp.full(len(grid), 1.0)
        out = run(a * full, sheet, v0 * full, twa * full, way, int(horizon_s / DT), p, cp)
        for (s, w), d, ti, lo in zip(grid, *(np.asarray(o) for o in out), strict=True):
            rows.append(dict(a=a, sheet=s, tack=w, done=bool(d), t=float(ti), lost=float(lo)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-twa", type=float, default=55.0, help="close-hauled angle (deg)")
    ap.add_argument("--horizon", type=float, default=900.0, help="time allowed (s)")
    args = ap.parse_args()
    rows = table(args.from_twa, args.horizon)
    print(f"from {args.from_twa:g} deg off the wind to the other tack, {args.horizon:g} s")
    print("| wind (m/s) | sheet (deg) | tack | gybe |")
    print("|---|---|---|---|")
    cell = {(r["a"], r["sheet"], r["tack"]): r for r in rows}

    def word(r):
        return f"{r['t']:.0f} s, {r['lost']:.0f} m lost" if r["done"] else "fails"

    for a in SPEEDS:
        for s in SHEETS_DEG:
            print(f"| {a:g} | {s} | {word(cell[a, s, True])} | {word(cell[a, s, False])} |")
    tacks = sum(r["done"] for r in rows if r["tack"])
    gybes = sum(r["done"] for r in rows if not r["tack"])
    n = len(rows) // 2
    print(f"tacks that succeed: {tacks} of {n}; gybes: {gybes} of {n}")


if __name__ == "__main__":
    main()
