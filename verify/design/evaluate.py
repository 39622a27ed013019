"""The engine as the judge of candidate missions: many candidates in one batch.

A candidate is a heading table for the design's fixed reference points (and, where
asked, controller settings). Each lane of a batch is one (candidate, scenario) pair with
its own lookup table (`verify.engine.simulate.init_carry`); lanes of the same scenario
draw the same noise (its id's streams), so candidates are compared on common random
numbers and a difference between two candidates is the candidates', not the dice's.

A scenario that never enters a site's cell behaves the same whatever that site's
headings are (the controller reads only the current site's row of the table): so a
candidate that changes only some sites needs running only on the scenarios that visited
them, and its score elsewhere is the base's: the search's heading rounds use that.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from model.angles import bearing_to_math

# score of one scenario: 1 for a boat that does not arrive, HARD_COST for one that is lost,
# plus a small term for the time taken over the ideal time
HARD = ("collision", "escaped", "numerical")  # the boat is lost, not only late
# A collision weighs 20 missed arrivals. The gate's own ratio, 1 + (1 - min_success) /
# max_collision (6 with the default gate), was tried (2026-12-18) and gained nothing
# measured on Brest or the lake (docs/design.md), so the conservative weight stays.
HARD_COST = 20.0
TIME_WEIGHT = 0.02  # per ideal time taken


def heading_table(lists, width: int | None = None):
    """([S, H] headings in radians, padded; [S] counts) from per-site compass lists."""
    width = width or max(len(h) for h in lists)
    out = np.zeros((len(lists), width))
    for i, h in enumerate(lists):
        out[i, : len(h)] = [bearing_to_math(b) for b in h]
    return out, np.array([len(h) for h in lists], np.int32)


@dataclass
class Judge:
    """Runs lanes of (heading table, controller overrides, scenario) through the engine.

    ``cols`` are the training scenarios (sampled from the campaign with the search's own
    seed); every batch is padded to a multiple of ``lane_block`` lanes so that batches
    of one size reuse the compiled program.
    """

    cm: object  # CompiledMission with the design's reference points
    campaign: object
    cols: dict
    lane_block: int = 64
    # [n] what each training scenario stands for (scenarios of the population it was drawn
    # from, `Judge.focus`); None: one each
    weights: np.ndarray | None = None
    # runs a batch elsewhere (`verify.engine.cluster.JudgeOnCluster`): None, this process
    executor: object = None
    evaluations: int = 0  # candidate-scenario runs so far
    engine_s: float = 0.0
    _contexts: dict = field(default_factory=dict)

    def __post_init__(self):
        from verify.engine.ideal import Polar, water_route

        self.ideal = (water_route(self.cm), Polar(self.cm.mission))

    @property
    def n(self) -> int:
        return len(self.cols["scenario_id"])

    def focus(self, rows, weights) -> None:
        """Train from now on on rows ``rows`` of the current scenarios, each standing for
        ``weights`` of them (a stratified sample: `focused_rows`)."""
        self.cols = {k: np.asarray(v)[rows] for k, v in self.cols.items()}
        self.weights = np.asarray(weights, float)

    def run(self, tables, scenarios, controller=None):
        """Outcomes of lanes: ``tables`` is a list of (headings [S, H] rad, counts [S]
        [, margins [S] m or None [, shore guards: (direction, distance) [S, H] or None]]),
        ``scenarios`` the row of ``cols`` of each lane, ``controller`` an optional list
        of {param: value} per lane. Returns a dict of per-lane arrays (outcome names,
        end_time_s, ideal_time_s, time_in_site [lanes, S]). With an ``executor``, the
        lanes are split among its workers; a lane's result does not depend on the batch
        it runs in (its noise is its scenario's), so the outcome is the same."""
        if self.executor is not None:
            return self.executor(self, tables, scenarios, controller)
        return self.run_here(tables, scenarios, controller)

    def run_here(self, tables, scenarios, controller=None):
        """`run` in this process."""
        import jax

        from model.controller import make_lookup
        from verify.engine import simulate as E
        from verify.engine.runner import _shardings, horizons

        n = len(scenarios)
        devices = jax.devices()
        block = self.lane_block * len(devices)
        lanes = int(math.ceil(n / block) * block)
        rows = np.concatenate([scenarios, np.repeat(scenarios[-1:], lanes - n)])
        cols = {k: np.asarray(v)[rows] for k, v in self.cols.items()}
        ids = cols["scenario_id"]
        keys, params, start, padding, _ = E.prepare_batch(
            self.campaign, self.cm, ids, lanes, cols=cols
        )
        padding = np.arange(lanes) >= n
        width = max(t[0].shape[1] for t in tables)
        heads = np.zeros((lanes, len(self.cm.points), width))
        counts = np.zeros((lanes, len(self.cm.points)), np.int32)
        margins = np.full((lanes, len(self.cm.points)), np.nan)  # NaN: the controller's
        guard = np.zeros((2, *heads.shape))  # direction (rad), distance (m)
        guard[1] = np.inf  # none
        for k in range(lanes):
            h, c, *rest = tables[min(k, n - 1)]
            own, shore = (rest + [None, None])[:2]
            heads[k, :, : h.shape[1]], counts[k] = h, c
            if own is not None:
                margins[k] = own
            if shore is not None:
                guard[:, k, :, : h.shape[1]] = shore
        points = np.broadcast_to(self.cm.points, (lanes, *self.cm.points.shape))
        mg = margins if np.isfinite(margins).any() else None
        gd = tuple(guard) if np.isfinite(guard[1]).any() else None
        params = params._replace(lookup=make_lookup(points, heads, counts, margins=mg, guard=gd))
        if controller is not None:
            cp, over = params.controller, {}
            for name in sorted({k for c in controller for k in c}):
                arr = np.array(getattr(cp, name))
                for k, c in enumerate(controller):
                    if name in c:
                        arr[k] = c[name]
                over[name] = arr
            params = params._replace(controller=cp._replace(**over))
        ideal_s, horizon = horizons(self.campaign, self.cm, self.ideal, cols, lanes)
        key = (lanes, len(self.cm.points), width, mg is None)  # a table's shape compiled
        if key not in self._contexts:
            ctx = E.make_context(self.cm, self.campaign.dt_s, self.campaign.horizon_steps)
            self._contexts[key] = ctx
        # the lanes' tables give the headings; the context's gives shapes and the grid of
        # the site lookup's candidates, which must be this plan's (the same S may be other
        # points)
        ctx = self._contexts[key]._replace(
            lookup=make_lookup(self.cm.points, heads[0], counts[0], grid=self.cm.site_grid)
        )
        carry = E.init_carry(start, params, ctx, padding, horizon)
        shard, replicate = _shardings(devices)
        carry, keys, params = (jax.device_put(x, shard) for x in (carry, keys, params))
        ctx = jax.device_put(ctx, replicate)
        steps = self.campaign.block_steps
        segment = E.make_segment(steps)
        compiled, _ = E.compiled(segment, carry, keys, params, ctx, 0)
        t0 = time.perf_counter()
        carry, _ = E.run_to_end(
            compiled,
            carry,
            keys,
            params,
            ctx,
            int(horizon[:n].max()),
            steps,
            n,
            compact=segment,
        )
        self.engine_s += time.perf_counter() - t0
        self.evaluations += n
        rec = jax.tree.map(lambda a: np.asarray(a)[:n], carry.rec)
        boat = jax.tree.map(lambda a: np.asarray(a)[:n], carry.sim.boat)
        return {
            "end_x_m": boat.x,
            "end_y_m": boat.y,
            "outcome": np.array([E.OUTCOMES.get(int(o), "timeout") for o in rec.outcome]),
            "end_time_s": rec.end_step * self.campaign.dt_s,
            "ideal_time_s": ideal_s[:n],
            "time_in_site": rec.time_in_site,
            "min_clearance_m": rec.min_clearance,
            "row": np.asarray(scenarios)[:n],
        }

    def lane_cost(self, res) -> np.ndarray:
        """Cost of each lane: 0 arrived, 1 not arrived, HARD_COST lost, plus TIME_WEIGHT
        per ideal time an arrival took; times the weight of the lane's scenario."""
        out = np.asarray(res["outcome"])
        base = np.where(np.isin(out, HARD), HARD_COST, (out != "reached").astype(float))
        ideal = np.where(np.isfinite(res["ideal_time_s"]), res["ideal_time_s"], np.inf)
        late = np.where(res["outcome"] == "reached", res["end_time_s"] / ideal, 0.0)
        cost = base + TIME_WEIGHT * np.nan_to_num(late)
        return cost if self.weights is None else cost * self.weights[res["row"]]


def through_changed(plan, trial, cost, res, run):
    """(cost, results) of ``trial`` (``plan`` with some sites' lists changed: another
    choice, or another list at a choice) on the runs of ``plan``'s ``cost`` and ``res``:
    only the runs that entered a changed site run again (``run(who)``: their cost and
    results), since a boat that never entered a cell behaves the same whatever that
    cell's headings are; the others keep ``plan``'s."""
    pairs = zip(plan.lists(), trial.lists(), strict=True)
    changed = [i for i, (a, b) in enumerate(pairs) if a != b]
    who = np.nonzero(np.any(res["time_in_site"][:, changed] > 0, axis=1))[0]
    cost, out = cost.copy(), {k: np.array(v) for k, v in res.items()}
    if len(who):
        cost[who], part = run(who)
        for k, v in part.items():
            if k != "row":  # the same runs
                out[k][who] = v
    return cost, out


def focused_rows(failed, size: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """A stratified sample of a pilot run: (rows, weights). ``failed`` [P] bool says which
    pilot scenarios failed; the sample has at most ``size`` rows: every failure while they
    fit in two thirds of it (else that many, drawn at random), and successes for the rest;
    each row stands for its stratum's size over the rows drawn from it, so a weighted sum
    over the sample estimates the sum over the pilot without bias, whatever plan is judged.
    The failures are what a search can learn from; the successes guard against a change
    that breaks them."""
    failed = np.asarray(failed, bool)
    bad, good = np.nonzero(failed)[0], np.nonzero(~failed)[0]
    n_bad = min(len(bad), max(size - len(good), (2 * size) // 3))
    n_good = min(len(good), size - n_bad)
    rows, weights = [np.zeros(0, int)], [np.zeros(0)]
    for stratum, k in ((bad, n_bad), (good, n_good)):
        if k:
            rows.append(np.sort(rng.choice(stratum, k, replace=False)))
            weights.append(np.full(k, len(stratum) / k))
    return np.concatenate(rows), np.concatenate(weights)
