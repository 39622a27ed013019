"""Random inputs for side-by-side tests of the JAX step against `model.reference`.

Everything is drawn as numpy arrays with a leading batch axis; `sample(batch, i)` turns
sample i into the plain dicts the scalar reference takes. Timers are drawn close to their
thresholds often enough that every branch of the controller is taken in a few thousand
samples (the test checks that it was).
"""

from __future__ import annotations

import math

import numpy as np

from model.boat import BoatParams, BoatState
from model.controller import ControllerParams, ControllerState, Lookup, make_lookup
from model.environment import WindParams, WindState
from model.sensors import SensorNoise, SensorParams, SensorState
from model.step import SimParams, SimState, StepNoise


def random_lookup(rng, n_sites=6, max_headings=3) -> Lookup:
    """Random table; numpy arrays (float64), padding past each site's count."""
    counts = rng.integers(2, max_headings + 1, n_sites)
    headings = rng.uniform(-math.pi, math.pi, (n_sites, max_headings))
    # half the sites with a margin of their own (NaN: the controller's site_margin)
    own = rng.uniform(0.0, 300.0, n_sites)
    margins = np.where(rng.uniform(size=n_sites) < 0.5, np.nan, own)
    points = rng.uniform(-1000.0, 1000.0, (n_sites, 2))
    # half the headings with a shore guard, in reach of where the fixes are drawn
    direction = rng.uniform(-math.pi, math.pi, (n_sites, max_headings))
    distance = rng.uniform(-1500.0, 1500.0, (n_sites, max_headings))
    distance = np.where(rng.uniform(size=distance.shape) < 0.5, np.inf, distance)
    lk = make_lookup(
        points, headings, counts, np.float64, margins=margins, guard=(direction, distance)
    )
    return Lookup(*(None if a is None else np.asarray(a) for a in lk))


def _near(rng, n, threshold, dt, p, spread):
    """Values spread over a range, but within 2 dt below ``threshold`` with probability p."""
    close = threshold - rng.uniform(0.0, 2.0, n) * dt
    return np.where(rng.uniform(size=n) < p, close, spread)


def random_batch(rng, n, lookup: Lookup, dtype=np.float64):
    """(SimState, StepNoise, SimParams without lookup, dt), each field an [n] array."""
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    f = lambda a: np.asarray(a, dtype)  # noqa: E731
    n_sites = len(lookup.counts)
    # Some samples land exactly on a threshold (binary fractions are exact in float32
    # too), so that ">=" against ">" in a timer test is caught.
    exact = u(0, 1) < 0.15
    dt = np.where(exact, 0.5, u(0.05, 1.0))
    whole = lambda a, lo=0.0: np.where(exact, np.maximum(np.round(a), lo), a)  # noqa: E731

    defaults = BoatParams()
    boat_p = BoatParams(*(f(v * u(0.8, 1.2)) for v in defaults[:-1]), p11=f(u(0.0, 500.0)))
    wind_p = WindParams(
        a0=f(u(0.0, 3.0)),
        psi0=f(u(-math.pi, math.pi)),
        shift_sigma=f(u(0.0, 0.5)),
        shift_tau=f(u(10.0, 1000.0)),
        gust_sigma=f(u(0.0, 1.0)),
        gust_tau=f(u(5.0, 100.0)),
    )
    sensor_p = SensorParams(
        gps_sigma=f(u(0.0, 5.0)),
        gps_dropout_rate=f(u(0.0, 0.5)),
        gps_outage_mean=f(u(1.0, 30.0)),
        compass_sigma=f(u(0.0, 0.1)),
        compass_bias=f(u(-0.1, 0.1)),
        compass_dropout_rate=f(u(0.0, 0.5)),
        compass_outage_mean=f(u(1.0, 30.0)),
    )
    sheet_min, sheet_max = u(0.0, 0.3), u(0.8, 1.5)
    cp = ControllerParams(
        rudder_gain=f(u(0.3, 3.0)),
        rudder_max=f(u(0.3, 1.0)),
        sheet_min=f(sheet_min),
        sheet_max=f(sheet_max),
        sweep_n=rng.integers(2, 10, n).astype(np.int32),
        climb_delta=f(u(0.01, 0.2)),
        sail_on_course=f(u(0.1, 0.8)),
        sail_settle=f(whole(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 8.0)))),
        sail_dwell=f(whole(u(1.0, 15.0), 1.0)),
        check_grace=f(whole(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 150.0)))),
        check_window=f(whole(u(5.0, 60.0))),
        check_tol=f(u(0.2, 1.0)),
        site_margin=f(np.where(u(0, 1) < 0.3, 0.0, u(0.0, 200.0))),
        unpin_after=f(np.where(u(0, 1) < 0.2, np.inf, whole(u(0.0, 40.0)))),
        stall_window=f(whole(u(5.0, 40.0), 1.0)),
        stall_speed=f(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 3.0))),
        sail_keep=f(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 1.5))),
        rudder_ki=f(np.where(u(0, 1) < 0.3, 0.0, u(0.0, 0.5))),
    )

    home = lookup.points[rng.integers(0, n_sites, n)]
    x, y = home[:, 0] + rng.normal(0, 300, n), home[:, 1] + rng.normal(0, 300, n)
    boat = BoatState(
        x=f(x),
        y=f(y),
        theta=f(u(-math.pi, math.pi)),
        v=f(np.where(u(0, 1) < 0.1, 0.0, u(0.0, 12.0))),
        omega=f(rng.normal(0, 0.2, n)),
    )
    nearest = np.argmin(
        (lookup.points[None, :, 0] - x[:, None]) ** 2
        + (lookup.points[None, :, 1] - y[:, None]) ** 2,
        axis=1,
    )
    site = np.where(u(0, 1) < 0.5, nearest, rng.integers(-1, n_sites, n))
    count = np.where(site >= 0, lookup.counts[np.maximum(site, 0)], 1)
    sweep_n = cp.sweep_n
    trial_end = cp.sail_settle + cp.sail_dwell
    on_edge = lambda t: np.maximum(t - 0.5, 0.0)  # noqa: E731  one exact step before t
    coin = u(0, 1)
    exact_trial = np.where(coin < 0.5, on_edge(trial_end), on_edge(cp.sail_settle))
    exact_check = np.where(coin < 0.5, cp.check_window - 0.5, -0.5)
    # least-squares sums of the fixes since the mark: k fixes at times up to mark_age,
    # moving at some speed along the target with GPS-like noise (k = 1: just the mark)
    mark_age = u(0.0, 30.0)
    k = rng.integers(1, 120, n)
    idx = np.arange(120)[None, :]
    times = np.where(idx < k[:, None], mark_age[:, None] * idx / np.maximum(k[:, None] - 1, 1), 0.0)
    prog = np.where(
        idx < k[:, None], rng.normal(2.0, 1.0, (n, 1)) * times + rng.normal(0, 2, (n, 120)), 0.0
    )
    prog[:, 0] = 0.0
    fit = dict(
        fit_n=f(k.astype(float)),
        fit_t=f(times.sum(1)),
        fit_tt=f((times * times).sum(1)),
        fit_p=f(prog.sum(1)),
        fit_tp=f((times * prog).sum(1)),
    )
    ctrl = ControllerState(
        site=site.astype(np.int32),
        heading_idx=(rng.integers(0, 1 << 20, n) % count).astype(np.int32),
        phase=rng.integers(0, 4, n).astype(np.int32),
        sweep_idx=(rng.integers(0, 1 << 20, n) % sweep_n).astype(np.int32),
        climb_dir=f(rng.choice([-1.0, 1.0], n)),
        best_sheet=f(u(0, 1) * (sheet_max - sheet_min) + sheet_min),
        best_speed=f(np.where(u(0, 1) < 0.2, -np.inf, rng.normal(1.0, 1.0, n))),
        trial_t=f(
            np.where(
                exact,
                exact_trial,
                np.where(
                    u(0, 1) < 0.3,
                    _near(rng, n, cp.sail_settle, dt, 1.0, 0.0),
                    _near(rng, n, trial_end, dt, 0.4, u(0, 1) * trial_end),
                ).clip(0.0),
            )
        ),
        mark_x=f(x + rng.normal(0, 30, n)),
        mark_y=f(y + rng.normal(0, 30, n)),
        mark_age=f(mark_age),
        **fit,
        check_t=f(
            np.where(
                exact,
                exact_check,
                np.where(
                    u(0, 1) < 0.3,
                    -u(0.0, 2.0) * dt,
                    _near(rng, n, cp.check_window, dt, 0.4, u(-1, 1) * cp.check_window),
                ),
            )
        ),
        check_x=f(x + rng.normal(0, 50, n)),
        check_y=f(y + rng.normal(0, 50, n)),
        rudder=f(u(-1.0, 1.0)),
        # near the unpinning time, so that the first step of the sheet is taken
        off_course_t=f(
            np.where(
                (u(0, 1) < 0.5) & np.isfinite(cp.unpin_after),
                _near(rng, n, np.where(np.isfinite(cp.unpin_after), cp.unpin_after, 0.0), dt, 1, 0),
                u(0, 200),
            ).clip(0.0)
        ),
        stall_t=f(_near(rng, n, cp.stall_window, dt, 0.5, u(0, 1) * cp.stall_window).clip(0.0)),
        stall_x=f(x + rng.normal(0, 30, n)),
        stall_y=f(y + rng.normal(0, 30, n)),
        stall_heading=f(np.zeros(n)),  # drawn below
        rudder_i=f(rng.normal(0, 0.5, n)),
        upwind=f(np.zeros(n)),  # drawn below
        upwind_age=f(np.zeros(n)),
        upwind_half=f(np.zeros(n)),  # drawn below
        bearing_away=np.zeros(n, bool),
        tack_age=f(np.zeros(n)),  # drawn below
        fast=f(np.zeros(n)),  # these three drawn below
        left_site=np.zeros(n, np.int32),
        left_idx=np.zeros(n, np.int32),
        dr_x=f(np.zeros(n)),  # these two drawn below
        dr_y=f(np.zeros(n)),
    )
    state = SimState(
        boat=boat,
        wind=WindState(shift=f(rng.normal(0, 0.3, n)), gust=f(rng.normal(0, 0.5, n))),
        sensors=SensorState(gps_ok=u(0, 1) < 0.7, compass_ok=u(0, 1) < 0.7),
        ctrl=ctrl,
    )
    noise = StepNoise(
        sensors=SensorNoise(
            gps_nx=f(rng.normal(size=n)),
            gps_ny=f(rng.normal(size=n)),
            gps_u=f(u(0, 1)),
            compass_n=f(rng.normal(size=n)),
            compass_u=f(u(0, 1)),
        ),
        wave=f(rng.normal(size=n)),
        wind_shift=f(rng.normal(size=n)),
        wind_gust=f(rng.normal(size=n)),
    )
    # drawn last, so that the other fields' draws do not depend on them
    cp = cp._replace(
        irons_memory=f(np.where(u(0, 1) < 0.2, 0.0, whole(u(0.0, 900.0)))),
        irons_sheet=f(u(0.0, 0.5)),
        irons_skip=f(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 2.0))),
        irons_clear=f(u(0.3, 2.5)),
        sweep_stop=f(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 1.0))),
    )
    never = u(0, 1) < 0.3  # no stall yet, or one near the end of the memory
    end = np.where(u(0, 1) < 0.5, cp.irons_memory, cp.stall_window)  # of the memory or the hold
    near_end = _near(rng, n, end, dt, 0.5, u(0, 1) * cp.irons_memory).clip(0.0)
    ctrl = ctrl._replace(
        upwind=f(u(-math.pi, math.pi)),
        upwind_age=f(np.where(never, np.inf, near_end)),
        bearing_away=u(0, 1) < 0.5,
    )
    # drawn after the rest, likewise: the slow check and the return to the site just left
    cp = cp._replace(
        check_slow=f(np.where(u(0, 1) < 0.3, 0.0, u(0.0, 1.0))),
        fast_memory=f(u(10.0, 1000.0)),
        resume=f(rng.choice([0.0, 1.0], n)),
    )
    left = np.where(u(0, 1) < 0.5, nearest, rng.integers(-1, n_sites, n))
    left_count = np.where(left >= 0, lookup.counts[np.maximum(left, 0)], 1)
    ctrl = ctrl._replace(
        fast=f(np.where(u(0, 1) < 0.2, 0.0, u(0.0, 3.0))),
        left_site=left.astype(np.int32),
        left_idx=(rng.integers(0, 1 << 20, n) % left_count).astype(np.int32),
    )
    # drawn last, likewise: the estimate's steadiness, failed tacks, headings kept
    ctrl = ctrl._replace(
        # near the heading half of the time: the boat has not turned since the window began
        stall_heading=f(
            np.where(
                u(0, 1) < 0.5,
                np.asarray(boat.theta) + rng.normal(0, 0.5, n),
                u(-math.pi, math.pi),
            )
        ),
        tack_age=f(np.where(u(0, 1) < 0.3, np.inf, near_end)),
    )
    cp = cp._replace(
        keep_heading=f(np.where(u(0, 1) < 0.3, 0.0, u(0.0, 1.0))),
        irons_tack=f(rng.choice([0.0, 1.0, 2.0], n)),
    )
    # drawn last, likewise: dead reckoning from a position near the boat's
    cp = cp._replace(dead_reckon=f(rng.choice([0.0, 1.0], n)))
    ctrl = ctrl._replace(dr_x=f(x + rng.normal(0, 30, n)), dr_y=f(y + rng.normal(0, 30, n)))
    # drawn last, likewise: how far off the wind a stalled bow lies, and the estimate's arc
    cp = cp._replace(irons_spread=f(np.where(u(0, 1) < 0.3, 0.0, u(0.0, 1.0))))
    ctrl = ctrl._replace(upwind_half=f(u(0.0, 1.0) * cp.irons_spread))
    state = state._replace(ctrl=ctrl)
    params = SimParams(boat_p, wind_p, sensor_p, cp, lookup=None)
    return state, noise, params, f(dt)


def _scalar(v):
    v = np.asarray(v)
    if v.dtype == bool:
        return bool(v)
    if np.issubdtype(v.dtype, np.integer):
        return int(v)
    return float(v)


def _row(nt, i):
    return {k: _scalar(np.asarray(v)[i]) for k, v in nt._asdict().items()}


def table(lookup: Lookup):
    """The lookup as the reference takes it: ragged Python lists, padding dropped."""
    c = np.asarray(lookup.counts)
    return {
        "points": [tuple(map(float, p)) for p in np.asarray(lookup.points)],
        "headings": [
            [float(h) for h in row[:c]]
            for row, c in zip(np.asarray(lookup.headings), np.asarray(lookup.counts), strict=True)
        ],
        "margins": None if lookup.margins is None else [float(v) for v in lookup.margins],
        "guards": None if lookup.guard is None else [guards(lookup, i) for i in range(len(c))],
    }


def guards(lookup: Lookup, i: int):
    """Site i's shore guards as the reference takes them: [(direction rad, distance m)]."""
    g = np.asarray(lookup.guard)[i, : int(np.asarray(lookup.counts)[i])]
    return [(math.atan2(n, e), float(d)) for e, n, d in g]


def guard_arrays(lookup: Lookup):
    """The lookup's guards as `make_lookup` takes them: (direction rad, distance m)."""
    if lookup.guard is None:
        return None
    g = np.asarray(lookup.guard)
    return np.arctan2(g[..., 1], g[..., 0]), g[..., 2]


def sample(state, noise, params, dt, lookup, i):
    """Sample i of a batch as the reference's (state, noise, params, dt)."""
    ref_state = {
        "boat": _row(state.boat, i),
        "wind": _row(state.wind, i),
        "sensors": _row(state.sensors, i),
        "ctrl": _row(state.ctrl, i),
    }
    ref_noise = {**_row(noise.sensors, i), "wave": float(noise.wave[i])}
    ref_noise["wind_shift"] = float(noise.wind_shift[i])
    ref_noise["wind_gust"] = float(noise.wind_gust[i])
    ref_params = {
        "boat": _row(params.boat, i),
        "wind": _row(params.wind, i),
        "sensors": _row(params.sensors, i),
        "controller": _row(params.controller, i),
        "table": table(lookup),
    }
    return ref_state, ref_noise, ref_params, float(dt[i])
