"""Behaviour of the on-board controller, driven tick by tick with synthetic sensor readings."""

import inspect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model.boat import BoatParams, BoatState
from model.controller import (
    REF,
    SWEEP,
    WAIT,
    ControllerParams,
    controller_init,
    controller_step,
    make_lookup,
)
from model.environment import WindParams
from model.sensors import Readings, SensorParams
from model.step import SimParams, cast_floats, draw_noise, sim_init, step

F = jnp.float64
LOOKUP = make_lookup(
    [[0.0, 0.0], [1000.0, 0.0]],
    [[0.0, math.pi / 2, math.pi], [math.pi / 2, -math.pi / 2, 0.0]],
    [3, 2],
    F,
)
CP = cast_floats(ControllerParams(check_grace=10.0, check_window=20.0), F)
tick = jax.jit(controller_step)


def reading(x, y, gps_ok=True, compass=0.0, compass_ok=True):
    return Readings(F(x), F(y), jnp.bool_(gps_ok), F(compass), jnp.bool_(compass_ok))


def drive(readings, cp=CP, dt=1.0, state=None):
    """Run the controller over a list of readings; returns the states and outputs per tick."""
    s = controller_init(F(0.0), cp) if state is None else state
    states, outs = [], []
    for r in readings:
        s, o = tick(s, r, LOOKUP, cp, dt)
        states.append(s)
        outs.append(o)
    return states, outs


def southward(n, outage=range(0)):
    """A boat in site 0 drifting south at 1 m/s; GPS out (reading far away) during outage."""
    return [
        reading(1500.0, 0.0, gps_ok=False) if k in outage else reading(0.0, -float(k))
        for k in range(n)
    ]


def ticks_where(outs, field):
    return [k for k, o in enumerate(outs) if bool(getattr(o, field))]


def test_failed_course_check_takes_the_next_heading_and_wraps_to_the_first():
    states, outs = drive(southward(100))
    # site found at tick 0; grace 10 s then a 20 s window: a check every 30 s of GPS time,
    # and south is none of east, north, west
    assert ticks_where(outs, "heading_switched") == [30, 60, 90]
    idx = [int(s.heading_idx) for s in states]
    assert idx[29] == 0 and idx[30] == 1 and idx[60] == 2 and idx[90] == 0  # back to first
    assert all(int(s.site) == 0 for s in states)


def test_heading_that_is_followed_is_kept():
    # moving east, the first heading of site 0, with GPS noise of 1 m
    rng = np.random.default_rng(0)
    rs = [reading(k * 1.0 + rng.normal(), rng.normal()) for k in range(200)]
    _, outs = drive(rs)
    assert ticks_where(outs, "heading_switched") == []


def test_site_change_resets_heading_search_and_checkpoint():
    states, outs = drive(southward(40))  # now on heading 1 of site 0
    assert int(states[-1].heading_idx) == 1
    s, o = tick(states[-1], reading(990.0, 5.0), LOOKUP, CP, 1.0)  # into the cell of site 1
    assert int(s.site) == 1 and bool(o.site_changed) and bool(o.sweep_started)
    assert int(s.heading_idx) == 0 and float(o.target) == pytest.approx(math.pi / 2)
    # the new target is the old one (pi/2): the trim is kept and re-measured at once
    assert int(s.phase) == REF and float(s.best_speed) == -math.inf
    assert float(s.check_t) == -10.0 and (float(s.check_x), float(s.check_y)) == (990.0, 5.0)
    # without keeping the trim, the search waits for the boat and sweeps again
    s, _ = tick(states[-1], reading(990.0, 5.0), LOOKUP, CP._replace(sail_keep=F(0.0)), 1.0)
    assert int(s.phase) == WAIT


def test_gps_outage_pauses_site_course_check_and_sail_timers():
    outage = range(15, 25)
    states, outs = drive(southward(100, outage))
    # during the outage the (invalid) reading lies in site 1's cell: ignored
    assert all(int(s.site) == 0 for s in states)
    # the check timer paused for 10 s: every switch comes 10 ticks later
    assert ticks_where(outs, "heading_switched") == [40, 70]
    for k in outage:
        assert float(states[k].check_t) == float(states[14].check_t)
        assert float(states[k].trial_t) == float(states[14].trial_t)


def test_compass_outage_holds_the_rudder():
    rs = [reading(0.0, 0.0, compass=0.5)] * 3 + [reading(0.0, 0.0, compass=-1.0, compass_ok=False)]
    states, outs = drive(rs)
    held = float(outs[2].commands.rudder)
    assert held != 0.0 and float(outs[3].commands.rudder) == held


def test_rudder_is_saturated_proportional_with_full_lock_past_90_degrees():
    cp = CP._replace(rudder_gain=F(1.0), rudder_max=F(0.5))
    for compass, expect in [
        (0.2, 0.2),
        (-0.3, -0.3),
        (1.0, 0.5),
        (-1.4, -0.5),
        (2.0, 0.5),
        (-2.0, -0.5),
    ]:
        # target is east (0); a boat pointing left of it (compass > 0) needs a positive rudder
        # (clockwise turn in the paper's model)
        _, out = drive([reading(0.0, 0.0, compass=compass)], cp)
        assert float(out[0].commands.rudder) == pytest.approx(expect)
    # 100 degrees off to the right: full lock toward the target, not the short way round
    _, out = drive([reading(0.0, 0.0, compass=-math.radians(100))], cp)
    assert float(out[0].commands.rudder) == pytest.approx(-0.5)


def _sail_run(optimum_of_time, n_ticks, dt=0.5):
    """A boat on course whose speed along the target peaks at a sheet that may move."""
    cp = cast_floats(ControllerParams(sail_settle=1.0, sail_dwell=2.0, check_grace=1e9), F)
    s = controller_init(F(0.0), cp)
    x, best = 0.0, []
    for k in range(n_ticks):
        s, o = tick(s, reading(x, 0.0), LOOKUP, cp, dt)
        sheet = float(o.commands.sheet)
        x += dt * (2.0 - 3.0 * (sheet - optimum_of_time(k * dt)) ** 2)
        best.append(float(s.best_sheet))
    return np.array(best), s


def test_sail_sweep_finds_the_best_sheet_without_wind_knowledge():
    best, s = _sail_run(lambda t: 0.7, 7 * 6 + 2)  # 7 trials of 3 s at dt 0.5
    assert int(s.phase) != SWEEP and int(s.phase) != WAIT
    cp = ControllerParams()
    grid = np.linspace(cp.sheet_min, cp.sheet_max, cp.sweep_n)
    assert best[-1] == pytest.approx(grid[np.argmin(np.abs(grid - 0.7))])


def test_hill_climbing_tracks_a_moving_optimum():
    # after the sweep the optimum moves from 0.7 to 0.9: climbing follows it
    best, _ = _sail_run(lambda t: 0.7 if t < 25.0 else 0.9, 400)
    assert abs(best[60] - 0.7) < 0.06
    assert abs(best[-1] - 0.9) < 0.06


def test_controller_never_reads_the_wind():
    # its inputs are the GPS and the compass, and nothing else
    assert list(Readings._fields) == ["gps_x", "gps_y", "gps_ok", "compass", "compass_ok"]
    assert "wind" not in " ".join(inspect.signature(controller_step).parameters)
    # in the full step, a different wind changes the boat but not the controller's output
    cp = cast_floats(ControllerParams(), F)
    base = cast_floats(
        SimParams(BoatParams(), WindParams(a0=1.0, psi0=0.3), SensorParams(), cp, LOOKUP), F
    )
    other = base._replace(wind=cast_floats(WindParams(a0=2.5, psi0=-2.0, gust_sigma=0.5), F))
    z = F(0.0)
    s0 = sim_init(BoatState(z + 3.0, z + 4.0, z + 0.2, z + 1.5, z), cp)
    s0 = s0._replace(wind=s0.wind._replace(shift=z + 0.4, gust=z - 0.2))
    noise = draw_noise(jax.random.key(0), (), F)
    (n1, i1), (n2, i2) = step(s0, noise, base, 0.1), step(s0, noise, other, 0.1)
    for a, b in zip(jax.tree.leaves(i1.control), jax.tree.leaves(i2.control), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(n1.ctrl.rudder), np.asarray(n2.ctrl.rudder))
    assert float(n1.boat.x) != float(n2.boat.x)


def _crawl(speed, cp):
    """A boat in site 0 on its first heading (east, by the compass and over ground) at
    ``speed`` m/s, having made 1 m/s on its best recent trial: ticks of its heading switches."""
    s = controller_init(F(0.0), cp)._replace(fast=F(1.0))
    _, outs = drive([reading(speed * k, 0.0) for k in range(100)], cp, state=s)
    return ticks_where(outs, "heading_switched")


def test_a_heading_the_boat_crawls_along_is_given_up_by_the_slow_check():
    slow = CP._replace(check_slow=F(0.4))
    # 4 m in the 20 s window after the 10 s grace, below 0.4 x 0.95 m/s (1 m/s faded over
    # 30 s with the 600 s time constant) x 20 s = 7.6 m: the check misses, every 30 s
    assert _crawl(0.2, slow) == [30, 60, 90]
    # on course, it passes the plain check however slow; and 0.5 m/s is fast enough
    assert _crawl(0.2, CP) == []
    assert _crawl(0.5, slow) == []


def test_a_boat_back_in_the_site_it_left_takes_the_heading_it_held_there():
    # south in site 0 for 30 s: its check fails, heading 1 (north); then a fix in site 1
    # (its first heading), then site 0 again
    rs = [reading(0.0, -float(k)) for k in range(31)]
    rs += [reading(1000.0, -30.0), reading(0.0, -30.0)]

    def back(cp):
        states, _ = drive(rs, cp)
        assert [int(s.site) for s in states[-3:]] == [0, 1, 0]
        return int(states[-3].heading_idx), int(states[-2].heading_idx), int(states[-1].heading_idx)

    assert back(CP._replace(resume=F(1.0))) == (1, 0, 1)
    assert back(CP) == (1, 0, 0)  # without: the list's first, as on any site change


def test_a_site_with_its_own_margin_is_held_that_far_past_its_edge():
    """The edge between the two sites is x = 500 m; the controller's margin is 15 m. A
    boat sailing east along y = 0 (a fix every 2 m) leaves site 0 at x = 508 m (16 m
    nearer site 1), but with site 0's own margin of 300 m only at x = 652 m; a site
    without one (NaN) keeps the controller's."""
    cp = CP._replace(site_margin=F(15.0))
    points, headings, counts = LOOKUP.points, LOOKUP.headings, LOOKUP.counts
    east = [reading(float(x), 0.0) for x in range(400, 800, 2)]

    def left_at(margins):
        lk = make_lookup(points, headings, counts, F, margins=margins)
        s, xs = controller_init(F(0.0), cp), []
        for r in east:
            s, o = tick(s, r, lk, cp, 1.0)
            xs.append((float(r.gps_x), int(o.site)))
        return next(x for x, site in xs if site == 1)

    assert left_at(None) == 508.0
    assert left_at([np.nan, 40.0]) == 508.0  # site 1's margin is not site 0's
    assert left_at([300.0, np.nan]) == 652.0


IRONS = CP._replace(irons_memory=F(600.0))


def _lying_still(compass_at):
    """A boat at rest at (0, 0) for one stall window (30 s), the compass at tick k being
    ``compass_at(k)``: the estimate of the wind after it, or None (none taken)."""
    s = controller_init(F(0.0), IRONS)._replace(site=jnp.int32(0))
    for k in range(30):  # the window ends at the 30th fix
        s, _ = tick(s, reading(0.0, 0.0, compass=compass_at(k)), LOOKUP, IRONS, 1.0)
    return float(s.upwind) if float(s.upwind_age) < 600.0 else None


def test_a_boat_at_rest_with_a_steady_compass_gives_the_wind_estimate_a_spinning_one_not():
    """No way on over a stall window: a bow that stayed put lies near the wind, its
    compass is the estimate; a boat spinning on the spot (4 deg/s, as after bearing away
    from irons with the sheet flat) is just as slow, but its compass says nothing of the
    wind (taking it sent the next turns away from a wind 100 deg off the real one)."""
    assert _lying_still(lambda k: 0.3 + 0.002 * k) == pytest.approx(0.3 + 0.002 * 29)
    assert _lying_still(lambda k: 0.3 + math.radians(4.0) * k) is None


def _rudder_across_the_wind(cp, tack_age):
    """The rudder for a turn from compass -0.5 rad to north (pi/2, site 0's second
    heading) whose short way passes the wind's estimate, east (0), stalled in 10 s ago:
    +rudder_max is the long way round (clockwise in the math convention), - the short."""
    s = controller_init(F(0.0), cp)._replace(
        site=jnp.int32(0),
        heading_idx=jnp.int32(1),
        upwind=F(0.0),
        upwind_age=F(10.0),
        tack_age=F(tack_age),
    )
    _, o = tick(s, reading(0.0, 0.0, compass=-0.5), LOOKUP, cp, 1.0)
    return float(o.commands.rudder) / float(cp.rudder_max)


def test_a_turn_across_the_wind_gybes_tacks_first_or_always_tacks_with_irons_tack():
    assert _rudder_across_the_wind(IRONS, math.inf) == 1.0  # the long way: a gybe
    tack_first = IRONS._replace(irons_tack=F(1.0))
    assert _rudder_across_the_wind(tack_first, math.inf) == -1.0  # a tack
    assert _rudder_across_the_wind(tack_first, 10.0) == 1.0  # after a failed tack: a gybe
    always = IRONS._replace(irons_tack=F(2.0))
    assert _rudder_across_the_wind(always, math.inf) == -1.0
    assert _rudder_across_the_wind(always, 10.0) == -1.0  # a tack, even after a failed one


def test_a_stall_while_still_turning_to_the_target_is_a_failed_tack():
    def tack_age(compass):  # at rest for a stall window, the target north (pi/2)
        s = controller_init(F(0.0), IRONS)._replace(site=jnp.int32(0), heading_idx=jnp.int32(1))
        for _ in range(30):
            s, _ = tick(s, reading(0.0, 0.0, compass=compass), LOOKUP, IRONS, 1.0)
        return float(s.tack_age)

    assert tack_age(0.2) == 0.0  # stopped 78 deg short of the target: the tack failed
    assert tack_age(math.pi / 2 - 0.1) == math.inf  # stalled on the heading itself


def test_two_stalls_either_side_of_the_wind_bracket_it_with_irons_spread():
    """Brest, scenario 315 of the CI campaign: a southerly, a site listing 180, 140 and
    110 deg. The boat stalls on 180 (its bow 18 deg right of the wind), then on 140 (23
    deg left); taking each stalled bow for the wind, the second estimate (with the
    compass's bias) skips 110 and sends the boat back to 180, and round again, each time
    a gybe nearer the shore. A stalled bow only says that the wind lies within
    ``irons_spread`` of it: two stalls bracket the wind, and 110 is taken. Here: headings
    0, 40 and 66 deg, stalls on the first two."""
    lookup = make_lookup([[0.0, 0.0]], [[0.0, 0.7, 1.15]], [3], F)
    cp = IRONS._replace(check_grace=F(120.0))

    def after_two_stalls(cp):
        s = controller_init(F(0.0), cp)._replace(site=jnp.int32(0))
        taken = []
        for bow in (0.0, 0.7):  # at rest on the heading held, for one stall window
            for _ in range(30):
                s, _ = tick(s, reading(0.0, 0.0, compass=bow), lookup, cp, 1.0)
            taken.append(int(s.heading_idx))
        return taken, float(s.upwind)

    assert after_two_stalls(cp)[0] == [1, 0]  # back to the heading it stalled on first
    taken, upwind = after_two_stalls(cp._replace(irons_spread=F(math.radians(30.0))))
    assert taken == [1, 2]
    # the middle of the two arcs' overlap, [0.7 rad - 30 deg, 0 + 30 deg]
    assert upwind == pytest.approx(0.35)


def test_a_boat_on_course_keeps_its_heading_in_a_new_site_that_lists_it():
    """Site 1 lists south, then north + 6 deg, then east. A boat on course north in site 0
    (its second heading) that crosses into site 1 takes north + 6 deg with keep_heading 20
    deg; without it, or off course, the list's first as on any site change."""
    lk = make_lookup(
        LOOKUP.points,
        [[0.0, math.pi / 2, math.pi], [-math.pi / 2, math.pi / 2 + 0.1, 0.0]],
        [3, 3],
        F,
    )

    def first_in_site_1(cp, compass):
        s = controller_init(F(0.0), cp)._replace(site=jnp.int32(0), heading_idx=jnp.int32(1))
        s, _ = tick(s, reading(0.0, 0.0, compass=compass), lk, cp, 1.0)
        s, o = tick(s, reading(1000.0, 0.0, compass=compass), lk, cp, 1.0)
        assert int(o.site) == 1 and bool(o.site_changed)
        return int(o.heading_idx)

    keep = CP._replace(keep_heading=F(math.radians(20.0)))
    assert first_in_site_1(keep, math.pi / 2) == 1
    assert first_in_site_1(CP, math.pi / 2) == 0
    assert first_in_site_1(keep, 0.0) == 0  # off course: not a heading that works
    assert first_in_site_1(keep._replace(keep_heading=F(math.radians(5.0))), math.pi / 2) == 0


def _east_through_an_outage(dead_reckon):
    """A boat sailing east at 2 m/s from site 0 toward site 1 (cell edge at x = 500 m),
    its GPS out (reading far away) from t = 100 to 400 s: the tick of its first site change
    and the position the controller held for itself then."""
    cp = CP._replace(dead_reckon=F(dead_reckon))
    rs = [
        reading(1500.0, 900.0, gps_ok=False) if 100 <= k < 400 else reading(2.0 * k, 0.0)
        for k in range(450)
    ]
    states, outs = drive(rs, cp)
    k = ticks_where(outs, "site_changed")[1]  # the first is the first fix
    return k, float(states[k].dr_x), float(states[k].dr_y)


def test_dead_reckoning_carries_the_site_through_a_gps_outage():
    # site 1 is the margin (15 m) nearer than site 0 past x = 507.5 m, at t = 254 s, in the
    # outage: the position carried on at the sail search's measured 2 m/s along the compass
    k, x, y = _east_through_an_outage(1.0)
    assert k == 254 and x == pytest.approx(508.0) and abs(y) < 1e-6
    # without it the site changes only with the first fix after the outage
    assert _east_through_an_outage(0.0)[0] == 400
