"""Heading rounds on the audit's deterministic wind sweep.

The audit's sweep (`verify.analysis.audit.sweep_scenarios`: every wind direction on a
5-degree grid, a few wind speeds and start headings, no waves, no noise) is a training
set without luck: a run's outcome is the plan's, so a change of headings that makes a
failed run arrive made it arrive, and an improvement on it needs no held-out check. The
campaign's noisy scenarios have no such guarantee: on Brest, every heading change the
noisy rounds found in two design runs lowered the training cost and not that of the
held-out scenarios. The sweep is also a verdict of its own (the audit's, and the design
issue's: the target reached for every wind direction on the grid), and its failures are
mostly beats that cycle between two cells (a list with no heading that makes good toward
the target in that wind), which the plan's headings decide and the noise does not.

A round, for the sites most to blame (each failed run's cost shared among the sites it
visited by its time in each), which first get the lists best in the winds where their
boats fail: each untried alternative list of a site is run on the failed runs that
visited it, for the sweep's whole horizon (the screen: the failures are a few of the
runs); the best one of each site that makes some of them arrive is then run on the
site's other visitors, the runs that arrived (the check: a change must not break them).
A run that never enters a site's cell cannot change with its headings, so the two give a
change's exact effect on the whole sweep. Changes whose boats, before or after, never
visit each other's sites are kept together (their effects add up); the others wait for
the next round.

After a round that kept nothing the next one moves two lists at once: for the two cells
(open to change) that a failed run spent the most time in, every pair of alternatives
on the failed runs that visited both, screened and checked as above. A beat that cycles
between two cells can need both lists changed: a change of either alone moves the cycle,
or breaks the runs that the other list brings home.

A failed run costs a little more the less of its route it sailed (`_cost`), so that a
change that moves a cycle on along a channel counts before the one that ends it; the
check runs the likeliest breakages first (`PRECHECK_RUNS`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from verify.design.evaluate import HARD, through_changed
from verify.design.search import MIN_GAIN, Plan, plan_copy, site_blame

SCREEN_LANES = 1024  # lanes of one screening batch
# ideal times a screened run gets; None: the sweep's own (`SWEEP_HORIZON_FACTOR`). Half
# of it was tried: the failed runs are the long ones (a cycle sails to its horizon), but
# a beat in light air that a change mends can need more than two ideal times, and a
# screen cut there costs more than the cycle it replaces (on Brest, D113's lists in the
# light south-westerlies: every alternative makes the four failed runs arrive within the
# sweep's horizon, and none was kept with screens of 2)
SCREEN_FACTOR = None
# a failed run's cost grows by this times the share of its route it had left (`_cost`)
PROGRESS_WEIGHT = 0.5
# arrivals through a site whose check runs first (see `_round`)
PRECHECK_RUNS = 64


@dataclass
class SweepRounds:
    """Runs rounds on ``judge`` (whose scenarios are the sweep's runs) until a deadline;
    ``log`` gets one line a round."""

    judge: object  # `verify.design.evaluate.Judge` over the sweep's runs
    log: object = print
    # `verify.design.search.Sailor` of the mission: lists for the failed runs' winds;
    # None: the plan's options only
    sailor: object = None
    rounds: list = field(default_factory=list)
    _targeted: set = field(default_factory=set)  # sites given lists for their winds
    _round_s: float = 0.0  # how long the next round is taken to last (s)
    _pairs_next: bool = False  # the next round tries pairs (the last one kept nothing)
    _base: tuple | None = None  # (plan, cost, results) on every run, for `keeps`
    _full_s: float = 0.0  # how long the last run of every run took (s)

    def _run(self, plan: Plan, jobs, horizon_factor=None):
        """Cost of each lane and the results of jobs [(choice, rows)]: each ``choice`` of
        the plan's options on the sweep's ``rows``; ``horizon_factor``: each run's horizon
        that many ideal times instead of the sweep's."""
        tables, rows = [], []
        for choice, who in jobs:
            tables += [plan.table(choice)] * len(who)
            rows.append(who)
        rows = np.concatenate(rows)
        campaign = self.judge.campaign
        if horizon_factor is not None:
            self.judge.campaign = dataclasses.replace(campaign, horizon_factor=horizon_factor)
        try:
            res = self.judge.run(tables, rows, [plan.controller] * len(rows))
        finally:
            self.judge.campaign = campaign
        return self._cost(res), res

    def _cost(self, res) -> np.ndarray:
        """The judge's cost of each lane, plus, for a boat that neither arrived nor was
        lost, `PROGRESS_WEIGHT` times the share of the route it still had to sail at the
        end (the shore-weighted cost to go from its last position over that of the start).
        Without it a change is worth nothing until it makes a failed run arrive: on Brest
        the beats cycle in a chain of cells along one channel, a change at one cell moves
        the cycle on to the next, and no single change was ever seen to make a run
        arrive (two rounds of 99 alternatives on 19 sites, none better)."""
        cost = self.judge.lane_cost(res)
        if self.sailor is None:
            return cost
        to_go = self.sailor.to_target
        start = max(float(to_go.at(*self.judge.cm.mission.start)), 1.0)
        left = np.asarray(to_go.at(res["end_x_m"], res["end_y_m"]), float) / start
        left = np.clip(np.nan_to_num(left, nan=1.0, posinf=1.0), 0.0, 1.0)
        stuck = ~np.isin(res["outcome"], ("reached", *HARD))
        extra = PROGRESS_WEIGHT * np.where(stuck, left, 0.0)
        w = self.judge.weights
        return cost + (extra if w is None else extra * w[res["row"]])

    def _say(self, started: float, cost, res, note: str):
        reached, lost = _counts(res)
        self.rounds.append(
            {
                "phase": "sweep",
                "elapsed_s": round(time.monotonic() - started, 1),
                "reached": reached,
                "lost": lost,
                "runs": len(cost),
                "evaluations": self.judge.evaluations,
                "note": note,
            }
        )
        self.log(
            f"design: sweep: {reached} of {len(cost)} deterministic runs reach the target, "
            f"{lost} lost, {self.judge.evaluations} scenario runs{'; ' + note if note else ''}"
        )

    def run(self, plan: Plan, deadline: float) -> Plan:
        """The plan with the sweep's best heading changes; a round starts only when one as
        long as the last would end by ``deadline`` (time.monotonic())."""
        started = time.monotonic()
        cost, res = self.results(plan)
        # a round runs a screen and a check, each up to as long as a run of every run
        # (Brest, a loaded machine: that run 5 minutes, the first round 10)
        self._round_s = 2.0 * self._full_s
        self._say(started, cost, res, "the plan as it came")
        tried: dict[tuple, set] = {}  # move's sites -> their options tried
        while time.monotonic() + self._round_s < deadline:
            t0 = time.monotonic()
            plan, cost, res, note = self._round(plan, cost, res, tried, deadline)
            self._round_s = time.monotonic() - t0
            if note is None:
                break
            self._say(started, cost, res, note)
        self._base = (plan, cost, res)
        return plan

    def results(self, plan: Plan):
        """(cost, results) of ``plan`` on every run of the sweep: only the runs through
        the sites whose lists differ from those of the last plan known (`through_changed`),
        all of them the first time."""
        from verify.design.mission_file import compiled
        from verify.design.search import _sites

        self.judge.cm = compiled(self.judge.cm, _sites(plan), None)  # the plan's points
        if self._base is None or not _same_but_lists(self._base[0], plan):
            t0 = time.monotonic()
            cost, res = self._run(plan, [(plan.choice, np.arange(self.judge.n))])
            self._full_s = time.monotonic() - t0
        else:
            known, cost, res = self._base
            cost, res = through_changed(
                known, plan, cost, res, lambda who: self._run(plan, [(plan.choice, who)])
            )
        self._base = (plan, cost, res)
        return cost, res

    @property
    def full_s(self) -> float:
        """How long the last run of every sweep run took (s; 0 before one)."""
        return self._full_s

    def has_base(self, plan: Plan) -> bool:
        """Whether the sweep's results of ``plan`` are known (`keeps` need not run it)."""
        return self._base is not None and self._base[0] is plan

    def keeps(self, plan: Plan, trial: Plan) -> tuple[bool, str]:
        """Whether ``trial`` (``plan`` with some sites' lists changed) brings at least as
        many of the sweep's runs to the target as ``plan`` and loses no more of them, and
        a note of the counts. The noisy rounds keep a change for what it does on noisy
        boats, where it may undo what the sweep's rounds won: on Brest, a repair's noisy
        rounds changed D39's list for a campaign gain and the audit fell from 853 to 838
        of 864 runs, the north-north-west winds failing again. Only the runs that entered
        a changed site run again (the others cannot change)."""
        if not self.has_base(plan):
            self.results(plan)
        _, cost, res = self._base
        new_cost, out = through_changed(
            plan, trial, cost, res, lambda who: self._run(trial, [(trial.choice, who)])
        )
        before, after = _counts(res), _counts(out)
        ok = after[0] >= before[0] and after[1] <= before[1]
        if ok:
            self._base = (trial, new_cost, out)
        return ok, (
            f"sweep {before[0]} -> {after[0]} of {self.judge.n} reach, "
            f"{before[1]} -> {after[1]} lost"
        )

    def _round(self, plan: Plan, cost, res, tried, deadline: float):
        """One round: (plan, cost, results, what it did), or a note of None when nothing
        is left to try. Past ``deadline`` (time.monotonic()) after its screen or its first
        checks, it keeps nothing (a round's length is known only once it has run: the
        first on a Kiel design took 400 s, 5.4 times the run of every run, and the design
        ended 2 minutes late). A move is a change of the lists of a few sites at once,
        keyed by their indices: one site's, or, after a round that kept nothing, two
        sites' whose cells a failed run spent most of its time in (a cycle between two
        cells that no change of one of them ends)."""
        failed = res["outcome"] != "reached"
        if not failed.any():
            return plan, cost, res, None
        visited = res["time_in_site"] > 0
        blame = site_blame(plan, cost, res, by_time=True)
        plan = self._with_lists_for_failed_winds(plan, blame, visited & failed[:, None])
        # pairs after a round that kept nothing, or when no single move is left
        jobs = self._pair_moves(plan, res, failed, tried) if self._pairs_next else []
        if not jobs:
            jobs = self._single_moves(plan, blame, visited & failed[:, None], tried)
        if not jobs and not self._pairs_next:
            jobs = self._pair_moves(plan, res, failed, tried)
        if not jobs:
            return plan, cost, res, None
        pairs = len(jobs[0][0]) == 2
        screen, out = self._run(plan, [(c, who) for _, _, c, who in jobs], SCREEN_FACTOR)
        # move: (gain, options, choice, the failed runs screened, their costs and results)
        best: dict[tuple, tuple] = {}
        at = 0
        for key, opts, choice, who in jobs:
            part = slice(at, at + len(who))
            at += len(who)
            gain = float(screen[part].sum() - cost[who].sum())
            tried.setdefault(key, set()).add(opts)
            if gain < -MIN_GAIN and gain < best.get(key, (0.0,))[0]:
                best[key] = (gain, opts, choice, who, screen[part], _part(out, part))
        note = f"{len(jobs)} alternatives on {len({j[0] for j in jobs})} " + (
            "pairs of sites" if pairs else "sites"
        )
        self._pairs_next = False
        if not best:
            self._pairs_next = not pairs
            return plan, cost, res, note + ", none better"
        if time.monotonic() > deadline:
            return plan, cost, res, note + "; the deadline came before their check: none kept"
        # the check, in full: each move's best change on the other runs through its sites
        # (those that arrived: it must not break them) and on the failed ones that a
        # shorter screen left running (an arrival or a collision before the screen's
        # horizon is the same in full: the runs are deterministic). It runs first what a
        # change may have fixed (the timeouts) and the PRECHECK_RUNS arrivals that spent
        # the longest in its sites (those its headings steer longest: the likeliest to
        # break); a change whose damage there already outweighs its gain is dropped
        # without running the rest (on Brest most of a round's time was the check of
        # changes it then dropped)
        stands, first, later = {}, [], []
        for key, (_, _, choice, screened, f_cost, f_res) in best.items():
            keep = np.full(len(screened), True)  # the screen's results that stand
            if SCREEN_FACTOR is not None:
                keep = f_res["outcome"] != "timeout"
            stands[key] = (screened[keep], f_cost[keep], _part(f_res, keep))
            sites = list(key)
            arrived = np.nonzero(visited[:, sites].any(axis=1) & ~failed)[0]
            spent = res["time_in_site"][arrived][:, sites].sum(axis=1)
            by_time = arrived[np.argsort(-spent, kind="stable")]
            first.append((key, choice, np.concatenate([screened[~keep], by_time[:PRECHECK_RUNS]])))
            later.append((key, choice, by_time[PRECHECK_RUNS:]))
        checked = self._checked(plan, first, cost, stands)
        later = [c for c in later if checked[c[0]][0] < -MIN_GAIN]
        if later and time.monotonic() > deadline:
            return plan, cost, res, note + "; the deadline came during their check: none kept"
        dropped = len(best) - len(later)
        effects = []
        for key, (gain, who, c, r) in self._checked(plan, later, cost, checked).items():
            if gain < -MIN_GAIN:
                effects.append((gain, key, who, c, r))
        if dropped:
            note += f"; {dropped} dropped at the first runs of their check"
        if not effects:
            self._pairs_next = not pairs
            return plan, cost, res, note + f"; {len(best)} broke runs that arrived: none kept"
        new, cost, res = plan_copy(plan), cost.copy(), {k: np.array(v) for k, v in res.items()}
        # changes kept together must not see each other's boats, before or after: then
        # each one's effect is what its check measured
        taken = np.zeros(len(cost), bool)
        seen = np.zeros(len(plan.points), bool)  # sites that the kept changes' boats visit
        changed = []
        for _, key, who, c, r in sorted(effects, key=lambda e: e[0]):
            sites = list(key)
            visits = np.any(r["time_in_site"] > 0, axis=0) | np.any(visited[who], axis=0)
            if taken[who].any() or seen[sites].any() or visits[changed].any():
                tried[key].discard(best[key][1])  # judged again next round
                continue
            new.choice[sites] = best[key][1]
            taken[who] = True
            seen |= visits
            cost[who] = c
            for k, v in r.items():
                if k != "row":
                    res[k][who] = v
            changed += sites
        for i in changed:  # the alternatives of sites seen by the same boats may help now
            for key in list(tried):
                if np.any(visited[:, i][:, None] & visited[:, list(key)]):
                    tried.pop(key, None)
        return new, cost, res, note + f"; changed {len(changed)} site(s)"

    def _single_moves(self, plan: Plan, blame, failed_visits, tried) -> list:
        """[(key, options, choice, runs)]: each untried alternative list of the sites most
        to blame, on the failed runs that visited the site, up to `SCREEN_LANES` runs."""
        jobs, lanes = [], 0
        for i in np.argsort(-blame, kind="stable"):
            if blame[i] <= 0 or lanes >= SCREEN_LANES:
                break
            who = np.nonzero(failed_visits[:, i])[0]
            done = tried.get((int(i),), set())
            for k in range(len(plan.options[i])):
                if k == plan.choice[i] or (k,) in done or not len(who):
                    continue
                if lanes + len(who) > SCREEN_LANES and jobs:
                    break
                choice = plan.choice.copy()
                choice[i] = k
                jobs.append(((int(i),), (k,), choice, who))
                lanes += len(who)
        return jobs

    def _pair_moves(self, plan: Plan, res, failed, tried) -> list:
        """[(key, options, choice, runs)]: for the two cells open to change that each
        failed run spent most of its time in (the pairs that hold the most failed runs
        first), every untried change of both lists at once (one of them alone is a single
        move), on the failed runs that visited both, up to `SCREEN_LANES` runs."""
        t = np.where(plan.fixed, 0.0, np.asarray(res["time_in_site"], float))
        jobs, lanes = [], 0
        for i, j in cycle_pairs(t, failed):
            who = np.nonzero(failed & (t[:, i] > 0) & (t[:, j] > 0))[0]
            done = tried.get((i, j), set())
            for a in range(len(plan.options[i])):
                for b in range(len(plan.options[j])):
                    if a == plan.choice[i] or b == plan.choice[j] or (a, b) in done:
                        continue
                    if lanes + len(who) > SCREEN_LANES and jobs:
                        return jobs
                    choice = plan.choice.copy()
                    choice[[i, j]] = (a, b)
                    jobs.append(((i, j), (a, b), choice, who))
                    lanes += len(who)
        return jobs

    def _checked(self, plan: Plan, checks, cost, so_far) -> dict:
        """{move: (gain, runs, their costs, their results)} of each move's best change
        after running ``checks`` [(move, choice, runs)] in full, on top of ``so_far``
        {move: (..., runs, their costs, their results)} known already (the gain, if
        there, is recomputed)."""
        todo = [c for c in checks if len(c[2])]
        after, out = self._run(plan, [(c, who) for _, c, who in todo]) if todo else (0, {})
        done, at = {}, 0
        for i, _, full in checks:
            *_, who, c, r = so_far[i]
            if len(full):
                part = slice(at, at + len(full))
                at += len(full)
                who, c = np.concatenate([who, full]), np.concatenate([c, after[part]])
                r = {n: np.concatenate([r[n], out[n][part]]) for n in r}
            done[i] = (float(c.sum() - cost[who].sum()), who, c, r)
        return done

    def _with_lists_for_failed_winds(self, plan: Plan, blame, failed_visits) -> Plan:
        """The plan with, for each blamed site not given them yet, the candidate lists
        best in the winds of the failed runs that visited it (`Sailor.options_for`)
        added to its options: a site's offline options are the best over every wind, and
        a cell where boats cycle in a south-westerly may need the list best in that."""
        if self.sailor is None:
            return plan
        winds = self.judge.cols["wind_from_deg"]
        return with_lists_for_failed_winds(
            self.sailor, plan, blame, failed_visits, winds, self._targeted
        )


def with_lists_for_failed_winds(sailor, plan: Plan, blame, failed_visits, winds, given: set):
    """``plan`` (a copy where anything is added) with, for each blamed site open to change
    and not in ``given`` (which it then joins), the candidate lists best in the winds
    (compass deg, one per run) of the failed runs that visited it (``failed_visits``
    [runs, S]; `Sailor.options_for`) added to its options."""
    out = plan
    for i in np.nonzero((blame > 0) & ~plan.fixed)[0]:
        if int(i) in given or not failed_visits[:, i].any():
            continue
        given.add(int(i))
        extra = sailor.options_for(plan.points, int(i), winds[failed_visits[:, i]])
        extra = [o for o in extra if o not in plan.options[i]]
        if extra:
            out = plan_copy(plan) if out is plan else out
            out.options[i] = list(plan.options[i]) + extra
    return out


def cycle_pairs(time_in_site, failed) -> list:
    """The pairs of sites (i < j) that failed runs spent the most time in, each pair the
    two sites of one run (``time_in_site`` [runs, S], s; 0 for a site closed to change),
    the pairs that hold the most failed runs first."""
    order = np.argsort(-time_in_site, axis=1)[:, :2]
    runs_of: dict[tuple, int] = {}
    for run in np.nonzero(failed)[0]:
        i, j = sorted(int(s) for s in order[run])
        if time_in_site[run, i] > 0 and time_in_site[run, j] > 0:
            runs_of[(i, j)] = runs_of.get((i, j), 0) + 1
    return sorted(runs_of, key=lambda p: -runs_of[p])


def where_failures_stay(points, res, per_run: int = 2) -> np.ndarray:
    """[S] bool: the ``per_run`` sites (of ``points``, m) each failed run spent the
    longest in (a beat that cycles between two cells, a boat that drifts onto the shore
    of the one it lies in), and the site where each lost run ended (a heading that takes
    a boat onto the land in a minute): the sites whose lists a repair opens to change for
    the sweep."""
    from verify.missions.mission import nearest_site

    t = np.asarray(res["time_in_site"], float)
    out = np.zeros(t.shape[1], bool)
    for run in np.nonzero(res["outcome"] != "reached")[0]:
        top = np.argsort(-t[run], kind="stable")[:per_run]
        out[top[t[run, top] > 0]] = True
    lost = np.isin(res["outcome"], HARD)
    out[nearest_site(points, res["end_x_m"][lost], res["end_y_m"][lost])] = True
    return out


def _same_but_lists(a: Plan, b: Plan) -> bool:
    """Whether two plans differ at most in their sites' lists (the same points, controller,
    margin rule and guards), so that a run through none of the sites whose lists differ
    ends the same under both."""
    return (
        a.points.shape == b.points.shape
        and bool(np.all(a.points == b.points))
        and a.controller == b.controller
        and a.margin_cap == b.margin_cap
        and (a.guards is None) == (b.guards is None)
        and (a.guards is None or a.guards.buffer_m == b.guards.buffer_m)
    )


def _counts(res) -> tuple[int, int]:
    """(runs that reach the target, runs lost: collisions and escapes)."""
    return int(np.sum(res["outcome"] == "reached")), int(np.sum(np.isin(res["outcome"], HARD)))


def _part(results: dict, rows) -> dict:
    """The results of some of the runs (a slice or a mask)."""
    return {n: v[rows] for n, v in results.items()}
