"""A campaign's chunks through one batch of lanes, each lane refilled as its scenario ends.

A chunk run alone keeps every lane until its slowest scenario ends (the compaction of
`verify.engine.simulate.run_to_end` halves the batch only once half of it has ended);
here the lanes whose scenarios have ended take the next scenarios of the campaign at the
next segment's start, so that the lanes stay busy until the last chunks, whose tail is
then compacted as before. Each lane runs on its own clock (its block index: a scenario's
noise and horizon depend only on its id and its own step, `simulate.block_noise`), so
every scenario's row and track are exactly those of its chunk run alone.

Chunks are handed back in order, each as soon as its last scenario has ended: the order
of the looks of ``--until-decided`` is then the chunks' order, whatever the lengths of
their scenarios. At most ``LOOKAHEAD`` chunks past the oldest unfinished one are started,
which bounds what is held while one long scenario holds its chunk back; an interrupted
run loses the scenarios in flight, at most one batch of them.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

LOOKAHEAD = 4  # chunks past the oldest unfinished one that may be started
REFILL_SHARE = 1 / 8  # refill once at least this share of the lanes (or a lane multiple) ended


class _Chunk:
    """One chunk while its scenarios run: its columns, and what has ended of it."""

    def __init__(self, engine, chunk: int, ids):
        from verify.engine.campaign import sample_columns
        from verify.engine.runner import horizons

        self.chunk, self.ids = chunk, np.asarray(ids)
        self.cols = sample_columns(engine.campaign, self.ids)
        # the scenarios' own ids (an explicit campaign's, not their positions)
        self.sids = np.asarray(self.cols["scenario_id"])
        self.ideal_s, self.horizon = horizons(
            engine.campaign, engine.cm, engine.ideal, self.cols, len(self.ids)
        )
        self.left = len(self.ids)
        self.rec = self.end = None  # numpy pytrees, filled as its scenarios end
        self.tracks = []  # pieces of its tracks table

    def subset(self, pos) -> dict:
        return {k: np.asarray(v)[pos] for k, v in self.cols.items()}

    def harvest(self, pos, rec, end) -> None:
        """The final record and boat state of its scenarios at positions ``pos``."""
        import jax

        if self.rec is None:
            n = len(self.ids)
            self.rec, self.end = (
                jax.tree.map(lambda a: np.zeros((n,) + a.shape[1:], a.dtype), x) for x in (rec, end)
            )
        for whole, part in ((self.rec, rec), (self.end, end)):
            for w, p in zip(jax.tree.leaves(whole), jax.tree.leaves(part), strict=True):
                w[pos] = p
        self.left -= len(pos)

    def tracks_table(self):
        from verify.engine.runner import _tracks_of

        order = [("scenario_id", "ascending"), ("t_s", "ascending")]
        return _tracks_of(self.tracks).sort_by(order)


class Stream:
    """Iterate to run ``chunks`` ([(chunk, ids)], in order) on ``engine`` (a
    `verify.engine.runner.ChunkEngine`): yields ``(chunk, (table, tracks, run))`` for each
    chunk, in order, as `ChunkEngine.run` returns them. ``on_segment(ended, steps)``,
    after each segment: the scenarios ended and their boat-steps, over the chunks not yet
    handed back."""

    def __init__(self, engine, chunks, on_segment=None):
        self.engine, self.on_segment = engine, on_segment
        self.todo = deque(chunks)
        self.started: dict[int, _Chunk] = {}
        self.order: deque[int] = deque()  # started chunks not yet handed back, in order
        self.pending: deque = deque()  # (chunk, position) not yet in a lane
        self.lane_chunk = np.zeros(0, np.int64)  # each lane's scenario's chunk (-1: none)
        self.lane_pos = np.zeros(0, np.int64)  # its position in the chunk
        self.lane_block = np.zeros(0, np.int32)  # the lane's own block index
        self.state = None  # (carry, keys, params) on the devices
        self.compile_s, self.t_last = None, time.perf_counter()
        self.ended, self.ended_steps = 0, 0

    def __iter__(self):
        self._admit()
        while self.order:
            running = self._harvest()
            yield from self._finished()
            if not self.order:
                break
            self._resize(running)
            self._segment()

    def _admit(self) -> None:
        while self.todo and (not self.order or self.todo[0][0] <= self.order[0] + LOOKAHEAD):
            chunk, ids = self.todo.popleft()
            self.started[chunk] = _Chunk(self.engine, chunk, ids)
            self.order.append(chunk)
            self.pending.extend((chunk, p) for p in range(len(ids)))

    def _harvest(self) -> np.ndarray:
        """Take the ended scenarios out of their lanes; returns which lanes still run."""
        import jax

        from verify.engine.simulate import RUNNING

        if self.state is None:
            return np.zeros(0, bool)
        carry = self.state[0]
        outcome = np.asarray(carry.rec.outcome)
        held = self.lane_chunk >= 0
        done = np.nonzero(held & (outcome != RUNNING))[0]
        if len(done):
            rec, end = (
                jax.tree.map(lambda a: np.asarray(a)[done], x) for x in (carry.rec, carry.sim.boat)
            )
            for ch in np.unique(self.lane_chunk[done]):
                mine = self.lane_chunk[done] == ch
                cut = lambda a, m=mine: a[m]  # noqa: E731
                self.started[ch].harvest(
                    self.lane_pos[done][mine], jax.tree.map(cut, rec), jax.tree.map(cut, end)
                )
            self.ended += len(done)
            self.ended_steps += int(rec.end_step.sum())
            self.lane_chunk[done] = -1
        return held & (outcome == RUNNING)

    def _finished(self):
        """Hand back the oldest chunks whose scenarios have all ended."""
        from verify.engine.runner import _scenarios_table

        while self.order and self.started[self.order[0]].left == 0:
            c = self.started.pop(self.order.popleft())
            now = time.perf_counter()
            run = {
                "engine_s": now - self.t_last,
                "compile_s": self.compile_s or 0.0,
                "boat_steps": int(c.rec.end_step.sum()),
            }
            self.t_last = now
            self.ended -= len(c.ids)
            self.ended_steps -= run["boat_steps"]
            e = self.engine
            table = _scenarios_table(c.cols, c.rec, c.end, e.cm, e.campaign, c.ideal_s)
            yield c.chunk, (table, c.tracks_table(), run)
            self._admit()

    def _resize(self, running: np.ndarray) -> None:
        """Refill the ended lanes while scenarios wait; once none waits, shrink the batch
        to the running lanes when they fit in half of it."""
        from verify.engine.simulate import LANE_MULTIPLE, lanes

        size, n_run = len(self.lane_chunk), int(running.sum())
        if self.pending:
            full = self.engine.n_lanes
            due = self.state is None or full - n_run >= max(LANE_MULTIPLE, int(full * REFILL_SHARE))
        else:
            full = lanes(max(n_run, 1), len(self.engine.devices))
            due = full <= size // 2
        if due:
            self._rebuild(running, full)

    def _rebuild(self, running: np.ndarray, size: int) -> None:
        """A batch of ``size`` lanes: the running lanes kept, then scenarios that wait,
        then inert lanes (copies of the last new one, or of an ended one). Gathered on the
        host: eager gathers over the state's hundred leaves would compile for every new
        number of lanes."""
        import jax

        keep = np.nonzero(running)[0]
        take = min(len(self.pending), size - len(keep))
        picks = [self.pending.popleft() for _ in range(take)]
        n_pad = size - len(keep) - take
        parts, like = [], self.state
        if len(keep):
            parts.append(jax.tree.map(lambda a: _host(a)[keep], self.state))
        if picks:  # then inert copies of the last of them
            # made at the full batch's size, whatever their number: a new size of the
            # eager initialisation compiles its hundreds of operations anew (1.4 s a time)
            like = self._fresh(picks, self.engine.n_lanes - len(picks))
            parts.append(jax.tree.map(lambda a: _host(a)[: len(picks) + n_pad], like))
        elif n_pad:  # a smaller batch: inert copies of a lane that has ended
            inert = np.repeat(np.nonzero(~running)[0][:1], n_pad)
            parts.append(jax.tree.map(lambda a: _host(a)[inert], self.state))
        joined = jax.tree.map(lambda *a: np.concatenate(a), *parts)
        self.state = jax.tree.map(_device(self.engine.shard), like, joined)
        new_chunk, new_pos = (np.array([x[j] for x in picks], np.int64) for j in (0, 1))
        none = np.full(n_pad, -1, np.int64)
        self.lane_chunk = np.concatenate([self.lane_chunk[keep], new_chunk, none])
        self.lane_pos = np.concatenate([self.lane_pos[keep], new_pos, none])
        self.lane_block = np.concatenate([self.lane_block[keep], np.zeros(take + n_pad, np.int32)])

    def _fresh(self, picks, n_pad: int):
        """(carry, keys, params) of new lanes for ``picks`` [(chunk, position)], then
        ``n_pad`` inert copies of the last; one batch whatever their chunks."""
        from verify.engine import simulate as E

        e = self.engine
        ch, pos = (np.array(v) for v in zip(*picks, strict=True))
        groups = [(self.started[c], pos[ch == c]) for c in dict.fromkeys(ch.tolist())]
        subsets = [c.subset(p) for c, p in groups]
        cols = {k: np.concatenate([sub[k] for sub in subsets]) for k in subsets[0]}
        horizon = np.concatenate(
            [c.horizon[p] for c, p in groups] + [np.full(n_pad, e.campaign.horizon_steps)]
        )
        keys, params, start, padding, _ = E.prepare_batch(
            e.campaign, e.cm, cols["scenario_id"], len(picks) + n_pad, cols=cols
        )
        return E.init_carry(start, params, e.ctx, padding, horizon), keys, params

    def _segment(self) -> None:
        """One segment of every lane, each from its own block; the samples of the lanes
        that hold a scenario go to their chunks' tracks."""
        import jax

        from verify.engine import simulate as E
        from verify.engine.runner import _track_columns

        e, (carry, keys, params) = self.engine, self.state
        first = jax.device_put(jax.numpy.asarray(self.lane_block), e.shard)
        fn, took = E.compiled(e.segment, carry, keys, params, e.ctx_d, first)
        self.compile_s = took if self.compile_s is None else self.compile_s
        carry, s = fn(carry, keys, params, e.ctx_d, first)
        self.state = (carry, keys, params)
        s = jax.tree.map(np.asarray, s)
        b, i = np.nonzero(s.alive & (self.lane_chunk >= 0)[None, :])
        dt_block = e.campaign.block_steps * e.campaign.dt_s
        for ch in np.unique(self.lane_chunk[i]):
            m = self.lane_chunk[i] == ch
            c, bm, im = self.started[ch], b[m], i[m]
            t_s = (self.lane_block[im] + 1 + bm) * dt_block
            c.tracks.append(_track_columns(c.sids[self.lane_pos[im]], t_s, s, bm, im))
        self.lane_block = self.lane_block + s.alive.shape[0]
        if self.on_segment is not None:
            self.on_segment(self.ended, self.ended_steps)


def _host(a):
    """A leaf as numpy (a key array as its raw data)."""
    import jax

    if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(a))
    return np.asarray(a)


def _device(sharding):
    """Put a numpy leaf on the lanes' devices as the leaf ``like`` was (keys rewrapped)."""
    import jax

    def put(like, a):
        if jax.dtypes.issubdtype(like.dtype, jax.dtypes.prng_key):
            data = jax.device_put(a, sharding)
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(like))
        return jax.device_put(a.astype(like.dtype, copy=False), sharding)

    return put
