"""The line follower (Jaulin and Le Bars) and its wind vane: the JAX controller against the
scalar reference at every tick of random traces, the vane's faults, and a deterministic
sweep of every wind direction on open water."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from campaign_files import write_mission
from clirun import run_cli

from model import reference
from model.angles import wrap_pi
from model.boat import BoatParams, BoatState
from model.environment import WindParams
from model.line_following import LineParams, Route
from model.sensors import SensorParams, VaneNoise, VaneParams, VaneState, sense_vane
from model.step import SimParams, cast_floats, draw_noise, sim_init, step

WAYPOINTS = [(0.0, 0.0), (400.0, 300.0), (800.0, -100.0), (1300.0, 200.0)]
SITES = [(0.0, 0.0), (500.0, 200.0), (900.0, 0.0), (1300.0, 200.0), (300.0, -300.0)]


def _random_params(rng, n):
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    onoff = lambda: (u(0, 1) < 0.7).astype(float)  # noqa: E731
    return SimParams(
        boat=BoatParams(*(np.full(n, v) for v in BoatParams()[:-1]), p11=u(0.0, 200.0)),
        wind=WindParams(
            a0=u(0.25, 0.5),
            psi0=u(-math.pi, math.pi),
            shift_sigma=u(0.0, 0.8),
            shift_tau=u(60.0, 300.0),
            gust_sigma=u(0.0, 0.1),
            gust_tau=np.full(n, 20.0),
        ),
        sensors=SensorParams(
            gps_sigma=u(0.0, 3.0),
            gps_dropout_rate=u(0.0, 0.02),
            gps_outage_mean=u(2.0, 10.0),
            compass_sigma=u(0.0, 0.05),
            compass_bias=u(-0.05, 0.05),
            compass_dropout_rate=u(0.0, 0.02),
            compass_outage_mean=u(2.0, 10.0),
        ),
        controller=LineParams(
            corridor=u(10.0, 60.0),
            gamma_inf=u(0.5, 1.0),
            close_hauled=u(0.9, 1.2),
            rudder_max=u(0.5, 0.9),
            sail_beta=u(0.3, 1.2),
            sheet_max=u(0.8, 1.57),
            trim_to_heading=onoff(),
            tack_aid=onoff(),
            tack_turn_max=u(2.0, 3.0),
        ),
        lookup=None,
        vane=VaneParams(
            sigma=u(0.0, 0.1),
            bias=u(-0.1, 0.1),
            dropout_rate=u(0.0, 0.02),
            outage_mean=u(2.0, 10.0),
            stuck_at=np.where(u(0, 1) < 0.5, u(0.0, 600.0), np.inf),
        ),
    )


def test_line_follower_matches_the_reference_at_every_tick_of_random_traces():
    """24 random 10-minute runs (wind shifts that start and end beats, outages of every
    sensor, stuck vanes, both settings of each change for the paper's boat), float64:
    the reference's vane, fed the JAX run's wind and noise, and the reference's
    controller, carrying its own state and fed the JAX run's readings, agree with the
    JAX run at every tick (discrete fields exactly, floats within 1e-9)."""
    rng = np.random.default_rng(2012)
    n, steps, dt = 24, 3000, 0.2
    dtype = np.float64
    params = cast_floats(_random_params(rng, n), dtype)
    route = Route(jnp.asarray(WAYPOINTS, dtype), jnp.asarray(SITES, dtype))
    z = np.zeros(n)
    start = cast_floats(
        BoatState(
            x=rng.normal(0, 20, n),
            y=rng.normal(0, 20, n),
            theta=rng.uniform(-3, 3, n),
            v=z,
            omega=z,
        ),
        dtype,
    )
    keys = jax.random.split(jax.random.key(5), n * steps).reshape(n, steps)
    noises = jax.vmap(jax.vmap(lambda k: draw_noise(k, (), dtype, vane=True)))(keys)

    def one(s0, noise, p):
        def body(s, nk):
            s, info = step(s, nk, p._replace(lookup=route), dt)
            return s, (s, info)

        return jax.lax.scan(body, sim_init(s0, p.controller), noise)[1]

    states, infos = jax.jit(jax.vmap(one))(start, noises, params)
    states, infos, noises = (jax.tree.map(np.asarray, t) for t in (states, infos, noises))
    route_ref = {"waypoints": WAYPOINTS, "points": SITES}
    seen = {"legs": 0, "tacks": 0, "stuck": 0, "vane_out": 0, "beats": 0, "reaches": 0}
    for i in range(n):
        at = lambda tree, k: {f: v[i, k].item() for f, v in tree._asdict().items()}  # noqa: E731,B023
        lp = {f: float(v[i]) for f, v in params.controller._asdict().items()}
        vp = {f: float(v[i]) for f, v in params.vane._asdict().items()}
        c, vane = reference.line_init(), {"ok": True, "last": 0.0, "t": 0.0}
        for k in range(steps):
            nk = {"vane_n": noises.vane.n[i, k], "vane_u": noises.vane.u[i, k]}
            seen_v, vane = reference.sense_vane(vane, infos.wind_psi[i, k], vp, dt, nk)
            got_v = at(infos.vane, k)
            assert seen_v["vane_ok"] == got_v["vane_ok"], (i, k)
            assert abs(float(wrap_pi(seen_v["vane"] - got_v["vane"]))) < 1e-9, (i, k)
            prev_leg, prev_beat = c["leg"], c["beating"]
            c, out = reference.line_step(c, at(infos.readings, k), got_v, route_ref, lp)
            got = at(states.ctrl, k)
            for f in ("site", "leg", "q", "fixed", "beating"):
                assert c[f] == got[f], (i, k, f, c[f], got[f])
            for f in ("x", "y", "rudder"):
                assert abs(c[f] - got[f]) < 1e-9, (i, k, f, c[f], got[f])
            assert abs(float(wrap_pi(c["wind"] - got["wind"]))) < 1e-9, (i, k)
            assert abs(out["sheet"] - infos.control.commands.sheet[i, k]) < 1e-9, (i, k)
            assert abs(float(wrap_pi(out["target"] - infos.control.target[i, k]))) < 1e-9
            assert out["heading_switched"] == infos.control.heading_switched[i, k]
            seen["legs"] += c["leg"] != prev_leg
            seen["tacks"] += out["heading_switched"]
            seen["beats"] += c["beating"] and not prev_beat
            seen["reaches"] += prev_beat and not c["beating"]
            seen["stuck"] += (k + 1) * dt >= vp["stuck_at"]
            seen["vane_out"] += not got_v["vane_ok"]
    # the traces exercised the controller: legs, tacks, beats begun and ended, faults
    assert all(v >= 5 for v in seen.values()), seen


def test_a_stuck_vane_freezes_and_still_says_it_is_good():
    p = VaneParams(stuck_at=1.5)
    st = VaneState(ok=jnp.array(True), last=jnp.array(0.0), t=jnp.array(0.0))
    quiet = VaneNoise(n=jnp.array(0.0), u=jnp.array(0.5))
    readings = []
    for psi in (0.1, 0.2, 0.3, 0.4):  # the wind turns; dt = 0.5 s, stuck from t = 1.5 s
        r, st = sense_vane(st, jnp.array(psi), p, 0.5, quiet)
        readings.append((float(r.vane), bool(r.vane_ok)))
    assert [v for v, _ in readings] == pytest.approx([0.1, 0.2, 0.2, 0.2])
    assert all(ok for _, ok in readings)


OPEN = dict(
    start=(500, 1300),
    target=(3500, 1300),
    sites=[("west", (500, 1300), (90, 30, 150)), ("east", (3300, 1300), (90, 30, 150))],
    start_heading=90.0,
    area="0.0, 0.0, 4000.0, 3000.0",
    radius=150.0,
)


def test_the_line_follower_reaches_the_target_in_every_wind_on_open_water(tmp_path, capsys):
    """The audit's deterministic sweep (no waves, no noise, a perfect vane) on 3 km of
    open water: every wind direction on a 30 deg grid at 0.35, 0.4 and 0.45 m/s. From the
    mission's start heading the boat arrives in every one (but where that start is head to
    wind: a boat put in the water there stays in irons without waves, and the audit
    excuses it); from the other three start headings nearly all arrive (a few upwind runs
    from a standstill are slower than the horizon)."""
    path = write_mission(tmp_path, "open water", **OPEN)
    path.write_text(
        path.read_text() + '\n[controller]\nkind = "line_following"\n'
        '\n[line_following]\nwaypoints = "route"\n'
    )
    campaign = tmp_path / "c.toml"
    campaign.write_text(
        '[campaign]\nname = "sweep speeds"\nmission = "mission.toml"\nhorizon_s = 7200.0\n'
        "\n[wind]\nspeed_mps = [0.35, 0.45]\n"
    )
    code, out, err = run_cli(
        ["audit", path, "--wind-step", "30", "--campaign", campaign, "--out", tmp_path / "a"],
        capsys,
    )
    sweep = json.loads((tmp_path / "a" / "audit.json").read_text())["sweep"]
    assert len(sweep) == 12 * 3 * 4
    mission_heading = [r for r in sweep if r["start_heading_deg"] == 90.0]
    # (but for the runs that start head to wind, which the audit excuses)
    missed = [r for r in mission_heading if r["outcome"] != "reached" and not r["excused"]]
    assert not missed, missed
    # measured: 126 of the 132 runs that do not start head to wind
    fair = [r for r in sweep if not r["excused"]]
    reached = sum(r["outcome"] == "reached" for r in fair)
    assert reached >= 0.9 * len(fair), reached
    assert not [r for r in sweep if r["outcome"] == "collision"]


def _line_mission(folder, extra=""):
    path = write_mission(folder, "open water", **OPEN)
    path.write_text(path.read_text() + f'\n[controller]\nkind = "line_following"\n{extra}')
    return path


@pytest.mark.parametrize(
    "extra, field",
    [
        ('\n[line_following]\nwaypoints = "nowhere"\n', "line_following.waypoints"),
        ("\n[line_following]\nwaypoints = [[5000.0, 100.0]]\n", "line_following.waypoints[0]"),
        ("\n[line_following]\ncorridor_m = 0.0\n", "line_following.corridor_m"),
        ('\n[line_following]\ntack_aid = "yes"\n', "line_following.tack_aid"),
        ('\n[line_following]\npreset = "jaulin"\n', "line_following.preset"),
    ],
)
def test_bad_line_following_settings_are_one_line(tmp_path, capsys, extra, field):
    path = _line_mission(tmp_path, extra)
    code, out, err = run_cli(["mission", "check", path], capsys)
    assert code == 2 and err.count("\n") == 1 and f": {field}: " in err, err


def test_export_c_and_design_are_for_the_voronoi_controller(tmp_path, capsys):
    path = _line_mission(tmp_path)
    code, _, err = run_cli(["export-c", path, "--out", tmp_path / "c"], capsys)
    assert code == 2 and "controller.kind" in err and "Voronoi controller only" in err
    assert not (tmp_path / "c").exists()
    campaign = tmp_path / "c.toml"
    campaign.write_text('[campaign]\nname = "c"\nmission = "mission.toml"\nhorizon_s = 600.0\n')
    code, _, err = run_cli(["design", campaign, "--out", tmp_path / "d"], capsys)
    assert code == 2 and "controller.kind" in err and not (tmp_path / "d").exists()
