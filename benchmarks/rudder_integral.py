"""Steady heading error against the sail's trim, with and without the integral rudder.

    .venv/bin/python benchmarks/rudder_integral.py [--ki 0.3] [--wind 0.3]

The paper's boat with the controller's own rudder law (`model.controller.rudder_law` and
`integrate_error`), no noise and no waves, holding a fixed target heading at a fixed
sheet for 15 minutes; the error is the mean of target - heading over the last 5 minutes
(deg; > 0: the boat sits to starboard of its target). A proportional rudder leaves the
error that balances the sail's torque; the integral removes it.
"""

from __future__ import annotations

import argparse
import math

import jax
import jax.numpy as jnp

from model.angles import deg_to_rad, wrap_pi
from model.boat import BoatParams, BoatState, euler_step
from model.controller import ControllerParams, integrate_error, rudder_law

DT, SECONDS, LAST = 0.1, 900.0, 300.0


def steady_error(angle_off_deg: float, sheet_deg: float, ki: float, wind: float) -> float:
    """Mean heading error (deg) over the last LAST seconds, target at ``angle_off_deg``
    from dead downwind."""
    cp = ControllerParams(rudder_ki=ki)
    bp = BoatParams()
    psi = 0.0  # the wind blows toward the east
    target = deg_to_rad(angle_off_deg)
    sheet = deg_to_rad(sheet_deg)

    def tick(carry, _):
        b, integral = carry
        e = wrap_pi(target - b.theta)
        integral = integrate_error(integral, e, cp, DT, True)
        u1 = rudder_law(e, cp, integral)
        b = euler_step(b, u1, sheet, wind, psi, 0.0, bp, DT)
        return (b, integral), e

    z = jnp.zeros(())
    start = BoatState(z, z, z + target, z + 1.0, z)
    _, errors = jax.lax.scan(tick, (start, z), None, length=int(SECONDS / DT))
    return math.degrees(float(jnp.mean(errors[-int(LAST / DT) :])))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ki", type=float, default=0.3, help="integral gain to compare (1/s)")
    ap.add_argument("--wind", type=float, default=0.3, help="wind speed a (m/s)")
    args = ap.parse_args()
    print(f"steady heading error (deg), wind {args.wind} m/s, rudder gain 3")
    print(f"{'off downwind':>12} {'sheet':>6} {'ki = 0':>8} {'ki = ' + str(args.ki):>9}")
    for off in (0.0, 45.0, 90.0):
        for sheet in (15.0, 30.0, 45.0, 60.0):
            p = steady_error(off, sheet, 0.0, args.wind)
            i = steady_error(off, sheet, args.ki, args.wind)
            print(f"{off:>12.0f} {sheet:>6.0f} {p:>8.2f} {i:>9.2f}")


if __name__ == "__main__":
    jax.config.update("jax_platform_name", "cpu")
    main()
