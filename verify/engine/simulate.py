"""The Monte Carlo engine: jit(vmap(scan(step))) over a chunk of scenarios, with checks.

A chunk is a fixed-shape batch of scenarios (padded with inert ones), so every chunk of
a campaign runs the same compiled program. Time advances in blocks of ``block_steps``
steps: each block draws its noise from the scenarios' named streams with
``fold_in(stream, block index)`` (so the noise of a scenario depends only on its id and
the step, not on the chunk), scans the step over the block, and yields one track sample.
A segment is a scan over several blocks; the host loop runs segments until every
scenario has ended, so a chunk stops early.

Checks after every step, from the compiled mission (first match wins, most severe
first): numerical (a non-finite state), collision (signed distance to land at or below
the hull margin; exact near the shore, see `verify.missions.shore`), escaped (outside
the operating area), reached (within the arrival radius); at the horizon, what is still
sailing is a timeout. A scenario that ended freezes: its state and record no longer change.
"""

from __future__ import annotations

import functools
import math
import time
from collections import OrderedDict
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from model.angles import wrap_pi
from model.controller import Lookup, make_lookup
from model.line_following import Route
from model.sensors import SensorNoise, VaneNoise
from model.step import SimParams, SimState, StepNoise, cast_floats, sim_init, step, uses_vane
from verify.missions.raster import Raster, stack
from verify.missions.shore import clearance as shore_clearance
from verify.missions.shore import with_index

RUNNING, REACHED, COLLISION, ESCAPED, NUMERICAL, TIMEOUT, PADDING = range(7)
OUTCOMES = {
    REACHED: "reached",
    COLLISION: "collision",
    ESCAPED: "escaped",
    NUMERICAL: "numerical",
    TIMEOUT: "timeout",
}
IRONS_SPEED = 0.05  # speed through the water below which a boat has no way on (m/s)
LANE_MULTIPLE = 64  # chunks are padded to this (per device): every lane takes the same code path
BLOCKS_PER_SEGMENT = 30


class Checks(NamedTuple):
    """What the checks need from the compiled mission (shared by all scenarios)."""

    sdf: Raster  # channels: signed distance to land (> 0 in water), to the area (> 0
    # inside), and each cell's row of shore_table (-1: far from every boundary)
    shore_table: jnp.ndarray  # [rows, K, 5] boundary segments near each cell (m)
    target_x: jnp.ndarray
    target_y: jnp.ndarray
    target_radius: jnp.ndarray
    hull_margin: jnp.ndarray
    no_go: jnp.ndarray  # the boat's no-go half-angle (rad), from its polar: for "in irons"


class Record(NamedTuple):
    """Per-scenario summary, accumulated while the scenario runs."""

    outcome: jnp.ndarray  # int32, RUNNING until it ends
    end_step: jnp.ndarray  # int32, step at which it ended
    min_clearance: jnp.ndarray  # smallest signed distance to land seen (m)
    min_x: jnp.ndarray  # where it was seen (m)
    min_y: jnp.ndarray
    site_changes: jnp.ndarray  # int32, changes of site after the first fix
    heading_switches: jnp.ndarray  # int32, failed course checks
    sail_sweeps: jnp.ndarray  # int32, restarts of the sail search
    distance: jnp.ndarray  # distance sailed over ground (m)
    time_in_site: jnp.ndarray  # [S] seconds spent in each site
    # what the failure causes are read from (see `verify.engine.causes`)
    irons_run: jnp.ndarray  # current stretch in irons: no way on, heading in the no-go zone (s)
    irons_max: jnp.ndarray  # longest such stretch (s)
    pinned_run: jnp.ndarray  # current stretch pinned: rudder at its limit, > 45 deg off (s)
    pinned_max: jnp.ndarray  # longest such stretch (s)
    prev_site: jnp.ndarray  # int32, the site before the current one (-1: none)
    site_returns: jnp.ndarray  # int32, site changes back to the site before (A -> B -> A)
    min_target: jnp.ndarray  # closest approach to the target's centre (m)
    horizon: jnp.ndarray  # int32, the scenario's horizon (steps): a timeout there


class Carry(NamedTuple):
    sim: SimState
    rec: Record


class TrackSample(NamedTuple):
    """The state at the end of a block, for scenarios that were running at its start."""

    alive: jnp.ndarray  # bool
    x: jnp.ndarray
    y: jnp.ndarray
    theta: jnp.ndarray
    v: jnp.ndarray
    site: jnp.ndarray
    heading_idx: jnp.ndarray


class Context(NamedTuple):
    """Everything shared by the scenarios of a run: the controller's table (the Voronoi
    controller's `Lookup` or the line follower's `Route`), checks, dt, horizon."""

    lookup: Lookup | Route
    checks: Checks
    dt: jnp.ndarray
    horizon_steps: jnp.ndarray


def make_context(cm, dt: float, horizon_steps: int, dtype=jnp.float32) -> Context:
    from model.polar import no_go_angle

    m = cm.mission
    cp = m.controller
    no_go = no_go_angle(1.0, m.boat, cp.rudder_max, cp.sheet_min, cp.sheet_max)
    as_f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    both = with_index(stack(cm.land_sdf, cm.area_sdf), cm.shore)
    sdf = Raster(jnp.asarray(both.values, dtype), as_f(both.x0), as_f(both.y0), as_f(both.res))
    if m.kind == "line_following":
        table = Route(as_f(cm.waypoints), as_f(cm.points))
    else:
        table = make_lookup(
            cm.points, cm.headings, cm.counts, dtype, cm.site_grid, cm.margins, cm.guards
        )
    return Context(
        lookup=table,
        checks=Checks(
            sdf,
            jnp.asarray(cm.shore.table, dtype),
            as_f(m.target[0]),
            as_f(m.target[1]),
            as_f(m.target_radius_m),
            as_f(m.hull_margin_m),
            as_f(no_go),
        ),
        dt=as_f(dt),
        horizon_steps=jnp.asarray(horizon_steps, jnp.int32),
    )


def _check(boat, checks: Checks):
    """Outcome code after a step (RUNNING if none) and the clearance to land (m)."""
    clearance, inside = shore_clearance(checks.sdf, checks.shore_table, boat.x, boat.y)
    finite = jnp.all(jnp.isfinite(jnp.stack(list(boat))), axis=0)
    reached = jnp.hypot(boat.x - checks.target_x, boat.y - checks.target_y) <= checks.target_radius
    outcome = jnp.where(
        ~finite,
        NUMERICAL,
        jnp.where(
            clearance <= checks.hull_margin,
            COLLISION,
            jnp.where(inside < 0.0, ESCAPED, jnp.where(reached, REACHED, RUNNING)),
        ),
    )
    return outcome.astype(jnp.int32), clearance


def init_carry(start, params: SimParams, ctx: Context, padding, horizon_steps=None) -> Carry:
    """Initial state of a batch; ``padding`` marks inert lanes. ``horizon_steps`` gives
    each scenario its own horizon (steps, at most the context's); by default the
    context's. ``params.lookup``, when given, is a per-scenario table ([n, S, ...], the
    same S as the context's): candidate missions side by side in one batch."""
    sim = sim_init(start, params.controller)
    outcome, clearance = jax.vmap(_check, in_axes=(0, None))(start, ctx.checks)
    # a start that already fails (e.g. jittered onto the shore) ends at step 0
    outcome = jnp.where(padding, PADDING, outcome)
    n = start.x.shape[0]
    izero = jnp.zeros(n, jnp.int32)
    rec = Record(
        outcome=outcome,
        end_step=izero,
        min_clearance=clearance,
        min_x=start.x,
        min_y=start.y,
        site_changes=izero,
        heading_switches=izero,
        sail_sweeps=izero,
        distance=jnp.zeros_like(start.x),
        time_in_site=jnp.zeros((n, ctx.lookup.points.shape[0]), start.x.dtype),
        irons_run=jnp.zeros_like(start.x),
        irons_max=jnp.zeros_like(start.x),
        pinned_run=jnp.zeros_like(start.x),
        pinned_max=jnp.zeros_like(start.x),
        prev_site=izero - 1,
        site_returns=izero,
        min_target=jnp.hypot(start.x - ctx.checks.target_x, start.y - ctx.checks.target_y),
        horizon=jnp.minimum(
            ctx.horizon_steps if horizon_steps is None else jnp.asarray(horizon_steps, jnp.int32),
            ctx.horizon_steps,
        )
        + izero,
    )
    return Carry(sim, rec)


def _scenario_step(carry: Carry, noise: StepNoise, params: SimParams, ctx: Context, t):
    """One step of one scenario (vmapped): step, checks, record; frozen once ended."""
    sim, rec = carry
    lookup = ctx.lookup if params.lookup is None else params.lookup
    if params.lookup is not None and lookup.near is None and isinstance(ctx.lookup, Lookup):
        # a per-scenario table (design) varies the headings of the context's points
        lookup = lookup._replace(near=ctx.lookup.near, near_grid=ctx.lookup.near_grid)
    new, info = step(sim, noise, params._replace(lookup=lookup), ctx.dt)
    b0, b1 = sim.boat, new.boat
    outcome, clearance = _check(b1, ctx.checks)
    live = rec.outcome == RUNNING
    t1 = t + 1
    outcome = jnp.where(live & (outcome == RUNNING) & (t1 >= rec.horizon), TIMEOUT, outcome)
    closer = clearance < rec.min_clearance
    c = info.control
    site = c.site
    onehot = (jnp.arange(rec.time_in_site.shape[0]) == site).astype(rec.time_in_site.dtype)
    # trouble, seen from outside the controller (the simulation knows the wind)
    off_wind = jnp.abs(wrap_pi(b1.theta - info.wind_psi - jnp.pi))  # 0: head to wind
    irons = (jnp.abs(b1.v) < IRONS_SPEED) & (off_wind < ctx.checks.no_go)
    limit = params.controller.rudder_max
    pinned = (jnp.abs(c.commands.rudder) >= limit * (1.0 - 1e-6)) & (
        jnp.abs(wrap_pi(c.target - b1.theta)) > 0.25 * jnp.pi
    )
    irons_run = jnp.where(irons, rec.irons_run + ctx.dt, 0.0)
    pinned_run = jnp.where(pinned, rec.pinned_run + ctx.dt, 0.0)
    changed = c.site_changed & (sim.ctrl.site >= 0)
    back = changed & (site == rec.prev_site)
    stepped = Record(
        outcome=outcome,
        end_step=jnp.where(outcome != RUNNING, t1, rec.end_step).astype(jnp.int32),
        min_clearance=jnp.minimum(clearance, rec.min_clearance),
        min_x=jnp.where(closer, b1.x, rec.min_x),
        min_y=jnp.where(closer, b1.y, rec.min_y),
        site_changes=rec.site_changes + (c.site_changed & (sim.ctrl.site >= 0)),
        heading_switches=rec.heading_switches + c.heading_switched,
        sail_sweeps=rec.sail_sweeps + c.sweep_started,
        distance=rec.distance + jnp.hypot(b1.x - b0.x, b1.y - b0.y),
        time_in_site=rec.time_in_site + ctx.dt * onehot,
        irons_run=irons_run,
        irons_max=jnp.maximum(rec.irons_max, irons_run),
        pinned_run=pinned_run,
        pinned_max=jnp.maximum(rec.pinned_max, pinned_run),
        prev_site=jnp.where(changed, sim.ctrl.site, rec.prev_site).astype(jnp.int32),
        site_returns=rec.site_returns + back,
        min_target=jnp.minimum(
            rec.min_target, jnp.hypot(b1.x - ctx.checks.target_x, b1.y - ctx.checks.target_y)
        ),
        horizon=rec.horizon,
    )
    keep = lambda a, b: jnp.where(live, a, b)  # noqa: E731  ended scenarios freeze
    return Carry(jax.tree.map(keep, new, sim), jax.tree.map(keep, stepped, rec))


class SplicedKeys(NamedTuple):
    """Keys of scenarios whose noise is spliced (falsification's branches, see
    `verify.engine.campaign.SPLICE_ID`): block b of lane i draws its noise from
    ``keys[i, j]``, j the number of ``from_block[i]`` at or below b."""

    keys: jax.Array  # [n, S + 1] scenario keys: the scenario's own, then each splice's
    from_block: jax.Array  # [n, S] int32, increasing; a splice not used: past every block


def n_lanes_of(keys) -> int:
    """Lanes of a batch's keys (plain or spliced)."""
    return jax.tree.leaves(keys)[0].shape[0]


def block_noise(keys, block, steps: int, dtype, vane: bool = False) -> StepNoise:
    """Noise of one block for each scenario: [steps, n] leaves, from the named streams
    (the vane's only where a vane is simulated: the other streams are the same).
    ``block``: the block's index, one for all or one per scenario ([n]). ``keys``: [n]
    keys, or `SplicedKeys`."""

    def one(key, block):
        k = {
            name: jax.random.fold_in(jax.random.fold_in(key, idx), block)
            for name, idx in (("wind", 2), ("waves", 3), ("gps", 4), ("compass", 5), ("vane", 6))
        }
        w = jax.random.normal(k["wind"], (2, steps), dtype)
        wave = jax.random.normal(k["waves"], (steps,), dtype)
        g_n, g_u = jax.random.split(k["gps"])
        gn = jax.random.normal(g_n, (2, steps), dtype)
        gu = jax.random.uniform(g_u, (steps,), dtype)
        c_n, c_u = jax.random.split(k["compass"])
        cn = jax.random.normal(c_n, (steps,), dtype)
        cu = jax.random.uniform(c_u, (steps,), dtype)
        vn = None
        if vane:
            v_n, v_u = jax.random.split(k["vane"])
            vn = VaneNoise(
                jax.random.normal(v_n, (steps,), dtype), jax.random.uniform(v_u, (steps,), dtype)
            )
        return StepNoise(SensorNoise(gn[0], gn[1], gu, cn, cu), wave, w[0], w[1], vn)

    blocks = jnp.broadcast_to(jnp.asarray(block, jnp.int32), (n_lanes_of(keys),))
    if isinstance(keys, SplicedKeys):
        source = jnp.sum(blocks[:, None] >= keys.from_block, axis=1)
        keys = jax.vmap(lambda k, j: k[j])(keys.keys, source)
    return jax.tree.map(lambda a: a.T, jax.vmap(one)(keys, blocks))


def _block(carry, keys, params, ctx, block, steps: int, per_step: bool):
    """``block``: the block's index, one for all scenarios or one per scenario ([n]: runs
    continued from different times side by side, as splitting does)."""
    vane = uses_vane(params.controller)
    noise = block_noise(keys, block, steps, carry.sim.boat.x.dtype, vane)
    run = jax.vmap(_scenario_step, in_axes=(0, 0, 0, None, 0))
    first = jnp.broadcast_to(jnp.asarray(block, jnp.int32) * steps, (n_lanes_of(keys),))

    def body(c, xs):
        n, k = xs
        c = run(c, n, params, ctx, first + k)
        return c, (c.sim if per_step else None)

    return jax.lax.scan(body, carry, (noise, jnp.arange(steps)))


def _sample(c: Carry, alive) -> TrackSample:
    b = c.sim.boat
    return TrackSample(alive, b.x, b.y, b.theta, b.v, c.sim.ctrl.site, c.sim.ctrl.heading_idx)


@functools.cache
def make_segment(steps: int, blocks: int = BLOCKS_PER_SEGMENT):
    """A jitted function running ``blocks`` blocks of ``steps`` steps from block ``first``."""

    def segment(carry, keys, params, ctx, first):
        def body(c, b):
            alive = c.rec.outcome == RUNNING
            c, _ = _block(c, keys, params, ctx, first + b, steps, per_step=False)
            return c, _sample(c, alive)

        return jax.lax.scan(body, carry, jnp.arange(blocks))

    return jax.jit(segment)


@functools.cache
def make_saving_segment(steps: int, blocks: int, score=None):
    """A jitted function running ``blocks`` blocks of ``steps`` steps from each lane's own
    block ``first`` ([n]) and returning the carry after every block (leaves [blocks, n,
    ...]), and ``score(carry, ctx)`` of each ([blocks, n]) when given: splitting continues
    runs from such states."""

    def segment(carry, keys, params, ctx, first):
        def body(c, b):
            c, _ = _block(c, keys, params, ctx, first + b, steps, per_step=False)
            return c, (c, None if score is None else score(c, ctx))

        return jax.lax.scan(body, carry, jnp.arange(blocks))[1]

    return jax.jit(segment)


@functools.cache
def make_replay_block(steps: int):
    """A jitted block that also returns the `SimState` after every step (for replay)."""

    def block(carry, keys, params, ctx, b):
        return _block(carry, keys, params, ctx, b, steps, per_step=True)

    return jax.jit(block)


# Executables compiled in this process, by function and argument signature: a campaign's
# engine, a design's evaluator and an audit built one after another for the same mission
# shapes then compile once (jit's own cache does not cover `lower().compile()`).
_COMPILED: OrderedDict = OrderedDict()
_COMPILED_KEEP = 32


def _signature(x):
    if isinstance(x, jax.Array):
        return (x.shape, x.dtype, getattr(x, "weak_type", False), x.sharding)
    return (type(x), np.shape(x), np.result_type(x))


def compiled(fn, *args):
    """(``fn`` lowered and compiled for the shapes, dtypes and shardings of ``args``,
    seconds spent compiling: 0.0 when this process had compiled it already)."""
    leaves, tree = jax.tree.flatten(args)
    key = (fn, tree, tuple(_signature(x) for x in leaves))
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
        return _COMPILED[key], 0.0
    t0 = time.perf_counter()
    exe = fn.lower(*args).compile()
    _COMPILED[key] = exe
    while len(_COMPILED) > _COMPILED_KEEP:
        _COMPILED.popitem(last=False)
    return exe, round(time.perf_counter() - t0, 3)


def lanes(n: int, devices: int = 1) -> int:
    """Padded batch size for n scenarios."""
    m = LANE_MULTIPLE * devices
    return int(math.ceil(n / m) * m)


def prepare_batch(campaign, cm, ids, n_lanes: int, dtype=jnp.float32, cols=None):
    """Pytrees for a padded batch of scenarios: (keys, params, start, padding, columns).

    ``cols`` gives the scenarios' columns directly (the audit's wind sweep); by default
    they are sampled from the campaign's distributions.
    """
    from verify.engine.campaign import sample_columns, scenario_keys, scenario_params

    ids = np.asarray(ids, dtype=np.int64)
    pad = n_lanes - len(ids)
    if cols is None:
        cols = sample_columns(campaign, ids)
    boat, wind, sensors, controller, start, vane = scenario_params(campaign, cols)
    padded = lambda a: np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a  # noqa: E731
    params = SimParams(boat, wind, sensors, controller, lookup=None, vane=vane)
    params = jax.tree.map(padded, params, is_leaf=lambda x: isinstance(x, np.ndarray))
    start = jax.tree.map(padded, start)
    sids = np.asarray(cols["scenario_id"], dtype=np.int64)  # the noise comes from the ids
    keys = scenario_keys(campaign.seed, np.concatenate([sids, np.repeat(sids[-1:], pad)]))
    keys = _spliced(keys, campaign, cols, pad)
    padding = np.arange(n_lanes) >= len(ids)
    params = cast_floats(params, dtype)
    start = cast_floats(start, dtype)
    return keys, params, start, jnp.asarray(padding), cols


def _spliced(keys, campaign, cols, pad: int):
    """The keys as they are, or `SplicedKeys` where ``cols`` has noise splices."""
    from verify.engine.campaign import scenario_keys, splice_pairs

    pairs = splice_pairs(cols)
    if not pairs:
        return keys
    padded = lambda a: np.concatenate([a, np.repeat(a[-1:], pad)])  # noqa: E731
    block_s = campaign.block_steps * campaign.dt_s
    never = np.iinfo(np.int32).max
    sources, starts = [keys], []
    for time_col, id_col in pairs:
        ids = padded(np.asarray(cols[id_col], np.int64))
        at = padded(np.asarray(cols[time_col], np.float64))
        sources.append(scenario_keys(campaign.seed, np.maximum(ids, 0)))
        starts.append(np.where(ids >= 0, np.round(at / block_s), never).astype(np.int32))
    return SplicedKeys(jnp.stack(sources, axis=1), jnp.asarray(np.stack(starts, axis=1)))


def run_to_end(
    compiled,
    carry,
    keys,
    params,
    ctx,
    horizon_steps: int,
    steps: int,
    n_real: int,
    on_segment=None,
    compact=None,
):
    """Run segments until the real scenarios have all ended or the horizon is reached.

    Returns the final carry and the track samples of every segment (numpy, all lanes);
    ``on_segment(ended, steps_so_far)`` is called after each segment (progress).

    ``compact`` (a jitted segment, see `make_segment`) lets a long tail run on fewer
    lanes: once at most half of the lanes are still sailing, they are gathered into the
    smallest padded batch that holds them (`lanes`; the rest of it copies of an ended,
    frozen lane) and run there, and their results are put back in place at the end.
    Nothing a lane computes depends on its position in the batch (its noise comes from
    its key and the block), so the results are the same as without compaction.
    """
    samples, first = [], 0
    horizon_blocks = -(-horizon_steps // steps)
    n_lanes = int(carry.rec.outcome.shape[0])
    devices = len(jax.tree.leaves(keys)[0].sharding.device_set) if compact is not None else 1
    index = np.arange(n_lanes)  # the original lane of each lane of the batch now running
    keys0, params0 = keys, params
    full = None  # the whole batch, numpy, once compaction has begun
    run = compiled
    while first < horizon_blocks:
        carry, s = run(carry, keys, params, ctx, first)
        s = jax.tree.map(np.asarray, s)
        if full is not None:  # samples of all lanes: the ones not running are not alive
            whole = jax.tree.map(
                lambda a: np.zeros((a.shape[0], n_lanes) + a.shape[2:], a.dtype), s
            )
            for w, part in zip(whole, s, strict=True):
                w[:, index] = part
            s = type(s)(*whole)
        samples.append(s)
        first += BLOCKS_PER_SEGMENT
        outcome = np.asarray(carry.rec.outcome)
        real = index < n_real
        running = int(np.sum((outcome == RUNNING) & real))
        ended = n_real - running
        if on_segment is not None:
            on_segment(ended, _steps_so_far(carry, full, index, n_real))
        if running == 0:
            break
        if compact is not None:
            smaller = lanes(running, devices)
            if smaller <= len(index) // 2:
                full, index, carry, keys, params = _compact(
                    full, index, carry, keys0, params0, smaller, n_real
                )
                run = compact
    if full is not None:
        carry = _scatter(full, index, carry)
    return carry, samples


def _steps_so_far(carry, full, index, n_real) -> int:
    end = np.asarray(carry.rec.end_step)
    if full is None:
        return int(np.sum(end[:n_real]))
    total = np.array(full.rec.end_step)
    total[index] = end
    return int(np.sum(total[:n_real]))


def _scatter(full, index, carry):
    """The whole batch (numpy) with the lanes of ``carry`` put back at ``index``."""
    part = jax.tree.map(np.asarray, carry)

    def put(w, p):
        w = np.array(w)
        w[index] = p
        return w

    return jax.tree.map(put, full, part)


def _compact(full, index, carry, keys, params, size: int, n_real: int):
    """Gather the running real lanes of the whole batch (``keys``, ``params``: the whole
    batch's) into a batch of ``size``, padded with an ended lane."""
    full = _scatter(full, index, carry) if full is not None else jax.tree.map(np.asarray, carry)
    outcome = full.rec.outcome
    alive = np.nonzero((outcome == RUNNING) & (np.arange(len(outcome)) < n_real))[0]
    inert = np.nonzero(outcome != RUNNING)[0][0]
    # the padding lanes are copies of an ended lane: frozen, whatever they compute
    pick = np.concatenate([alive, np.full(size - len(alive), inert)])
    sharding = carry.rec.outcome.sharding  # one axis: the lanes'
    at = jnp.asarray(pick)
    new_carry = jax.device_put(jax.tree.map(lambda a: a[pick], full), sharding)
    new_keys = jax.device_put(jax.tree.map(lambda a: a[at], keys), sharding)
    new_params = jax.device_put(jax.tree.map(lambda a: a[at], params), sharding)
    return full, pick, new_carry, new_keys, new_params
