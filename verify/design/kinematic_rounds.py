"""Heading rounds on the point boat (`verify.design.kinematic`), before the engine's.

The point boat sails every wind direction the campaign draws (a 5-degree grid), from the
start with a steady wind and from points of the start's jitter with a slowly swinging
one, for a few ideal times, and from every site in every third of those winds for half
an hour, counted only when they collide: a whole round takes seconds, where the engine's
sweep takes minutes for one. A round is a coordinate descent over the sites' options, as the
engine's rounds are: for the sites most to blame (each failed run's cost shared by its
time in each), every untried option of each is sailed on the runs that visited the site
(a run that never enters a cell cannot change with its list, so that is the change's
exact effect on every run); each site's best change that lowers the cost is kept, all of
them together when together they do better than the best one alone. After a round that
kept nothing, every pair of options of the two cells each cycle spends most of its time
in is tried, as the engine's sweep rounds do.

The options are the layout's (safe from all over each cell with steering error) and the
lists best in the winds of each blamed site's failed runs. The point boat sees neither
waves nor noise nor the path of a turn, so its plan is where the engine's rounds start,
not the design: they judge it and change what their runs show to fail.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from verify.design import kinematic as K
from verify.design.evaluate import HARD_COST, TIME_WEIGHT
from verify.design.search import Plan, plan_copy
from verify.design.sweep_rounds import cycle_pairs, with_lists_for_failed_winds

# ideal times a run gets. On a beat the engine's boats take longer than the point boat's
# (about 1.3 to 1.5 times, with `kinematic`'s stall and turn costs), so a point boat's run
# of more than 2 ideal times is one the engine's training runs (3 ideal times,
# `command.TRAINING_HORIZON_FACTOR`) would time out on. With 3 here, the point boat said
# that a Solent design reached in 216 of its 216 runs, while the validation's failures
# (head winds, all `cycle`) were runs the point boat sailed in 1.9 to 2.7 ideal times,
# and its rounds had nothing left to mend
HORIZON_FACTOR = 2.0
JITTERED = 2  # starts per wind drawn within the start's jitter, besides the start itself
# the runs from jittered starts have a wind that swings this many times the campaign's
# mean shift either side (the first one way, the second the other), those from the
# start a steady one
SHIFT_SWING = 1.5
MAX_LANES = 30_000  # lanes of one batch
MIN_GAIN = 0.1  # a change must lower the cost of the runs by this much (cost units)
PROGRESS_WEIGHT = 0.5  # a timed-out run costs this much more for the share of route left
# runs from every site, in the campaign's winds on this grid (deg), for this long (s): a
# boat can come to any cell (a shift, a wave, another cell's mistake), and a pair of
# cells whose lists hand it back and forth along their border onto land is found only
# from there (a Marseille design: 20 of its 24 validation collisions at one border, in
# winds from 227 to 240; these runs collided there in winds from 210 to 255, the runs
# from the start never). They count only when they collide.
SITE_WIND_STEP_DEG = 15.0
SITE_HORIZON_S = 1800.0


@dataclass
class PointBoatRounds:
    """Runs rounds on the point boat until a deadline; ``log`` gets one line a round."""

    sailor: object  # `verify.design.search.Sailor` of the mission
    winds: np.ndarray  # [N] wind directions of the runs (compass deg, from)
    starts: np.ndarray  # [N, 2] start points (m)
    ideal: np.ndarray  # [N] ideal times (s)
    wind_mps: float  # the campaign's mean wind speed
    shift_deg: np.ndarray  # [N] how far the wind of each run swings either side (deg)
    log: object = print
    # [N] whether a run is one from the start (else from a site: `SITE_HORIZON_S`, no
    # ideal time, and it counts only when it collides); None: all of them
    from_start: np.ndarray | None = None
    rounds: list = field(default_factory=list)
    _started: float = 0.0  # time.monotonic() at which `run` began
    _course: tuple = (None, None)  # (points' bytes, their `kinematic.Course`)
    _targeted: set = field(default_factory=set)

    @staticmethod
    def of(sailor, campaign, drawn, log=print, seed: int = 0) -> PointBoatRounds | None:
        """The rounds of ``campaign``'s winds (``drawn``: whether it draws a direction);
        None when it draws none or no route leads to the target."""
        from verify.engine.ideal import Polar, ideal_times, water_route

        cm = sailor.cm
        m = cm.mission
        winds = np.arange(0.0, 360.0, 5.0)
        winds = winds[drawn(campaign, winds)]
        route = water_route(cm)
        if not len(winds) or route is None:
            return None
        speed = campaign.dists.get("wind_speed_mps")
        wind_mps = float(np.mean(speed.values)) if speed is not None else 0.3
        rng = np.random.default_rng(seed)
        jitter = float(m.start_jitter_m)
        starts = [np.tile(m.start, (len(winds), 1))]
        for _ in range(JITTERED if jitter > 0 else 0):
            r = jitter * np.sqrt(rng.uniform(size=len(winds)))
            a = rng.uniform(0.0, 2.0 * np.pi, len(winds))
            starts.append(np.asarray(m.start) + np.column_stack([r * np.cos(a), r * np.sin(a)]))
        shifts = campaign.dists.get("wind_shift_sigma_deg")
        amp = SHIFT_SWING * (float(np.mean(shifts.values)) if shifts is not None else 0.0)
        swing = np.repeat([0.0, amp, -amp][: len(starts)], len(winds))
        starts = np.vstack(starts)
        ok = np.asarray(sailor.clear.at(starts[:, 0], starts[:, 1])) > m.hull_margin_m
        w = np.tile(winds, len(starts) // len(winds))[ok]
        ideal = ideal_times(route, Polar(m), w, np.full(len(w), wind_mps), m.target_radius_m)
        keep = np.isfinite(ideal)
        return PointBoatRounds(
            sailor, w[keep], starts[ok][keep], ideal[keep], wind_mps, swing[ok][keep], log
        )

    def __post_init__(self):
        if self.from_start is None:
            self.from_start = np.ones(self.n, bool)

    @property
    def n(self) -> int:
        return len(self.winds)

    @property
    def horizon_s(self) -> np.ndarray:
        """[N] how long each run sails (s)."""
        return np.where(self.from_start, HORIZON_FACTOR * self.ideal, SITE_HORIZON_S)

    def add_site_runs(self, points):
        """Adds runs from each of ``points`` ([S, 2], m), one in each of the runs' winds
        on the `SITE_WIND_STEP_DEG` grid, in place of those from sites there were."""
        keep = self.from_start
        winds = np.unique(self.winds[keep])
        winds = winds[np.isclose(np.mod(winds, SITE_WIND_STEP_DEG), 0.0)]
        w, site = (a.ravel() for a in np.meshgrid(winds, np.arange(len(points))))
        self.winds = np.concatenate([self.winds[keep], w])
        self.starts = np.vstack([self.starts[keep], np.asarray(points, float)[site]])
        self.ideal = np.concatenate([self.ideal[keep], np.full(len(w), np.nan)])
        self.shift_deg = np.concatenate([self.shift_deg[keep], np.zeros(len(w))])
        self.from_start = np.concatenate([np.ones(int(keep.sum()), bool), np.zeros(len(w), bool)])

    def course(self, plan: Plan) -> K.Course:
        key = plan.points.tobytes()
        if self._course[0] != key:
            self._course = (key, K.Course.of(self.sailor, plan.points, self.wind_mps))
        return self._course[1]

    def sail(self, plan: Plan, jobs):
        """(cost [lanes], `kinematic.Runs`) of jobs [(choice, rows)]: each ``choice`` of
        the plan's options sailed on the runs ``rows``."""
        width = max(len(o) for opts in plan.options for o in opts)
        tables = np.full((len(jobs), len(plan.points), width), np.nan)
        margins = np.zeros((len(jobs), len(plan.points)))
        for c, (choice, _) in enumerate(jobs):
            for i, heads in enumerate(plan.lists(choice)):
                tables[c, i, : len(heads)] = heads
            margins[c] = plan.leaving_margins(choice, self.sailor.cm)
        rows = np.concatenate([r for _, r in jobs])
        lane_table = np.repeat(np.arange(len(jobs)), [len(r) for _, r in jobs])
        ctl = K.Controller.of(self.sailor.cm.mission.controller, plan.controller)
        runs = K.sail(
            self.course(plan),
            tables,
            margins,
            lane_table,
            self.winds[rows],
            self.starts[rows],
            self.horizon_s[rows],
            ctl,
            self.shift_deg[rows],
        )
        return self._cost(runs, rows), runs

    def _cost(self, runs: K.Runs, rows) -> np.ndarray:
        """The engine's cost of each run (`evaluate.Judge.lane_cost`), plus, for a run
        that timed out, `PROGRESS_WEIGHT` times the share of its route left (as the
        engine's sweep rounds count it: a change that moves a cycle on counts)."""
        to_go = self.sailor.to_target
        start = max(float(to_go.at(*self.sailor.cm.mission.start)), 1.0)
        left = np.clip(np.nan_to_num(to_go.at(runs.x, runs.y) / start, posinf=1.0), 0, 1)
        cost = np.select(
            [runs.status == K.REACHED, runs.status == K.COLLIDED],
            [TIME_WEIGHT * runs.time_s / self.ideal[rows], HARD_COST],
            1.0 + PROGRESS_WEIGHT * left,
        )
        return np.where(self.from_start[rows] | (runs.status == K.COLLIDED), cost, 0.0)

    def run(self, plan: Plan, deadline: float) -> Plan:
        """The plan with the point boat's best heading changes; stops when a round keeps
        nothing (pairs included), or before a round as long as the last would end past
        ``deadline`` (time.monotonic(); on the Solent, without that, four rounds of 45 s
        took twice their 1.5 minutes)."""
        self._started = time.monotonic()
        plan = plan_copy(plan)  # its options grow (`_moves`)
        self.add_site_runs(plan.points)
        cost, runs = self.sail(plan, [(plan.choice, np.arange(self.n))])
        self._say(plan, cost, runs, "the plan as it came")
        tried: dict[tuple, set] = {}
        pairs = False
        last = 0.0  # how long the last round took (s): a round is one batch, unstoppable
        while time.monotonic() + last < deadline:
            t0 = time.monotonic()
            jobs = self._moves(plan, cost, runs, tried, pairs)
            if not jobs:
                if pairs:
                    break
                pairs = True
                continue
            out, _ = self.sail(plan, [(c, who) for _, _, c, who in jobs])
            last = time.monotonic() - t0
            best: dict[tuple, tuple] = {}
            at = 0
            for key, opts, choice, who in jobs:
                gain = float(cost[who].sum() - out[at : at + len(who)].sum())
                at += len(who)
                tried.setdefault(key, set()).add(opts)
                if gain > MIN_GAIN and gain > best.get(key, (0.0,))[0]:
                    best[key] = (gain, choice)
            note = f"{len(jobs)} alternatives on {len({j[0] for j in jobs})} " + (
                "pairs of sites" if pairs else "sites"
            )
            if not best:
                self._say(plan, cost, runs, note + ", none better")
                if pairs:
                    break
                pairs = True
                continue
            plan, cost, runs, kept = self._keep(plan, best)
            self._say(plan, cost, runs, note + f"; changed {kept} site(s)")
            tried.clear()  # a change moves the runs through every other cell
            pairs = False
        return plan

    def _keep(self, plan: Plan, best: dict):
        """(plan, cost, runs, sites changed): every move of ``best`` together, or the
        best one alone where that does better (on every run)."""
        together = plan.choice.copy()
        for key, (_, choice) in best.items():
            together[list(key)] = choice[list(key)]
        single = max(best.values(), key=lambda b: b[0])[1]
        everyone = np.arange(self.n)
        cost, runs = self.sail(plan, [(together, everyone), (single, everyone)])
        n = self.n
        chosen, part = (together, slice(0, n))
        if cost[n:].sum() < cost[:n].sum():
            chosen, part = (single, slice(n, 2 * n))
        new = plan_copy(plan)
        new.choice = chosen.copy()
        return new, cost[part], _runs_part(runs, part), int(np.sum(chosen != plan.choice))

    def _moves(self, plan: Plan, cost, runs: K.Runs, tried, pairs: bool) -> list:
        """[(key, options, choice, runs)]: untried changes of one site's list (or, with
        ``pairs``, of the two cells a failed run spent most of its time in), each on the
        runs that visited its sites, up to `MAX_LANES` lanes."""
        failed = np.where(self.from_start, runs.status != K.REACHED, runs.status == K.COLLIDED)
        t = np.where(plan.fixed[None, :], 0.0, runs.time_in)
        share = t / np.maximum(t.sum(axis=1, keepdims=True), 1e-9)
        blame = (share * failed[:, None]).T @ cost
        visits = runs.time_in > 0
        failed_visits = visits & failed[:, None]
        more = with_lists_for_failed_winds(
            self.sailor, plan, blame, failed_visits, self.winds, self._targeted
        )
        plan.options = more.options  # the rounds' own copy (`run`)
        jobs, lanes = [], 0
        for key in cycle_pairs(t, failed) if pairs else [(int(i),) for i in np.argsort(-blame)]:
            if not pairs and blame[key[0]] <= 0:
                break
            who = np.nonzero(visits[:, list(key)].any(axis=1))[0]
            done = tried.get(key, set())
            for opts in np.ndindex(*[len(plan.options[i]) for i in key]):
                if any(o == plan.choice[i] for o, i in zip(opts, key, strict=True)) or opts in done:
                    continue
                if lanes + len(who) > MAX_LANES and jobs:
                    return jobs
                choice = plan.choice.copy()
                choice[list(key)] = opts
                jobs.append((key, opts, choice, who))
                lanes += len(who)
        return jobs

    def _say(self, plan: Plan, cost, runs: K.Runs, note: str):
        start = self.from_start
        reached = int(np.sum(runs.status[start] == K.REACHED))
        lost = int(np.sum(runs.status[start] == K.COLLIDED))
        lost_sites = int(np.sum(runs.status[~start] == K.COLLIDED))
        self.rounds.append(
            {
                "phase": "point boat",
                "elapsed_s": round(time.monotonic() - self._started, 1),
                "reached": reached,
                "lost": lost,
                "runs": int(start.sum()),
                "site_runs": int((~start).sum()),
                "site_runs_lost": lost_sites,
                "note": note,
            }
        )
        self.log(
            f"design: point boat: {reached} of {int(start.sum())} runs reach the target, "
            f"{lost} lost, {lost_sites} of {int((~start).sum())} from the sites lost, "
            f"cost {float(cost.sum()):.1f}; {note}"
        )


def _runs_part(runs: K.Runs, part) -> K.Runs:
    return K.Runs(
        runs.status[part], runs.time_s[part], runs.x[part], runs.y[part], runs.time_in[part]
    )
