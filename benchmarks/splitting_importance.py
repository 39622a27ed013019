"""An experiment, not a feature: splitting with an importance function learned from pilot
runs, on the 1e-3 mission (docs/rare-events.md, "Splitting steers the noise too").

    .venv/bin/python benchmarks/splitting_importance.py [--seed 0] [--runs 512]
        [--estimates 8] [--pilot 2048] [--plain-rate 8.5e-4]

The pilot: plain runs (least-clearance splitting's first runs), their saved states and
each run's final score; the table: the mean final score of the states in each cell of a
25 m grid over the area and each 30 deg heading sector (cells with at least 3 states).
The importance function of the splitting that follows (fresh runs): the larger of the
least-clearance score and the table's value at the boat's cell and heading, mapped below
0 by -softplus(-x) until a collision. Prints the estimate, its relative error, and the
gain over plain Monte Carlo at the given plain rate, the pilot counted in the cost.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import verify.rare.splitting as S
from verify.engine import simulate as E
from verify.engine.campaign import load_campaign

CELL_M, SECTORS = 25.0, 12


def table_score(pilot_runs, pilot, x0, y0, nx, ny):
    h = np.concatenate([r.handles for r in pilot_runs])
    label = np.concatenate([np.full(len(r.handles), r.score) for r in pilot_runs])
    b = pilot.store.load(h).sim.boat
    ix = np.clip(((np.asarray(b.x) - x0) / CELL_M).astype(int), 0, nx - 1)
    iy = np.clip(((np.asarray(b.y) - y0) / CELL_M).astype(int), 0, ny - 1)
    ih = (np.mod(np.asarray(b.theta), 2 * np.pi) / (2 * np.pi) * SECTORS).astype(int) % SECTORS
    total, count = np.zeros((nx, ny, SECTORS)), np.zeros((nx, ny, SECTORS))
    np.add.at(total, (ix, iy, ih), label)
    np.add.at(count, (ix, iy, ih), 1)
    table = jnp.asarray(np.where(count >= 3, total / np.maximum(count, 1), -1e9), jnp.float32)

    def score(carry, ctx):
        b = carry.sim.boat
        now = ctx.checks.hull_margin - carry.rec.min_clearance
        i = jnp.clip(((b.x - x0) / CELL_M).astype(jnp.int32), 0, nx - 1)
        j = jnp.clip(((b.y - y0) / CELL_M).astype(jnp.int32), 0, ny - 1)
        k = (jnp.mod(b.theta, 2 * jnp.pi) / (2 * jnp.pi) * SECTORS).astype(jnp.int32) % SECTORS
        before = -jax.nn.softplus(-jnp.maximum(now, table[i, j, k]))
        return jnp.where(carry.rec.outcome == E.COLLISION, now, before)

    return score, int((count >= 3).sum()), len(h)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaign", default="benchmarks/rare_mission/campaign.toml")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=512)
    ap.add_argument("--estimates", type=int, default=8)
    ap.add_argument("--pilot", type=int, default=2048)
    ap.add_argument("--plain-rate", type=float, default=8.5e-4)
    a = ap.parse_args()
    campaign = load_campaign(a.campaign)
    rng = np.random.default_rng(a.seed)
    t0 = time.time()
    pilot = S.EngineRuns(campaign, 1024, 3_600_000_000 + a.seed * 10_000_000, rng)
    pilot_runs = pilot.continued(pilot.start(a.pilot))
    bx0, by0, bx1, by1 = campaign.mission.area.bounds
    nx, ny = int((bx1 - bx0) / CELL_M) + 1, int((by1 - by0) / CELL_M) + 1
    score, bins, states = table_score(pilot_runs, pilot, bx0, by0, nx, ny)
    runs = S.EngineRuns(campaign, 1024, 3_700_000_000 + a.seed * 10_000_000, rng)
    runs.segment = E.make_saving_segment(runs.block_steps, S.SAVE_BLOCKS, score)
    runs.score = jax.jit(score)
    s = S.summary(S.split(runs, a.runs, a.estimates, rng), 0.0, 0.95)
    p, re = a.plain_rate, s["relative_error"]
    cost = runs.scenario_equivalents() + pilot.scenario_equivalents()
    print(
        f"seed {a.seed}: pilot {a.pilot} runs, {states} states, {bins} cells used; "
        f"estimate {s['estimate']:.3e} [{s['lower']:.3e}, {s['upper']:.3e}], relative error "
        f"{100 * re:.0f} %, levels {s['levels_per_replicate']}, {cost:.0f} scenario "
        f"equivalents (pilot included): {(1 - p) / (p * re**2) / cost:.1f} x fewer than plain "
        f"Monte Carlo; estimates / plain rate {[round(v / p, 2) for v in s['replicates']]}; "
        f"{time.time() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
