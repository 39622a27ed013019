"""Estimate a small collision probability by adaptive multilevel splitting.

Importance sampling steers a scenario's parameters only; on a mission whose collisions
are decided by a run's waves and sensor noise it gains little (docs/rare-events.md).
Splitting steers the noise as well: runs that came nearest the land are continued, from
the moment they came that near, with fresh noise, so the effort goes to the stretches of
the runs that matter.

The run, seen every second (SAVE_S: the end of each of its blocks of steps, see
`verify.engine.simulate`), is a Markov chain: the engine's state (boat, wind, sensors,
controller and the run's record) then and fresh noise decide the rest. Its score is the
hull margin minus the smallest clearance to land so far (m; it never decreases, and
reaches 0 exactly when the run collides). The generalized adaptive multilevel splitting
of Brehier, Gazeau, Goudenege, Lelievre and Rousset (2016), unbiased for any k, ties
included:

1. N runs from the campaign's distribution; each one's score is its highest.
2. The level Z is the k-th lowest score. If Z >= 0, stop. Otherwise all the K runs with a
   score <= Z are dropped (all N: the estimate is 0), and each is replaced by a copy of a
   run drawn among the N - K others, taken at the first second where that run's score
   exceeded Z and continued from there with fresh noise. The estimate's factor gains
   (1 - K / N).
3. At the end: P_hat = prod_j (1 - K_j / N) * (the share of the N runs that collided).

R such estimates run side by side (independent, with their own runs; their copies share
the engine's batches): the reported estimate is their mean, its interval Student's t on
their spread. A run's parameters (wind, waves, sensors, start) are drawn once and kept
by its copies. The cost is counted in boat-steps and reported in scenario equivalents
(boat-steps over the mean length of a plain run of the same campaign: the first runs).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

SHARE = 0.1  # k / N: the share of runs dropped at each level
REPLICATES = 8
SAVE_S = 1.0  # states are saved this often (s): a run is continued from the moment it came
# nearer than a level, not from the end of a campaign's block, often past its closest point
SAVE_BLOCKS = 30  # saving blocks per engine call: a lane whose run ends waits for a refill
MAX_LEVELS = 5000  # a guard: (1 - SHARE)^5000 is far below any probability asked about


@dataclass
class Run:
    """A run, as splitting sees it: the blocks where its score rose (``scores``,
    increasing, and the ``handles`` of the engine states saved there; the first: where
    the run started) and its score at the end (the last of ``scores``)."""

    scores: np.ndarray
    handles: np.ndarray

    @property
    def score(self) -> float:
        return float(self.scores[-1])

    def after(self, level: float) -> Run:
        """The path from the first saved state whose score exceeds ``level`` on."""
        i = int(np.searchsorted(self.scores, level, side="right"))
        return Run(self.scores[i:], self.handles[i:])


@dataclass
class Replicate:
    """One splitting estimate in progress."""

    paths: list[Run]
    factor: float = 1.0
    levels: list[float] = field(default_factory=list)
    done: bool = False

    def estimate(self, event: float) -> float:
        return self.factor * float(np.mean([p.score >= event for p in self.paths]))


def split(system, n: int, replicates: int, rng, event: float = 0.0, share=SHARE, log=None):
    """``replicates`` independent splitting estimates of P(score >= ``event``), each
    with ``n`` runs; ``system`` makes them: ``start(m)`` -> m handles of fresh start
    states, ``continued(handles)`` -> for each, a `Run` continued from that state with
    fresh noise (its first entry the state itself). Returns the `Replicate` list."""
    k = max(1, int(math.ceil(share * n)))
    first = system.continued(system.start(n * replicates))
    reps = [Replicate(first[r * n : (r + 1) * n]) for r in range(replicates)]
    for _ in range(MAX_LEVELS):
        asks = []  # (replicate, index of the dropped run, handle of the state to continue)
        for r, rep in enumerate(reps):
            if rep.done:
                continue
            scores = np.array([p.score for p in rep.paths])
            level = float(np.sort(scores)[k - 1])
            if level >= event:
                rep.done = True
                continue
            drop = np.nonzero(scores <= level)[0]
            keep = np.nonzero(scores > level)[0]
            rep.levels.append(level)
            rep.factor *= 1.0 - len(drop) / n
            if len(keep) == 0:
                rep.done = True
                continue
            for i in drop:
                parent = rep.paths[int(rng.choice(keep))].after(level)
                asks.append((r, int(i), int(parent.handles[0])))
        if not asks:
            break
        news = system.continued(np.array([h for _, _, h in asks]))
        for (r, i, _), new in zip(asks, news, strict=True):
            reps[r].paths[i] = new  # begins at the state it was copied from
        for rep in reps:  # saved states at or below a level are never continued again
            if rep.levels:
                rep.paths = [p.after(rep.levels[-1]) for p in rep.paths]
        moved = system.keep(np.concatenate([p.handles for rep in reps for p in rep.paths]))
        if moved is not None:  # the system renumbered its saved states
            for rep in reps:
                rep.paths = [Run(p.scores, moved[p.handles]) for p in rep.paths]
        if log is not None:
            live = [rep for rep in reps if not rep.done]
            if live:
                log(
                    f"estimate: splitting, level {max(x.levels[-1] for x in live):.1f} m, "
                    f"{len(live)} of {len(reps)} estimates running, "
                    f"{system.scenario_equivalents():.0f} scenarios' worth simulated"
                )
    return reps


def summary(reps, event: float, confidence: float) -> dict:
    """The mean of the replicates' estimates, its standard error and Student's t
    interval (lower end at least 0; no upper end when every estimate is 0)."""
    from scipy.stats import t as student

    p = np.array([rep.estimate(event) for rep in reps])
    mean = float(p.mean())
    se = float(p.std(ddof=1) / math.sqrt(len(p))) if len(p) > 1 else math.inf
    h = float(student.ppf(0.5 + confidence / 2, len(p) - 1)) * se if len(p) > 1 else math.inf
    return {
        "estimate": mean,
        "standard_error": se,
        "relative_error": se / mean if mean > 0 else math.inf,
        "lower": max(0.0, mean - h),
        # no estimate reached a collision: they say nothing of how rare it is
        "upper": mean + h if mean > 0 else math.inf,
        "replicates": [float(x) for x in p],
        "levels_per_replicate": [len(rep.levels) for rep in reps],
        "failures_sampled": int(sum(sum(q.score >= event for q in rep.paths) for rep in reps)),
    }


class EngineRuns:
    """The engine as splitting's system: states saved in a host store (one row of bytes
    per state), continued side by side in a batch of ``lanes`` lanes that is refilled as
    runs end, each lane at its own block of time."""

    def __init__(self, campaign, lanes: int, first_id: int, rng):
        import jax

        from verify.engine import simulate as E
        from verify.engine.ideal import Polar, water_route
        from verify.engine.runner import _shardings
        from verify.missions.mission import compile_mission
        from verify.rare.space import Space

        self.campaign = campaign
        self.cm = compile_mission(campaign.mission)
        self.space = Space.of(campaign)
        self.rng = rng
        self.next_id = first_id
        self.devices = jax.devices()
        self.lanes = E.lanes(lanes, len(self.devices))
        self.ctx = E.make_context(self.cm, campaign.dt_s, campaign.horizon_steps)
        self.ideal = (water_route(self.cm), Polar(self.cm.mission))
        self.shard, replicate = _shardings(self.devices)
        self.ctx_d = jax.device_put(self.ctx, replicate)
        # the runs' own blocks: the noise is independent from step to step, so any block
        # length gives runs of the same law (not the campaign's runs of the same ids)
        self.block_steps = max(1, round(SAVE_S / campaign.dt_s))
        self.segment = E.make_saving_segment(self.block_steps, SAVE_BLOCKS, least_clearance)
        self.score = jax.jit(least_clearance)
        self.steps = 0  # boat-steps simulated
        self.plain_steps: list[int] = []  # lengths of the first runs (plain ones)
        self.store = _Store()
        self.params = None  # the parameters of every run started, numpy, a row each

    def scenario_equivalents(self) -> float:
        mean = np.mean(self.plain_steps) if self.plain_steps else 1.0
        return self.steps / max(float(mean), 1.0)

    def _fresh_ids(self, n: int) -> np.ndarray:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids

    def start(self, m: int) -> np.ndarray:
        """m runs drawn from the campaign's distribution (uniform on its cube), at their
        start."""
        import jax

        from verify.engine import simulate as E
        from verify.engine.runner import horizons

        ids = self._fresh_ids(m)
        cols = self.space.columns(self.rng.random((m, self.space.size)), ids)
        _, params, start, padding, cols = E.prepare_batch(self.campaign, self.cm, ids, m, cols=cols)
        _, horizon = horizons(self.campaign, self.cm, self.ideal, cols, m)
        carry = jax.tree.map(np.asarray, E.init_carry(start, params, self.ctx, padding, horizon))
        self.params = jax.tree.map(np.asarray, params)
        return self.store.save(carry, np.arange(m), np.zeros(m, np.int64))

    def keep(self, handles):
        return self.store.keep(handles)

    def continued(self, handles) -> list[Run]:
        """Each saved state continued to its run's end, with fresh noise: a batch of
        lanes, refilled every few blocks as runs end."""
        import jax

        from verify.engine import simulate as E
        from verify.engine.campaign import scenario_keys

        plain = not self.plain_steps  # the first runs: their lengths are the unit of cost
        handles = np.asarray(handles, np.int64)
        if len(handles) == 0:
            return []
        steps = self.block_steps
        n_lanes = E.lanes(
            min(self.lanes, 64 * 2 ** math.ceil(math.log2(len(handles) / 64 + 1e-9))),
            len(self.devices),
        )
        pending = list(range(len(handles)))[::-1]
        found: list[list] = [[] for _ in handles]  # (score, handle) where each one rose
        job = np.full(n_lanes, -1)  # the request each lane works on (-1: idle)
        carry = self.store.load(np.repeat(handles[:1], n_lanes))
        carry = carry._replace(
            rec=carry.rec._replace(outcome=np.full(n_lanes, E.PADDING, np.int32))
        )
        ids = np.zeros(n_lanes, np.int64)
        block = np.zeros(n_lanes, np.int64)
        origin = np.zeros(n_lanes, np.int64)
        best = np.zeros(n_lanes)
        while pending or (job >= 0).any():
            idle = np.nonzero(job < 0)[0][: len(pending)]
            if len(idle):  # refill idle lanes with the next states
                jobs = np.array([pending.pop() for _ in idle])
                h = handles[jobs]
                put = self.store.load(h)
                carry = E._scatter(carry, idle, put)
                job[idle], block[idle] = jobs, self.store.block[h]
                origin[idle], ids[idle] = self.store.origin[h], self._fresh_ids(len(idle))
                best[idle] = np.asarray(self.score(put, self.ctx))
                for j, hh, s in zip(jobs, h, best[idle], strict=True):
                    found[j].append((float(s), int(hh)))
                job[idle[put.rec.outcome != E.RUNNING]] = -1  # saved at its run's end
                if (job < 0).all():
                    continue
            live = job >= 0
            out, score = self.segment(
                jax.device_put(carry, self.shard),
                jax.device_put(scenario_keys(self.campaign.seed, ids), self.shard),
                jax.device_put(jax.tree.map(lambda a: a[origin], self.params), self.shard),
                self.ctx_d,
                jax.device_put(block.astype(np.int32), self.shard),
            )
            out = jax.tree.map(np.asarray, out)  # [blocks, lanes, ...]
            score = np.asarray(score, float)
            before = np.maximum.accumulate(np.vstack([best[None], score[:-1]]), axis=0)
            rose_b, rose_l = np.nonzero(live[None] & (score > before))
            if len(rose_b):
                part = jax.tree.map(lambda a, b=rose_b, ln=rose_l: a[b, ln], out)
                saved = self.store.save(part, origin[rose_l], block[rose_l] + rose_b + 1)
                for ln, s, hh in zip(rose_l, score[rose_b, rose_l], saved, strict=True):
                    found[job[ln]].append((float(s), int(hh)))
            best = np.maximum(best, score.max(axis=0))
            carry = jax.tree.map(lambda a: a[-1], out)
            running = carry.rec.outcome == E.RUNNING
            span = SAVE_BLOCKS * steps
            done = np.where(running, span, carry.rec.end_step - block * steps)
            self.steps += int(done[live].sum())
            block += SAVE_BLOCKS
            for ln in np.nonzero(live & ~running)[0]:
                if plain:
                    self.plain_steps.append(int(carry.rec.end_step[ln]))
                job[ln] = -1
        return [Run(np.array([s for s, _ in f]), np.array([h for _, h in f])) for f in found]


def least_clearance(carry, ctx):
    """The importance function (m): the hull margin minus the least clearance so far (>= 0
    exactly after a collision). Tried instead, on the 1e-3 mission: minus the geometric
    mean of the clearance now and the least along the boat's course 10 s (or 5 to 30 s)
    ahead, which favours boats heading for land: no better (docs/rare-events.md)."""
    return ctx.checks.hull_margin - carry.rec.min_clearance


class _Store:
    """Engine states saved on the host, one row of bytes each (exact: every leaf's own
    bytes), with the block it was saved at and the row of parameters of its run."""

    def __init__(self):
        self.rows = np.zeros((0, 0), np.uint8)
        self.count = 0
        self.block = np.zeros(0, np.int64)
        self.origin = np.zeros(0, np.int64)
        self.layout = None

    def save(self, carry, origin, block) -> np.ndarray:
        import jax

        leaves, treedef = jax.tree.flatten(carry)
        n = len(origin)
        if self.layout is None:
            self.layout = (treedef, [(a.shape[1:], a.dtype) for a in leaves])
        packed = np.concatenate(
            [np.ascontiguousarray(a).reshape(n, -1).view(np.uint8) for a in leaves], axis=1
        )
        if self.count + n > len(self.rows):  # grow by doubling
            cap = max(2 * len(self.rows), self.count + n, 1024)
            rows = np.zeros((cap, packed.shape[1]), np.uint8)
            if self.count:
                rows[: self.count] = self.rows[: self.count]
            self.rows = rows
            self.block = np.resize(self.block, cap)
            self.origin = np.resize(self.origin, cap)
        at = np.arange(self.count, self.count + n)
        self.rows[at], self.block[at], self.origin[at] = packed, block, origin
        self.count += n
        return at

    def load(self, handles):
        import jax

        packed = self.rows[handles]
        treedef, shapes = self.layout
        leaves, at = [], 0
        for shape, dtype in shapes:
            size = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
            part = np.ascontiguousarray(packed[:, at : at + size]).view(dtype)
            leaves.append(part.reshape((len(handles), *shape)))
            at += size
        return jax.tree.unflatten(treedef, leaves)

    def keep(self, handles):
        """Drop the states not in ``handles`` once they are most of the store: the new
        number of every old one (-1: dropped), or None when nothing moved."""
        used = np.unique(handles)
        if self.count < 4096 or len(used) > self.count // 2:
            return None
        moved = np.full(self.count, -1, np.int64)
        moved[used] = np.arange(len(used))
        self.rows[: len(used)] = self.rows[used]
        self.block[: len(used)] = self.block[used]
        self.origin[: len(used)] = self.origin[used]
        self.count = len(used)
        return moved


def estimate(campaign, out, budget: int, seed: int = 0, confidence=0.95, log=print) -> dict:
    """Splitting estimate of the campaign's collision probability from ``budget`` first
    runs (REPLICATES estimates of budget / REPLICATES runs each); writes estimate.json
    and estimate.md into ``out`` (beside a results folder's plain figure)."""
    from verify.errors import COMMAND_LINE, InputError
    from verify.rare.estimate import ID_BASE, write

    if budget < 8 * REPLICATES:
        raise InputError(COMMAND_LINE, "--budget", f"must be >= {8 * REPLICATES}, got {budget}")
    t0 = time.perf_counter()
    n = budget // REPLICATES
    rng = np.random.default_rng(seed)
    runs = EngineRuns(campaign, 1024, ID_BASE + 700_000_000 + seed * 10_000_000, rng)
    reps = split(runs, n, REPLICATES, rng, log=log)
    s = summary(reps, 0.0, confidence)
    p, rel, cost = s["estimate"], s["relative_error"], runs.scenario_equivalents()
    result = {
        "campaign": str(campaign.path),
        "title": "Splitting estimate",
        "method": (
            f"adaptive multilevel splitting on the clearance to land, {REPLICATES} "
            f"independent estimates of {n} runs, {100 * SHARE:g} % dropped per level"
        ),
        "property": "collision",
        "budget": budget,
        "seed": seed,
        "confidence": confidence,
        **s,
        "simulated": int(round(cost)),
        "boat_steps": runs.steps,
        "plain_run_steps": float(np.mean(runs.plain_steps)),
        "saved_states": runs.store.count,
        "plain_mc_for_same_relative_error": (
            math.ceil((1 - p) / (p * rel**2)) if p > 0 and 0 < rel < math.inf else None
        ),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    write(out, result, campaign.sha256)
    return result
