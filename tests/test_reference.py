"""The JAX step against the independent scalar reference (`model.reference`), side by side.

Error measure: |jax - ref| / max(1, |ref|) per field (angles: the wrapped difference).
Discrete fields (site, heading index, phase, flags) must be equal.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from randomized import guard_arrays, random_batch, random_lookup, sample, table

from model import reference
from model.angles import wrap_pi
from model.boat import BoatParams, BoatState
from model.controller import ControllerParams, make_lookup
from model.environment import WindParams
from model.sensors import SensorParams
from model.step import SimParams, cast_floats, draw_noise, rollout, sim_init, step

N_SAMPLES = 3000
ANGLES = {"theta", "compass", "target"}
FLOAT_TOL = {np.float64: 1e-9, np.float32: 1e-4}


def _jax_lookup(lookup, dtype):
    return make_lookup(
        lookup.points,
        lookup.headings,
        lookup.counts,
        dtype,
        margins=lookup.margins,
        guard=guard_arrays(lookup),
    )


def _flatten_jax(new, info, i):
    """One sample of the JAX outputs as {name: python scalar}, named as in the reference."""
    out = {}
    for group, nt in (("boat", new.boat), ("wind", new.wind), ("sensors", new.sensors)):
        out.update({f"{group}.{k}": np.asarray(v)[i] for k, v in nt._asdict().items()})
    out.update({f"ctrl.{k}": np.asarray(v)[i] for k, v in new.ctrl._asdict().items()})
    out.update({f"readings.{k}": np.asarray(v)[i] for k, v in info.readings._asdict().items()})
    c = info.control
    out["control.rudder"] = np.asarray(c.commands.rudder)[i]
    out["control.sheet"] = np.asarray(c.commands.sheet)[i]
    for k in (
        "site",
        "heading_idx",
        "phase",
        "target",
        "site_changed",
        "heading_switched",
        "sweep_started",
    ):
        out[f"control.{k}"] = np.asarray(getattr(c, k))[i]
    out["a"], out["psi"] = np.asarray(info.wind_speed)[i], np.asarray(info.wind_psi)[i]
    return out


def _flatten_ref(new, info):
    out = {}
    for group in ("boat", "wind", "sensors", "ctrl"):
        out.update({f"{group}.{k}": v for k, v in new[group].items()})
    out.update({f"readings.{k}": v for k, v in info["readings"].items()})
    out.update({f"control.{k}": v for k, v in info["control"].items()})
    out["a"], out["psi"] = info["a"], info["psi"]
    return out


def _error(name, a, b):
    """Relative error of a float field; None for discrete fields (compared exactly)."""
    if isinstance(b, bool | int):
        return None
    a = float(a)
    if math.isinf(b) or math.isinf(a):
        return 0.0 if a == b else math.inf
    d = float(wrap_pi(a - b)) if name.rsplit(".", 1)[-1] in ANGLES else a - b
    return abs(d) / max(1.0, abs(b))


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_step_matches_reference_on_random_inputs(dtype):
    rng = np.random.default_rng(20111)
    lookup = random_lookup(rng)
    state, noise, params, dt = random_batch(rng, N_SAMPLES, lookup, dtype)
    in_axes = (0, 0, SimParams(0, 0, 0, 0, None), 0)
    batched = jax.jit(jax.vmap(step, in_axes=in_axes))
    new, info = batched(state, noise, params._replace(lookup=_jax_lookup(lookup, dtype)), dt)
    assert new.boat.x.dtype == dtype and info.control.commands.sheet.dtype == dtype

    worst, mismatches, seen = {}, [], set()
    for i in range(N_SAMPLES):
        rs, rn, rp, rdt = sample(state, noise, params, dt, lookup, i)
        rnew, rinfo = reference.step(rs, rn, rp, rdt)
        ref = _flatten_ref(rnew, rinfo)
        got = _flatten_jax(new, info, i)
        for name, b in ref.items():
            err = _error(name, got[name], b)
            if err is None:
                if type(b)(got[name]) != b:
                    mismatches.append((i, name, got[name], b))
            else:
                worst[name] = max(worst.get(name, 0.0), err)
        seen.add((rs["ctrl"]["phase"], rnew["ctrl"]["phase"]))
        seen.update(k for k in ("site_changed", "heading_switched") if rinfo["control"][k])
        site, held, rd = rs["ctrl"]["site"], rs["ctrl"]["heading_idx"], rinfo["readings"]
        if not rd["gps_ok"] and rinfo["control"]["site_changed"]:
            seen.add("site change by dead reckoning")
        if rd["gps_ok"] and site >= 0 and rinfo["control"]["site"] == site:
            if not reference._within_guard(rp["table"], site, held, rd["gps_x"], rd["gps_y"]):
                seen.add("beyond its guard")
    assert not mismatches, f"{len(mismatches)} discrete mismatches, first: {mismatches[:5]}"
    bad = {k: v for k, v in worst.items() if v > FLOAT_TOL[dtype]}
    assert not bad, f"fields over {FLOAT_TOL[dtype]}: {bad}"
    # The random inputs really exercised the controller: every transition of the sail
    # search (WAIT->SWEEP, SWEEP->TRY, TRY->REF, REF->TRY, restarts) and both events.
    for expected in [(0, 1), (1, 1), (1, 2), (2, 2), (2, 3), (3, 2), (1, 0), (2, 0), (3, 0)]:
        assert expected in seen, f"transition {expected} never taken"
    assert {"site_changed", "heading_switched", "beyond its guard"} <= seen
    assert "site change by dead reckoning" in seen


def _trajectory_setup(dtype):
    # Every site's first heading points into the wind (psi0 = 1 rad toward, so from
    # 1 + pi) and the second is a beam reach along a line of sites: the boat must fail
    # the course check, switch, and cross cells, all within 10 minutes.
    upwind, beam = float(wrap_pi(1.0 + math.pi)), 1.0 + math.pi / 2
    lookup = make_lookup(
        np.array([[0.0, 0.0], [-500.0, 550.0], [-1000.0, 1100.0], [800.0, -800.0]]),
        np.array([[upwind, beam, 0.0]] * 3 + [[beam, upwind, beam]]),
        np.array([2, 2, 2, 3], np.int32),
        np.float64,
    )
    params = SimParams(
        boat=BoatParams(p11=200.0),
        wind=WindParams(a0=0.4, psi0=1.0, shift_sigma=0.2, shift_tau=300.0, gust_sigma=0.1),
        sensors=SensorParams(
            gps_sigma=2.0,
            gps_dropout_rate=0.01,
            gps_outage_mean=8.0,
            compass_sigma=0.03,
            compass_bias=0.02,
            compass_dropout_rate=0.01,
            compass_outage_mean=5.0,
        ),
        controller=ControllerParams(),
        lookup=_jax_lookup(lookup, dtype),
    )
    return lookup, cast_floats(params, dtype)


def test_ten_minute_trajectory_matches_reference():
    dtype, dt, n_steps = np.float64, 0.1, 6000
    lookup, params = _trajectory_setup(dtype)
    z = jnp.zeros((), dtype)
    start = BoatState(x=z - 150.0, y=z + 80.0, theta=z + 0.3, v=z, omega=z)
    s0 = sim_init(start, params.controller)
    noises = jax.vmap(lambda k: draw_noise(k, (), dtype))(
        jax.random.split(jax.random.key(3), n_steps)
    )
    final, infos = jax.jit(rollout)(s0, noises, params, dt)

    as_dict = lambda nt: {k: float(v) for k, v in nt._asdict().items()}  # noqa: E731
    rs = {
        "boat": as_dict(start),
        "wind": {"shift": 0.0, "gust": 0.0},
        "sensors": {"gps_ok": True, "compass_ok": True},
        "ctrl": reference.controller_init(as_dict(params.controller)),
    }
    rp = {
        "boat": as_dict(params.boat),
        "wind": as_dict(params.wind),
        "sensors": as_dict(params.sensors),
        "controller": {**as_dict(params.controller), "sweep_n": ControllerParams().sweep_n},
        "table": table(lookup),
    }
    n = jax.tree.map(np.asarray, noises)
    sites, switches = [], 0
    for k in range(n_steps):
        rn = {**{f: float(v[k]) for f, v in n.sensors._asdict().items()}}
        rn.update(wave=float(n.wave[k]), wind_shift=float(n.wind_shift[k]))
        rn["wind_gust"] = float(n.wind_gust[k])
        rs, info = reference.step(rs, rn, rp, dt)
        # the discrete trace agrees at every tick
        c = infos.control
        assert rs["ctrl"]["site"] == int(c.site[k]), f"site differs at tick {k}"
        assert rs["ctrl"]["heading_idx"] == int(c.heading_idx[k]), f"heading at tick {k}"
        assert rs["ctrl"]["phase"] == int(c.phase[k]), f"phase differs at tick {k}"
        sites.append(rs["ctrl"]["site"])
        switches += info["control"]["heading_switched"]
    for f in ("x", "y", "v", "omega"):
        b = rs["boat"][f]
        assert abs(float(getattr(final.boat, f)) - b) <= 1e-6 * max(1.0, abs(b)), f
    assert abs(float(wrap_pi(final.boat.theta - rs["boat"]["theta"]))) < 1e-6
    # a trajectory that means something: it crossed cells and switched headings
    assert len(set(sites)) >= 2 and switches >= 1


def test_ten_minute_float32_trajectory_stays_near_the_float64_one():
    """The engine's precision over a whole run: the float32 rollout against the float64
    rollout (itself equal to the reference above) with the same noise.

    Measured on this trajectory: the discrete trace (site, heading index, sail phase,
    restarts) is the same for the first 2889 ticks (289 s), with the position within
    5.8 m (1e-5 m at first, growing through the heading dynamics of a boat turning with
    almost no way on); then a decision of the controller goes the other way and the two
    are different sample paths of the same scenario. Asserted: at least 1000 equal
    ticks, within 10 m. So a float32 campaign is
    reproducible with itself (same table on any chunking or device), not pathwise equal
    to a float64 one; its statistics are what the float64 tests vouch for."""
    dt, n_steps = 0.1, 6000
    runs = {}
    drawn = jax.vmap(lambda k: draw_noise(k, (), np.float64))(
        jax.random.split(jax.random.key(3), n_steps)
    )
    for dtype in (np.float64, np.float32):
        _, params = _trajectory_setup(dtype)
        z = jnp.zeros((), dtype)
        start = BoatState(x=z - 150.0, y=z + 80.0, theta=z + 0.3, v=z, omega=z)
        noises = cast_floats(drawn, dtype)
        _, infos = jax.jit(rollout)(sim_init(start, params.controller), noises, params, dt)
        runs[dtype] = infos
    i64, i32 = runs[np.float64], runs[np.float32]
    gx = lambda i: np.asarray(i.readings.gps_x, np.float64)  # noqa: E731  same noise in both
    gy = lambda i: np.asarray(i.readings.gps_y, np.float64)  # noqa: E731
    gap = np.hypot(gx(i64) - gx(i32), gy(i64) - gy(i32))
    differ = np.zeros(n_steps, bool)
    for field in ("site", "heading_idx", "phase", "sweep_started"):
        differ |= np.asarray(getattr(i64.control, field)) != np.asarray(getattr(i32.control, field))
    first = int(np.argmax(differ)) if differ.any() else n_steps
    print(f"first discrete difference at tick {first}; gap before it {gap[:first].max():.2e} m")
    # until the sail search takes another branch the float32 run follows the float64 one
    # to rounding; after it, the runs are different (equally valid) sample paths
    assert first >= 1000 and gap[:first].max() < 10.0
