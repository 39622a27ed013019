"""The search: improve a plan's headings (and controller timings, and sites) with the
engine as the judge, on training scenarios drawn with the search's own seed.

A `Plan` holds the reference points and, for every site, its candidate heading lists
(from `verify.design.layout`, best first by the offline score) and which one is chosen.
Each round (coordinate descent over the discrete choices):

1. the plan is run on every training scenario (one lane each), which gives every
   scenario's cost (`verify.design.evaluate.Judge.lane_cost`) and the sites it visited;
2. the sites are ranked by the cost of the failed scenarios that visited them (a
   collision's or escape's own cell counts double); for the worst ones, each untried
   alternative list is run on exactly the scenarios that visited the site (the others
   cannot change, see `verify.design.evaluate`), all in one batch;
3. every site's best improving alternative is applied; the improvements together and
   the best one alone run side by side (two changed sites seen by the same boats may
   undo each other), and the better of the two is kept if it also lowers the cost of
   held-out scenarios (`Search._confirmed`) and brings no fewer of the deterministic
   sweep's runs to the target (`verify.design.sweep_rounds.SweepRounds.keeps`).

First, and again after the controller's settings if they changed, heading rounds on the
point boat (``point_boat``, `verify.design.kinematic_rounds`): a kinematic model that
judges hundreds of alternatives in seconds, for at most ``point_boat_share`` of the
budget each time. Then, before the engine's heading rounds, once, a few settings of the
sail's trim range, the course check, the rudder and the site margins (each site's own:
the widest its headings allow, `verify.design.layout.Margins`, up to a cap) are tried on
every training scenario
(``CONTROLLER_TRIES``: on the paper's model they change the failures more than any one
site does), several side by side in one batch, until they are all tried or
``controller_share`` of the budget has passed; then, for a share of the time left, heading
rounds on the audit's deterministic sweep (``sweep``, `verify.design.sweep_rounds`).
After them, a
site whose failures no alternative list removes is split: a new site goes where its
boats failed, with its own candidate lists (``allow_split``). The pilot that the noisy
heading rounds train on (`Search.focus_on`) also judges the controller round's last kept
setting again, beside the same lists without it (`Search._without_last_setting`). The
search stops at its deadline (it starts no round that a round as long as the last would
carry past it) or when nothing is left to try.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from verify.design import layout as L
from verify.design.evaluate import HARD, Judge, focused_rows, heading_table, through_changed

# controller settings tried once (mission-file units in the names, model units in the values)
CONTROLLER_TRIES = (
    # In the order of their worth on Brest-sized missions (run five side by side, so the
    # first batches count most where the budget is short): from the default controller,
    # the sweep's early end and a tighter mainsheet minimum took a Brest design's score
    # from 6.7 to 0.46 (the wind's estimate, tried with them, was not kept there); then
    # the margins (on the shipped Brest mission, 512 scenarios: 62.9 % arrival and 0.6 %
    # collisions with 40 m everywhere, 88.5 % and 1.6 % with each site's own margin up to
    # 400 m), which the old order (margins sixth) never reached, and which, tried first
    # from the default controller (boats in irons, collisions), looked worse than 40 m
    # everywhere.
    {"sweep_stop": 0.5},  # the sweep ends past the best sheet (keeps way on close-hauled)
    {"sheet_min": math.radians(25.0)},
    # out of irons by the wind's estimate, never turning the long way round (a gybe loses
    # ground on a beat): from-scratch designs of Kiel, the Solent and Marseille, 1,024
    # validation scenarios each, 60.7 -> 64.3 %, 83.0 -> 88.2 % and 86.3 -> 90.6 %
    # arrival against no estimate; gybing whenever it is known, Kiel 56.1 %
    {"irons_memory": 600.0, "irons_tack": 2.0},
    # a site margin of 40 m before the sites' own margins, which are never narrower than
    # the controller's: those near the shore then keep 40 m rather than the default 15 m,
    # which GPS noise along an edge crosses
    {"site_margin": 40.0},
    # out of irons by bearing away with the sheet flat, no memory of the wind after it
    # (on the Solent's designed mission, its head and beam winds: 256 scenarios, 70 -> 95
    # arrivals, 2 -> 1 collisions; 600 s with a 30 deg spread: 84 and 19; in the lake's
    # light air it costs collisions, 0.1 -> 7.0 %): second batch, on top of the sheet
    # minimum the first keeps
    {"irons_memory": 1.0},
    # every site its own margin (m), the widest its headings allow up to this: a beat
    # tacks where it crosses a cell's edge (wide in open water: tacks far apart), and
    # near the shore a narrow one keeps a boat from holding its heading onto land
    {"margin_cap": 400.0},
    {"margin_cap": 150.0},
    {"sheet_min": math.radians(30.0)},
    {"sheet_min": math.radians(20.0)},
    {"check_grace": 60.0},
    {"check_grace": 90.0},
    {"check_window": 20.0},
    # a beat tacks at a cell's edge: with a wider margin its tacks are further apart
    {"site_margin": 100.0},
    {"site_margin": 150.0},
    {"rudder_gain": 2.0},
    {"rudder_gain": 4.0},
    # give up a heading the boat crawls along, and resume the heading held in the cell
    # just left: a beat in open water with wide tacks (the audit's test mission arrives
    # in every run of its sweep with these and a 200 m margin)
    {"check_slow": 0.4, "resume": 1.0},
    {"site_margin": 200.0},
    # after a stall, tack first and gybe only after a failed tack (on the shipped Brest
    # mission with its lists made safe, 89.7 % arrival against 88.3 % and no collisions;
    # on lists with headings that reach land, the beats it keeps going end on the shore)
    {"irons_memory": 600.0, "irons_tack": 1.0},
    # gybe whenever the estimate is known (helped in open water before the tacks above)
    {"irons_memory": 600.0, "irons_tack": 0.0},
    # a beat holds its tack across cells (on open water with flank sites it more than
    # doubled the arrivals in a head wind; on lists not made for it, collisions)
    {"keep_heading": math.radians(20.0)},
    # a stalled bow lies within 30 deg of the wind: two stalls bracket it (on the shipped
    # Brest mission a boat stalled either side of a southerly, then gybed round between
    # the two headings onto the shore; docs/missions.md)
    {"irons_memory": 600.0, "irons_spread": math.radians(30.0)},
)
MAX_LANES = 512  # lanes of one batch of alternatives (several compiled sizes cost compile time)
# A change is kept only when it lowers the training cost (summed over the training
# scenarios) by more than this: half a missed arrival. A gain below it is worth less than
# any one outcome (arrival times, TIME_WEIGHT), and says nothing of the collisions that 96
# scenarios cannot show: on Brest, `sheet_min_deg` 25 was kept for such a gain (0.2730 ->
# 0.2729 a scenario) and doubled the collisions on the validation seed (41 against 22 of
# 2048, arrival the same).
MIN_GAIN = 0.5
# a heading round's runs are reckoned this much longer than their estimate: a round's
# pace varies with the scenarios its changes run again (a Kiel Fjord design's first
# heading round, reckoned to fit in the 4.4 minutes left, ended 0.3 minutes late)
ROUND_SLACK = 1.2
ALTERNATIVES = 6  # candidate lists kept per site
TARGETED = 3  # lists best in the winds where a site's boats fail, added by the sweep rounds


@dataclass
class Plan:
    points: np.ndarray  # [S, 2] reference points (m)
    options: list  # per site: list of candidate heading lists (compass deg), best first
    choice: np.ndarray  # [S] int: the option chosen for each site
    why: list  # per site: why it is there (for the mission file)
    fixed: np.ndarray  # [S] bool: sites the search must leave alone (repair)
    controller: dict = field(default_factory=dict)  # ControllerParams overrides
    # each site's own hysteresis: the widest its heading list allows (`layout.Margins`,
    # of these points), at most this (m); None: the controller's site_margin everywhere
    margin_cap: float | None = None
    geometry: object = None  # `layout.Margins` of ``points`` (with a margin_cap)
    # [S] the input mission's own margins (m; NaN: none) of the sites whose first option
    # is the input's list: held while no margin_cap is set and the site keeps that list
    # (the margin was chosen for it); None: no site has one
    given_margins: np.ndarray | None = None
    # `guard.GuardBook` of ``points``: every list judged (and written) with its shore
    # guards; None: no guards
    guards: object = None

    def lists(self, choice=None):
        c = self.choice if choice is None else choice
        return [self.options[i][int(k)] for i, k in enumerate(c)]

    def margins(self, choice=None):
        """[S] each site's own margin (m; NaN: the controller's) with the lists of
        ``choice``, or None."""
        if self.margin_cap is None:
            if self.given_margins is None:
                return None
            c = self.choice if choice is None else choice
            return np.where(np.asarray(c) == 0, self.given_margins, np.nan)
        floor = float(
            self.controller.get("site_margin", self.geometry.cm.mission.controller.site_margin)
        )
        return np.array(
            [
                self.geometry.given(i, h, self.margin_cap, floor)
                for i, h in enumerate(self.lists(choice))
            ]
        )

    def leaving_margins(self, choice=None, cm=None) -> np.ndarray:
        """[S] how far past its edge a boat holds each site (m): its own margin, else the
        controller's (that of ``cm``'s mission under the plan's settings; default the
        mission of the plan's guards or geometry)."""
        if cm is None:
            cm = self.guards.cm if self.guards is not None else self.geometry.cm
        floor = float(self.controller.get("site_margin", cm.mission.controller.site_margin))
        own = self.margins(choice)
        if own is None:
            return np.full(len(self.points), floor)
        return np.where(np.isnan(own), floor, own)

    def guard_lists(self, choice=None):
        """Each site's shore guards (compass deg, m) with the lists of ``choice``, as the
        mission file's ``guard_deg`` and ``guard_m`` (None: none), or None with no guards."""
        if self.guards is None:
            return None
        held = self.leaving_margins(choice)
        return [self.guards.of(i, h, held[i]) for i, h in enumerate(self.lists(choice))]

    def table(self, choice=None):
        """(headings [S, H] rad, counts [S], margins [S] m or None, shore guards (direction
        [S, H] rad, distance [S, H] m) or None) for the engine."""
        heads, counts = heading_table(self.lists(choice), 4)
        guard = None
        if self.guards is not None:
            guard = self.guards.table(
                self.lists(choice), self.leaving_margins(choice), heads.shape[1]
            )
        return heads, counts, self.margins(choice), guard


class Sailor:
    """The offline geometry of one mission: cost to go, clearance, polar, no-go angle."""

    def __init__(self, cm):
        from model.polar import no_go_angle

        m = cm.mission
        self.cm = cm
        self.to_target = L.cost_to_go(cm, m.target)
        self.from_start = L.cost_to_go(cm, m.start)
        self.clear = L.clearance(cm)
        self.speed = L.polar_speed(m)
        self._geometry = (None, None)  # (points' bytes, their `layout.Margins`)
        self._scored = (None, {})  # (points' bytes, {site: its `layout.HeadingScores`})
        cp = m.controller
        self.no_go_deg = math.degrees(
            no_go_angle(1.0, m.boat, cp.rudder_max, cp.sheet_min, cp.sheet_max)
        )

    def geometry(self, points) -> L.Margins:
        """`layout.Margins` of ``points`` (the last one made is kept: building it takes a
        while and every margin try of one plan needs the same)."""
        key = np.asarray(points, float).tobytes()
        if self._geometry[0] != key:
            self._geometry = (key, L.Margins(self.cm, points, self.clear))
        return self._geometry[1]

    def guard_book(self, points, buffer_m: float):
        """A `guard.GuardBook` of ``points`` (shore guards computed with ``buffer_m``)."""
        from verify.design.guard import GuardBook, Guards

        return GuardBook(Guards(self.cm, points, self.clear), buffer_m)

    def route_length(self) -> float:
        """Shore-weighted water distance from the start to the target (m; inf: none)."""
        return float(self.to_target.at(*self.cm.mission.start))

    def _scores(self, points, sites):
        """`layout.HeadingScores` of each of ``sites`` (default all) of ``points`` (those
        of the last points scored are kept: `safer` and then `options` score the same
        sites of one plan, a few tenths of a second each)."""
        key = np.asarray(points, float).tobytes()
        if self._scored[0] != key:
            self._scored = (key, {})
        done = self._scored[1]
        owner = None
        for i in range(len(points)) if sites is None else sites:
            if i not in done:
                owner = L.owners(points, self.clear) if owner is None else owner
                done[i] = L.heading_scores(
                    self.cm,
                    i,
                    points,
                    owner,
                    self.clear,
                    self.to_target,
                    self.no_go_deg,
                    self.speed,
                )
            yield done[i]

    def options(self, points, sites=None):
        """Candidate heading lists of ``sites`` (default all) of ``points``."""
        out = []
        for hs in self._scores(points, sites):
            lists, _ = L.best_lists(hs, ALTERNATIVES)
            out.append([[float(h) for h in row] for row in lists])
        return out

    def options_for(self, points, i: int, winds_deg, n: int = TARGETED) -> list:
        """The ``n`` candidate lists of site i best in the winds ``winds_deg`` (compass
        deg they come from, one per failed run): half their worth from those winds, half
        from the whole grid (a list must still do in the others)."""
        hs = next(self._scores(points, [i]))
        grid = hs.sailable.shape[1]  # winds every 360 / grid deg
        at = np.round(np.asarray(winds_deg, float) * grid / 360.0).astype(int) % grid
        weights = np.full(grid, 0.5 / grid)
        np.add.at(weights, at, 0.5 / max(len(at), 1))
        lists, _ = L.best_lists(hs, n, weights=weights)
        return [[float(h) for h in row] for row in lists]

    def safer(self, points, lists, sites) -> dict:
        """{site: its list made safe (`layout.safer_list`)} for those of ``sites`` whose
        list (``lists[site]``, compass deg) has a heading that can reach land from more
        than a tenth of its cell and a safe one to put in its place."""
        out = {}
        for i, hs in zip(sites, self._scores(points, sites), strict=True):
            new = L.safer_list(hs, lists[i])
            if new != [float(h) for h in lists[i]]:
                out[i] = new
        return out


def default_spacing(sailor: Sailor, campaign, max_sites: int) -> tuple[np.ndarray, float]:
    """Reference points for a mission from scratch, and the route spacing used.

    A cell must be large enough for the controller to judge a heading in it: the route
    spacing is the distance a boat sails at the campaign's mean wind speed (a typical
    point of the polar) in half of the course check's grace and window, at least 6
    raster cells; it is coarsened until there are at most ``max_sites`` sites.
    """
    m = sailor.cm.mission
    cp = m.controller
    wind = campaign.dists.get("wind_speed_mps")
    a = float(np.mean(wind.values)) if wind is not None else 0.3
    from verify.engine.ideal import Polar

    v = a * float(np.median(Polar(m).speed))
    spacing = max(0.5 * v * (cp.check_grace + cp.check_window), 6.0 * m.resolution_m)
    while True:
        pts = L.place_sites(sailor.cm, sailor.to_target, sailor.from_start, spacing)
        if len(pts) <= max_sites:
            return pts, spacing
        spacing *= 1.2


def new_plan(
    sailor: Sailor, points, given=None, fixed=None, given_why=None, given_margins=None
) -> Plan:
    """A plan over ``points``; ``given`` heading lists (per site, or None) come first
    among the options of their sites (the mission's own, for repair); ``given_why``: the
    mission file's comment line for each site with a given list (the given sites come
    first); ``given_margins``: the mission file's ``margin_m`` of the given sites (m, or
    None; in the same order), kept with their lists."""
    from verify.design.mission_file import KEPT

    options = sailor.options(points)
    why = []
    m = sailor.cm.mission
    for i, p in enumerate(points):
        if given is not None and given[i] is not None:
            options[i] = [list(given[i])] + [o for o in options[i] if o != list(given[i])]
            why.append(KEPT if given_why is None else given_why[i])
        elif math.dist(p, m.target) < 1e-6:
            why.append("at the target: its cell sends boats that miss the circle back")
        else:
            why.append(f"{sailor.to_target.at(*p):.0f} m (shore-weighted) from the target")
    n = len(points)
    own = np.full(n, np.nan)
    for i, mg in enumerate(given_margins or []):
        if mg is not None and given is not None and given[i] is not None:
            own[i] = mg
    return Plan(
        np.asarray(points, float),
        options,
        np.zeros(n, int),
        why,
        np.zeros(n, bool) if fixed is None else np.asarray(fixed, bool),
        given_margins=own if np.isfinite(own).any() else None,
    )


@dataclass
class Search:
    """Runs the rounds; ``log`` gets one progress line per round."""

    judge: Judge
    sailor: Sailor
    deadline: float  # time.monotonic() at which to stop
    log: object = print
    tune_controller: bool = True  # repair leaves the team's controller settings alone
    allow_split: bool = True
    max_sites: int = 200
    # the heading rounds train on a stratified sample of a pilot run of this many
    # scenarios (`focus_on`); 0: on the scenarios the judge came with
    pilot: int = 0
    focused_size: int = 128  # training scenarios drawn from the pilot
    # held-out scenarios drawn from the rest of the pilot: a heading change is kept only
    # when it also lowers their cost (`_confirmed`); 0: none
    holdout_size: int = 0
    # heading rounds on the audit's deterministic sweep (`sweep_rounds.SweepRounds`),
    # after the controller's and before the others, for this share of the time left
    sweep: object = None
    sweep_share: float = 0.5
    # the controller's round starts no batch after its first past this share of the
    # budget: on a 145-site coast it never ran out of tries, spent the whole budget
    # (a batch of five tries is three minutes there), and left the headings unjudged
    controller_share: float = 0.5
    # heading rounds on the point boat (`kinematic_rounds.PointBoatRounds`), before the
    # controller's round and again after it when it changed the settings, each for at
    # most this share of the budget; None: none
    point_boat: object = None
    point_boat_share: float = 0.1
    _n_train: int | None = None  # after `focus_on`, the judge's first rows train
    # (the controller round's best before its last kept setting, that setting), when the
    # round kept two or more: the pilot judges the last one again (`focus_on`)
    _last_setting: tuple | None = None
    _pilot_rows: np.ndarray | None = None  # the pilot's rows of the training scenarios
    _held: tuple | None = None  # (plan, cost, results) on the held-out rows
    rounds: list = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)
    last_round_s: float = 0.0  # how long the last round (or controller try) took (s)
    last_round_runs: int = 0  # and how many scenario runs it made
    _heading_runs: int = 0  # scenario runs of the last heading round that ran any
    # how much longer the training and held-out scenarios run than the pilot's on
    # average (its end times; at least 1): the sample is mostly the pilot's failures,
    # which run to their horizon
    _first_pace: float = 1.0

    def evaluate(self, plan: Plan):
        """(cost [n], per-lane results) of ``plan`` on every training scenario."""
        return self.evaluate_side_by_side([plan])[0]

    def evaluate_side_by_side(self, plans: list[Plan], rows=None):
        """`evaluate` of several plans of the same reference points, in one batch (on
        the judge's scenarios ``rows``; default the training scenarios): an
        evaluation lasts as long as its slowest boat, and its last hours run few lanes,
        so several plans cost little more than one (Brest, 96 training scenarios: one
        controller try 128 to 138 s, four side by side 192 s)."""
        from verify.design.mission_file import compiled

        self.judge.cm = compiled(self.judge.cm, _sites(plans[0]), None)
        rows = self.training_rows() if rows is None else rows
        n = len(rows)
        tables = [t for p in plans for t in [p.table()] * n]
        controller = [c for p in plans for c in [p.controller] * n]
        res = self.judge.run(tables, np.tile(rows, len(plans)), controller)
        cost = self.judge.lane_cost(res)
        part = lambda a, k: a[k * n : (k + 1) * n]  # noqa: E731
        return [
            (part(cost, k), {name: part(a, k) for name, a in res.items()})
            for k in range(len(plans))
        ]

    def _score(self, cost) -> float:
        """Mean cost per scenario of the population the training scenarios stand for."""
        weights = self.judge.weights
        total = len(cost) if weights is None else float(weights[self.training_rows()].sum())
        return float(np.sum(cost)) / total

    def _say(self, phase: str, plan: Plan, cost, note: str = "", **record):
        """Log a round's progress line and keep it (and ``record``) for design.json."""
        left = max(0.0, self.deadline - time.monotonic())
        score = self._score(cost)
        self.rounds.append(
            {
                "phase": phase,
                "elapsed_s": round(time.monotonic() - self.started, 1),
                "score": round(score, 4),
                "evaluations": self.judge.evaluations,
                "sites": len(plan.points),
                "note": note,
                **record,
            }
        )
        self.log(
            f"design: {phase}: score {score:.3f} (mean cost per scenario), "
            f"{self.judge.evaluations} scenario runs, {len(plan.points)} sites, "
            f"{left / 60:.1f} min left{'; ' + note if note else ''}"
        )

    def time_left(self, runs: int | None = None) -> bool:
        """Whether a round as long as the last one would end by the deadline (a round
        cannot be stopped half-way: without this the search overran its budget by one);
        with ``runs``, a round of that many scenario runs at the last round's pace."""
        need = self.last_round_s
        if runs is not None and self.last_round_runs:
            need *= runs / self.last_round_runs
        return time.monotonic() + need < self.deadline

    def _timed(self, f, *args):
        t0, runs = time.monotonic(), self.judge.evaluations
        out = f(*args)
        self.last_round_s = time.monotonic() - t0
        self.last_round_runs = self.judge.evaluations - runs
        return out

    def _round_runs(self) -> int:
        """Scenario runs the next heading round may make: as many as the last one, or,
        before any, a batch of alternatives, two trials on the training scenarios and the
        held-out check (judged by no estimate, the first round of a 4-minute repair of an
        unseen coast started with 1.6 minutes left, made 896 runs and ended 1.2 late),
        each as long as the sample's runs are against the pilot's (`_first_pace`), and
        the sweep's check of the change, which can run every sweep run again, counted as
        that many runs of the last round (a 15-minute design of the Solent started its
        first heading round with 2.7 minutes left, reckoned at 896 runs of the pilot's
        pace, 140 s: its 896 runs took 300 s, the sweep's check 140 more, and the search
        ended 3.6 minutes late); all of it times `ROUND_SLACK`."""
        if self._heading_runs:
            runs = self._heading_runs
        else:
            runs = MAX_LANES + 2 * len(self.training_rows()) + len(self.holdout_rows())
            runs *= self._first_pace
            if self.sweep is not None and self.last_round_s > 0:
                runs += self.sweep.full_s * self.last_round_runs / self.last_round_s
        return int(math.ceil(ROUND_SLACK * runs))

    def run(self, plan: Plan) -> Plan:
        """The best plan evaluated (on every training scenario): a split is kept for the
        rounds after it even when it costs more at first, but the search never returns
        a plan worse than one it has seen."""
        stale = not self.tune_controller  # no cost of the plan as it now stands
        plan = self._point_boat_rounds(plan)
        if self.tune_controller:
            before = (dict(plan.controller), plan.margin_cap)
            plan, cost, res = self._controller_round(plan)
            if (plan.controller, plan.margin_cap) != before:
                moved = self._point_boat_rounds(plan)
                stale = not np.array_equal(moved.choice, plan.choice)
                plan = moved
        if self.sweep is not None and self.time_left(self.sweep.judge.n):
            now = time.monotonic()
            swept = self.sweep.run(plan, now + self.sweep_share * (self.deadline - now))
            self.rounds += self.sweep.rounds
            stale = stale or not np.array_equal(swept.choice, plan.choice)
            plan = swept
        # the pilot only serves the heading rounds: with no time left for its runs at the
        # last round's pace, it would only carry the search past its budget
        pilot = self.pilot and not self.focused and self.time_left(self.pilot)
        if stale and not pilot:
            if not self.time_left():  # no round would fit: the pace is not needed (a Kiel
                return plan  # design ran this past its deadline, 70 s after the sweep's)
            cost, res = self._timed(self.evaluate, plan)  # the pace of the rounds to come
            self._say("start", plan, cost)
        if pilot:
            # the rival runs beside the plan only where both fit in the time left
            rival = self._without_last_setting(plan) if self.time_left(2 * self.pilot) else None
            plan, _, res = self._timed(self.focus_on, plan, rival)
            cost, res = self.training_part(res)
        best = (cost, plan)
        tried: dict[int, set] = {}
        while self.time_left(self._round_runs()):
            plan, cost, res, changed = self._timed(self._heading_round, plan, cost, res, tried)
            self._heading_runs = self.last_round_runs or self._heading_runs
            if not changed and self.time_left():  # no heading left to try: split, or stop
                split = None
                if self.allow_split and len(plan.points) < self.max_sites:
                    split = self._split(plan, cost, res)
                if split is None:
                    break
                plan = split
                cost, res = self.evaluate(plan)
                tried.clear()
                self._say("split", plan, cost, "added a site where boats failed")
            if cost.sum() < best[0].sum() - MIN_GAIN:
                best = (cost, plan)
        if best[1] is not plan:
            self._say("end", best[1], best[0], "back to the best plan seen")
        return best[1]

    def _point_boat_rounds(self, plan: Plan) -> Plan:
        if self.point_boat is None:
            return plan
        now = time.monotonic()
        share = self.point_boat_share * (self.deadline - self.started)
        out = self.point_boat.run(plan, min(now + share, self.deadline))
        self.rounds += self.point_boat.rounds
        self.point_boat.rounds = []
        return out

    def focus_on(self, plan: Plan, rival: Plan | None = None):
        """Run ``plan`` on a pilot of ``pilot`` scenarios (the search's seed) and train
        from then on on a stratified sample of them (`evaluate.focused_rows`): all the
        failures while they fit, and successes that stand for the rest. On a nearly safe
        mission a plain sample holds a handful of failures (Brest, 96 scenarios: about
        12, two of them in the south-west winds that fail most), too few to tell one
        site's headings from another's. With a ``rival`` (the same plan under other
        controller settings, `_without_last_setting`), both run side by side and the one
        that costs less on the pilot goes on. Returns (the plan, its cost and results on
        the whole pilot; `training_part` gives the sample's) and logs the pilot's figures."""
        from verify.engine.campaign import sample_columns

        judge = self.judge
        judge.cols = sample_columns(judge.campaign, np.arange(self.pilot))
        judge.weights = None
        note = ""
        if rival is None:
            cost, res = self.evaluate(plan)
        else:
            (cost, res), (r_cost, r_res) = self.evaluate_side_by_side([plan, rival])
            setting = _setting(self._last_setting[1])
            n_lost = lambda r: int(np.isin(r["outcome"], HARD).sum())  # noqa: E731
            if r_cost.sum() < cost.sum() - MIN_GAIN:
                note = (
                    f"; without {setting}, kept by the controller round: pilot cost "
                    f"{r_cost.sum():.1f} against {cost.sum():.1f} ({n_lost(r_res)} lost "
                    f"against {n_lost(res)}), so it is undone"
                )
                plan, cost, res = rival, r_cost, r_res
            else:
                note = f"; {setting} confirmed ({cost.sum():.1f} against {r_cost.sum():.1f})"
        failed = res["outcome"] != "reached"
        lost = np.isin(res["outcome"], HARD)
        rng = np.random.default_rng([judge.campaign.seed, self.pilot])
        rows, weights = focused_rows(failed, self.focused_size, rng)
        rest = np.setdiff1d(np.arange(self.pilot), rows)
        held, held_w = focused_rows(failed[rest], self.holdout_size, rng)
        chosen = np.concatenate([rows, rest[held]])
        judge.focus(chosen, np.concatenate([weights, held_w]))
        end = np.asarray(res["end_time_s"], float)
        self._first_pace = max(1.0, float(end[chosen].mean() / max(end.mean(), 1e-9)))
        self._pilot_rows, self._n_train = rows, len(rows)
        self._say(
            "pilot",
            plan,
            cost,
            f"{int(failed.sum())} of {self.pilot} failed ({int(lost.sum())} lost); training "
            f"on {int(failed[rows].sum())} of them and {int((~failed[rows]).sum())} arrivals"
            + (
                f", {int(failed[rest[held]].sum())} and {int((~failed[rest[held]]).sum())} held out"
                if len(held)
                else ""
            )
            + note,
        )
        return plan, cost, res

    def _without_last_setting(self, plan: Plan) -> Plan | None:
        """``plan`` (its lists) under the controller round's settings before the last one
        it kept, or None when it kept fewer than two. That one lowered the cost of 96
        training scenarios least, and a collision rate of a few percent is a boat or two
        there, whose training horizon (`command.TRAINING_HORIZON_FACTOR`) often ends the
        beat before its boats reach the shore: a Solent design kept `keep_heading` 20 for
        a gain of 5.7 (no training boat lost) and collided in 5.1 % of its validation runs
        (20 of its 512 pilot runs)."""
        if self._last_setting is None:
            return None
        before, _ = self._last_setting
        rival = plan_copy(plan)
        rival.controller = dict(before.controller)
        rival.margin_cap, rival.geometry = before.margin_cap, before.geometry
        return rival

    @property
    def focused(self) -> bool:
        """Whether the search trains on a pilot's sample (`focus_on` has run)."""
        return self._n_train is not None

    def training_rows(self) -> np.ndarray:
        """The judge's rows of the training scenarios."""
        return np.arange(self.judge.n if self._n_train is None else self._n_train)

    def holdout_rows(self) -> np.ndarray:
        """The judge's rows of the held-out scenarios (none before `focus_on`)."""
        return np.arange(self.judge.n)[len(self.training_rows()) :]

    def _confirmed(self, plan: Plan, trial: Plan) -> tuple[bool, tuple]:
        """Whether ``trial`` (``plan`` with some sites' lists changed) also costs less
        than ``plan`` on the held-out scenarios, by more than MIN_GAIN, and the held-out
        (trial, cost, results) to keep (`_held`) if the trial is kept. Of the many
        changes a round tries, the one kept is the one that did best on the training
        boats, partly by luck (a changed heading moves a boat's whole run, and a boat
        that failed by its noise may then arrive by it): on Brest, 35 minutes of rounds
        took the training cost from 0.554 to 0.300 and the validation from 86.8 to 87.0 %
        arrival. The held-out boats had no say in the choice. The trial runs only on
        those that entered a changed site (the others cannot change)."""
        rows = self.holdout_rows()
        if self._held is None or self._held[0] is not plan:
            ((base, res),) = self.evaluate_side_by_side([plan], rows)
            self._held = (plan, base, res)
        _, base, res = self._held
        cost, out = through_changed(
            plan, trial, base, res, lambda who: self.evaluate_side_by_side([trial], rows[who])[0]
        )
        return bool(cost.sum() < base.sum() - MIN_GAIN), (trial, cost, out)

    def training_part(self, res):
        """(cost, results) on the training sample, from results on the whole pilot."""
        rows = self._pilot_rows
        res = {k: np.asarray(v)[rows] for k, v in res.items()}
        res["row"] = np.arange(len(rows))  # a lane's outcome does not depend on its batch
        return self.judge.lane_cost(res), res

    def failed_sites(self, plan: Plan, cost, res) -> np.ndarray:
        """[S] bool: sites that some failed scenario ended in (as the report attributes
        collisions and escapes; a timeout to where it ended)."""
        from verify.missions.mission import nearest_site

        end = nearest_site(plan.points, res["end_x_m"], res["end_y_m"])
        out = np.zeros(len(plan.points), bool)
        out[end[res["outcome"] != "reached"]] = True
        return out

    def _heading_round(self, plan: Plan, cost, res, tried):
        blame = site_blame(plan, cost, res)
        visited = res["time_in_site"] > 0
        jobs, lanes = [], 0
        for i in np.argsort(-blame, kind="stable"):
            if blame[i] <= 0 or lanes >= MAX_LANES:
                break
            who = np.nonzero(visited[:, i])[0]
            if len(who) == 0:  # blamed for boats that ended there without steering by it
                continue
            alts = [
                k
                for k in range(len(plan.options[i]))
                if k != plan.choice[i] and k not in tried.setdefault(int(i), set())
            ]
            for k in alts:
                if lanes + len(who) > MAX_LANES and jobs:
                    break
                jobs.append((int(i), k, who))
                lanes += len(who)
        if not jobs:
            return plan, cost, res, False
        tables, scen = [], []
        for i, k, who in jobs:
            choice = plan.choice.copy()
            choice[i] = k
            t = plan.table(choice)
            tables += [t] * len(who)
            scen.append(who)
        scen = np.concatenate(scen)
        out = self.judge.run(tables, scen, [plan.controller] * len(scen))
        new_cost = self.judge.lane_cost(out)
        best: dict[int, tuple[float, int]] = {}
        at = 0
        for i, k, who in jobs:
            delta = float(new_cost[at : at + len(who)].sum() - cost[who].sum())
            at += len(who)
            tried[i].add(k)
            if delta < -MIN_GAIN and delta < best.get(i, (0.0, -1))[0]:
                best[i] = (delta, k)
        if not best:
            self._say("headings", plan, cost, f"{len(jobs)} alternatives, none better")
            return plan, cost, res, True
        together = plan_copy(plan)
        for i, (_, k) in best.items():
            together.choice[i] = k
        trials = [together]
        if len(best) > 1:  # two changed sites seen by the same boats may undo each other
            single_i, (_, single_k) = min(best.items(), key=lambda kv: kv[1][0])
            trials.append(plan_copy(plan))
            trials[1].choice[single_i] = single_k
        outs = self.evaluate_side_by_side(trials)
        k = int(np.argmin([c.sum() for c, _ in outs]))  # a tie: together
        trial, (t_cost, t_res) = trials[k], outs[k]
        changed = [int(i) for i in np.nonzero(trial.choice != plan.choice)[0]]
        held = None
        if len(self.holdout_rows()):
            ok, held = self._confirmed(plan, trial)
            if not ok:
                self._say(
                    "headings",
                    plan,
                    cost,
                    f"changed {len(changed)} site(s) for the training scenarios, not "
                    "confirmed on the held-out ones: not kept",
                )
                return plan, cost, res, True
        counts = ""
        if self.sweep is not None:
            # a sweep not run yet runs in full first: with no time left for that, the
            # change cannot be checked, and is not kept (the budget is the user's)
            if not (self.sweep.has_base(plan) or self.time_left(self.sweep.judge.n)):
                ok, counts = False, "no time left to run the sweep"
            else:
                ok, counts = self.sweep.keeps(plan, trial)
            if not ok:
                self._say(
                    "headings",
                    plan,
                    cost,
                    f"changed {len(changed)} site(s) for the noisy scenarios, not kept on "
                    f"the deterministic sweep ({counts})",
                )
                return plan, cost, res, True
            counts = f" ({counts})"
        self._held = held or self._held
        for i in changed:  # sites seen by the same boats: their alternatives may help now
            seen = visited[:, i]
            for j in range(len(plan.points)):
                if np.any(seen & visited[:, j]):
                    tried.pop(j, None)
        self._say("headings", trial, t_cost, f"changed {len(changed)} site(s){counts}")
        return trial, t_cost, t_res, True

    def _controller_round(self, plan: Plan):
        """The settings of CONTROLLER_TRIES, each on top of the best so far (coordinate
        descent), on every training scenario, several side by side in one batch (see
        `evaluate_side_by_side`; the first batch also evaluates the plan as it came).
        Of a batch, the try that lowers the total cost most (by over MIN_GAIN) is kept;
        the others that lowered it are tried again, on top of it, in the next batch, and
        so, once, is every try not kept so far (a setting may help only beside another:
        on Kiel the sweep's early end cost more on the controller as it came, 8.41
        against 8.01, and less on top of the mainsheet minimum, the margins and the bearing
        away, 0.352 against 0.413); a try not kept on its second chance is dropped. A
        ``margin_cap`` try gives every site its own margin, the widest its headings allow
        (`layout.Margins`) up to the cap. Returns (plan, cost, results)."""
        per_batch = max(1, MAX_LANES // self.judge.n)
        queue = list(CONTROLLER_TRIES)
        best, out = plan, None
        waiting, retried = [], []  # tries not kept, awaiting / given their second chance
        until = self.started + self.controller_share * (self.deadline - self.started)
        while queue and (out is None or (self.time_left() and time.monotonic() < until)):
            batch = []
            while queue and len(batch) + (out is None) < per_batch:
                extra = queue.pop(0)
                if not self._moot(best, extra):
                    batch.append(extra)
            if not batch and out is not None:
                break
            trials = [self._with_setting(best, extra) for extra in batch]
            if out is None:
                start, *outs = self._timed(self.evaluate_side_by_side, [plan, *trials])
                self._say("start", plan, start[0])
                out = start
            else:
                outs = self._timed(self.evaluate_side_by_side, trials)
            totals = np.array([c.sum() for c, _ in outs])
            better = [
                k for k in np.argsort(totals, kind="stable") if totals[k] < out[0].sum() - MIN_GAIN
            ]
            waiting += [
                e
                for k, e in enumerate(batch)
                if k not in better and not any(e is r for r in retried)
            ]
            if better:
                kept_before = best is not plan
                self._last_setting = (best, batch[better[0]]) if kept_before else None
                best, out = trials[better[0]], outs[better[0]]
                retried += waiting
                queue = [batch[k] for k in better[1:]] + waiting + queue
                waiting = []
            kept = f"kept {_setting(batch[better[0]])}" if better else "none better"
            # each try's score, so that design.json says what lost and by how much
            tries = [
                {"setting": _setting(e), "score": round(self._score(c), 4)}
                for e, (c, _) in zip(batch, outs, strict=True)
            ]
            self._say(
                "controller", best, out[0], f"tried {len(batch)} side by side, {kept}", tries=tries
            )
        if best is plan:
            self._say("controller", plan, out[0], "kept the controller's settings")
            return plan, *out
        chosen = [_readable(best.controller)] if best.controller != plan.controller else []
        if best.margin_cap is not None:
            chosen.append(_setting({"margin_cap": best.margin_cap}))
        self._say("controller", best, out[0], "set " + "; ".join(chosen))
        return best, *out

    def _moot(self, plan: Plan, extra: dict) -> bool:
        """Whether one of CONTROLLER_TRIES would change nothing: the plan (or the input
        mission's controller) has it already, or it is a site margin for all where every
        site has its own."""
        if plan.margin_cap is not None and set(extra) == {"site_margin"}:
            return True
        mission = getattr(self.judge.cm, "mission", None)
        now = {} if mission is None else mission.controller._asdict()
        now = {**now, **plan.controller, "margin_cap": plan.margin_cap}
        return all(now.get(k) is not None and math.isclose(now[k], v) for k, v in extra.items())

    def _with_setting(self, plan: Plan, extra: dict) -> Plan:
        """A copy of ``plan`` with one of CONTROLLER_TRIES on top."""
        trial = plan_copy(plan)
        trial.controller = {**plan.controller, **extra}
        if "margin_cap" in extra:
            del trial.controller["margin_cap"]
            trial.margin_cap = extra["margin_cap"]
            trial.geometry = self.sailor.geometry(plan.points)
        return trial

    def _split(self, plan: Plan, cost, res):
        """A new site where the failures of the worst site whose alternatives are all
        tried ended (the median end point, if it is in clear water); None if none."""
        from verify.missions.mission import nearest_site

        blame = site_blame(plan, cost, res)
        end = nearest_site(plan.points, res["end_x_m"], res["end_y_m"])
        failed = res["outcome"] != "reached"
        m = self.sailor.cm.mission
        for i in np.argsort(-blame, kind="stable"):
            if blame[i] <= 0:
                return None
            mine = failed & (end == i)
            if mine.sum() < 2:
                continue
            p = np.array([np.median(res["end_x_m"][mine]), np.median(res["end_y_m"][mine])])
            # half-way to its own site: failures end at the shore, the new cell should
            # hold the water in front of it
            p = 0.5 * (p + plan.points[i])
            clear = float(self.sailor.clear.at(*p))
            if clear <= m.hull_margin_m + 2.0 * m.resolution_m:
                continue
            if np.min(np.hypot(*(plan.points - p).T)) < 3.0 * m.resolution_m:
                continue
            points = np.vstack([plan.points, p])
            new = self.sailor.options(points, [i, len(points) - 1])
            trial = plan_copy(plan)
            trial.points = points
            trial.options = list(plan.options) + [new[1]]
            # the old site's cell shrank: its lists are scored again (its choice kept first)
            mine_now = plan.options[i][int(plan.choice[i])]
            trial.options[i] = [mine_now] + [o for o in new[0] if o != mine_now]
            trial.choice = np.append(plan.choice, 0)
            trial.choice[i] = 0
            trial.why = list(plan.why) + [f"split from site {i + 1}: its boats failed here"]
            trial.fixed = np.append(plan.fixed, False)
            if trial.given_margins is not None:  # a margin was chosen for the old cell
                trial.given_margins = np.append(trial.given_margins, np.nan)
                trial.given_margins[i] = np.nan
            if trial.margin_cap is not None:  # the cells changed: so do their margins
                trial.geometry = self.sailor.geometry(points)
            if trial.guards is not None:  # and the water a boat holds each site in
                trial.guards = self.sailor.guard_book(points, trial.guards.buffer_m)
            return trial
        return None


def site_blame(plan: Plan, cost, res, by_time: bool = False) -> np.ndarray:
    """[S] the cost of the failed scenarios that visited each site, a lost boat's own
    cell (where it ended) counted twice; 0 for the sites the search must leave alone.
    ``by_time``: each failed scenario's cost shared among its sites by the time it spent
    in each (a beat that cycles between two cells for hours blames those two, not every
    cell it crossed on its way there)."""
    from verify.missions.mission import nearest_site

    failed = res["outcome"] != "reached"
    if by_time:
        t = np.asarray(res["time_in_site"], float)
        visited = t / np.maximum(t.sum(axis=1, keepdims=True), 1e-9)
    else:
        visited = (res["time_in_site"] > 0).astype(float)
    blame = (visited * failed[:, None]).T @ cost
    end = nearest_site(plan.points, res["end_x_m"], res["end_y_m"])
    hard = np.isin(res["outcome"], HARD)
    np.add.at(blame, end[hard], cost[hard])
    blame[plan.fixed] = 0.0
    return blame


def _readable(controller: dict) -> str:
    """Controller overrides in the mission file's units, for the progress line."""
    from verify.design.mission_file import controller_keys

    return ", ".join(f"{k} = {v:g}" for k, v in controller_keys(controller).items())


def _setting(extra: dict) -> str:
    """One of CONTROLLER_TRIES, for the progress line."""
    if "margin_cap" in extra:
        return f"own site margins up to {extra['margin_cap']:g} m"
    return _readable(extra)


def plan_copy(p: Plan) -> Plan:
    return Plan(
        p.points.copy(),
        list(p.options),
        p.choice.copy(),
        list(p.why),
        p.fixed.copy(),
        dict(p.controller),
        p.margin_cap,
        p.geometry,
        None if p.given_margins is None else p.given_margins.copy(),
        p.guards,
    )


def site_names(plan: Plan, given_names=None) -> list[str]:
    """Names: the input mission's where kept, else D1, D2, ... (designed)."""
    names = []
    for i in range(len(plan.points)):
        if given_names is not None and i < len(given_names):
            names.append(given_names[i])
        else:
            names.append(f"D{i + 1}")
    return names


def _sites(plan: Plan, names=None):
    from verify.design.guard import site_guard_keys
    from verify.design.mission_file import DesignedSite

    names = names or site_names(plan)
    margins = plan.margins()
    guards = plan.guard_lists() or [None] * len(plan.points)
    return [
        DesignedSite(
            names[i],
            tuple(plan.points[i]),
            plan.lists()[i],
            plan.why[i],
            None if margins is None or not np.isfinite(margins[i]) else float(margins[i]),
            *(None, None) if guards[i] is None else site_guard_keys(*map(tuple, guards[i])),
        )
        for i in range(len(plan.points))
    ]
