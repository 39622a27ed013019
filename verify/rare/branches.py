"""Runs that keep their state at the end of every noise block, so that a branch (the
same run up to a moment, fresh noise after it: `verify.rare.falsify`) continues from
its parent's state at that moment instead of simulating again the stretch it shares
with it, and may stop a little after the moment its parent came nearest to failing.

A continued run is the run of its explicit scenario (parameters and noise splices) from
the start, step for step: the state at the end of a block and the noise of the blocks
after it (a function of the scenario's keys and the block's index alone) decide the
rest. Its cost is what it simulates: boat-steps from the block it continues at.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

SAVE_BLOCKS = 30  # blocks per engine call: the states after each come back to the host


@dataclass
class Resume:
    """Where a lane begins: the state after block ``block - 1`` of its parent (``state``:
    the engine's carry for one lane, numpy leaves), and the block at which it stops
    (a timeout there; None: its own horizon)."""

    state: object
    block: int
    stop_block: int | None = None


class BlockRuns:
    """The engine on explicit scenarios of one campaign, a batch at a time, each lane
    from the start of its run or from a saved state, keeping every block's state."""

    def __init__(self, campaign, cm, lanes: int):
        import jax

        from verify.engine import simulate as E
        from verify.engine.ideal import Polar, water_route
        from verify.engine.runner import _shardings

        self.campaign, self.cm = campaign, cm
        self.devices = jax.devices()
        self.lanes = E.lanes(lanes, len(self.devices))
        self.ideal = (water_route(cm), Polar(cm.mission))
        self.ctx = E.make_context(cm, campaign.dt_s, campaign.horizon_steps)
        self.shard, replicate = _shardings(self.devices)
        self.ctx_d = jax.device_put(self.ctx, replicate)
        self.segment = E.make_saving_segment(campaign.block_steps, SAVE_BLOCKS)

    def run(self, cols, resume):
        """Run the scenarios of ``cols`` (explicit columns, noise splices included; at
        most ``lanes``), lane j from ``resume[j]`` (a `Resume`, or None: its start).
        Returns (scenarios table, `Blocks` of the run, boat-steps of each scenario,
        whether each was stopped early: its ``stop_block`` came before its horizon)."""
        import jax

        from verify.engine import simulate as E
        from verify.engine.runner import _scenarios_table, horizons

        campaign, steps = self.campaign, self.campaign.block_steps
        n = len(cols["scenario_id"])
        keys, params, start, padding, cols = E.prepare_batch(
            campaign, self.cm, cols["scenario_id"], self.lanes, cols=cols
        )
        ideal_s, horizon = horizons(campaign, self.cm, self.ideal, cols, self.lanes)
        carry = jax.tree.map(np.asarray, E.init_carry(start, params, self.ctx, padding, horizon))
        first = np.zeros(self.lanes, np.int64)
        at = [j for j, r in enumerate(resume) if r is not None]
        if at:
            states = jax.tree.map(lambda *a: np.stack(a), *[resume[j].state for j in at])
            carry = E._scatter(carry, np.array(at), states)
            rec = carry.rec
            stop = np.array(rec.horizon)
            for j in at:
                first[j] = resume[j].block
                if resume[j].stop_block is not None:
                    stop[j] = min(stop[j], resume[j].stop_block * steps)
            carry = carry._replace(rec=rec._replace(horizon=stop))
        begin = first * steps
        start_rec = jax.tree.map(lambda a: np.array(a[:n]), carry.rec)
        keys, params = (jax.device_put(x, self.shard) for x in (keys, params))
        saved = []
        calls = 0
        while (carry.rec.outcome[:n] == E.RUNNING).any():
            blocks = jax.device_put((first + calls * SAVE_BLOCKS).astype(np.int32), self.shard)
            out, _ = self.segment(
                jax.device_put(carry, self.shard), keys, params, self.ctx_d, blocks
            )
            out = jax.tree.map(np.asarray, out)  # [SAVE_BLOCKS, lanes, ...]
            saved.append(out)
            carry = jax.tree.map(lambda a: a[-1], out)
            calls += 1
        rec = jax.tree.map(lambda a: a[:n], carry.rec)
        end = jax.tree.map(lambda a: a[:n], carry.sim.boat)
        cost = np.maximum(rec.end_step.astype(np.int64) - begin[:n], 0)
        table = _scenarios_table(cols, rec, end, self.cm, campaign, ideal_s[:n]).to_pandas()
        # stopped early: a timeout before the scenario's own horizon
        cut = (rec.outcome == E.TIMEOUT) & (rec.end_step < horizon[:n])
        return table, Blocks(saved, first[:n], start_rec, rec), cost, cut


class Blocks:
    """The states a `BlockRuns.run` passed through: the state of lane j after its
    absolute block b, and when each lane came nearest to land and to the target."""

    def __init__(self, saved, first, start_rec, rec):
        self.saved, self.first, self.start_rec, self.rec = saved, first, start_rec, rec

    @functools.cached_property
    def _traces(self) -> dict[str, np.ndarray]:
        """Least clearance and least distance to the target after each block ([blocks,
        lanes])."""
        return {
            f: np.concatenate([getattr(s.rec, f) for s in self.saved])
            for f in ("min_clearance", "min_target")
        }

    def state(self, lane: int, block: int):
        """The state of ``lane`` after block ``block``; None where the run was not
        sailing then (before its first block, or after its end)."""
        import jax

        from verify.engine.simulate import RUNNING

        r = block - int(self.first[lane])
        if r < 0 or r >= SAVE_BLOCKS * len(self.saved):
            return None
        if (
            r > 0
            and self.saved[(r - 1) // SAVE_BLOCKS].rec.outcome[(r - 1) % SAVE_BLOCKS, lane]
            != RUNNING
        ):
            return None
        # a copy: a view would keep the whole batch's states alive with it
        part = self.saved[r // SAVE_BLOCKS]
        return jax.tree.map(lambda a: np.array(a[r % SAVE_BLOCKS, lane]), part)

    def closest_block(self, lane: int, to_land: bool) -> int | None:
        """The block after which the lane's least clearance to land (``to_land``) or
        least distance to the target first had its final value; None where it had it
        already at the state the lane continued from."""
        field = "min_clearance" if to_land else "min_target"
        final = getattr(self.rec, field)[lane]
        if not self.saved or getattr(self.start_rec, field)[lane] <= final:
            return None
        r = int(np.argmax(self._traces[field][:, lane] <= final))
        return int(self.first[lane]) + r
