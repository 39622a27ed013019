"""Adaptive multilevel splitting: unbiased on a chain whose probability is known exactly,
and runs continued from saved states are the engine's own runs (its agreement with a
plain campaign: tests/test_rare.py)."""

import jax
import numpy as np
import pytest
from campaign_files import tiny_campaign
from clirun import run_cli

from verify.rare.splitting import Run, split, summary


class Ruin:
    """Gambler's ruin: from 0, +1 with probability p, else -1, until -b or +a; the score
    is the highest point so far minus a (>= 0: +a was reached). Integer scores: ties
    everywhere, the case the generalized algorithm exists for."""

    def __init__(self, p, a, b, rng):
        self.p, self.a, self.b, self.rng = p, a, b, rng
        self.state: list[tuple[int, int]] = []  # (position, highest so far)

    def exact(self) -> float:
        r = (1 - self.p) / self.p
        return (r**self.b - 1) / (r ** (self.a + self.b) - 1)

    def scenario_equivalents(self) -> float:
        return 0.0

    def keep(self, handles):
        return None

    def start(self, m):
        self.state += [(0, 0)] * m
        return np.arange(len(self.state) - m, len(self.state))

    def continued(self, handles):
        runs = []
        for h in handles:
            x, top = self.state[h]
            scores, saved = [top - self.a], [h]
            while -self.b < x < self.a:
                x += 1 if self.rng.random() < self.p else -1
                if x > top:
                    top = x
                    self.state.append((x, top))
                    scores.append(top - self.a)
                    saved.append(len(self.state) - 1)
            runs.append(Run(np.array(scores, float), np.array(saved)))
        return runs


def test_splitting_is_unbiased_where_the_probability_is_known():
    """400 estimates of 100 runs of a walk that reaches +14 before -2 with probability
    1.906e-3: their mean within 3 standard errors of it (measured: 0.96 below), and
    Student's interval over 8 of them holds it about as often as it says (measured: 48 of
    50). Seeded mistake tried: a level's factor counted as 1 - k/N (the k asked for)
    instead of 1 - K/N (all the runs at or below the level, ties included): 0.23, failed."""
    rng = np.random.default_rng(5)
    walk = Ruin(0.4, 14, 2, rng)
    reps = split(walk, 100, 400, rng)
    s = summary(reps, 0.0, 0.95)
    exact = walk.exact()
    assert exact == pytest.approx(1.906e-3, rel=1e-3)
    assert abs(s["estimate"] - exact) < 3 * s["standard_error"], (s["estimate"], exact)
    held = [summary(reps[i : i + 8], 0.0, 0.95) for i in range(0, 400, 8)]
    cover = np.mean([h["lower"] <= exact <= h["upper"] for h in held])
    assert cover >= 0.85, cover


def test_splitting_that_never_reaches_the_event_bounds_nothing():
    """A walk that never rises: every run ends at the same score, all are dropped at the
    first level, and the estimate 0 comes with no upper end (not [0, 0])."""
    rng = np.random.default_rng(0)
    s = summary(split(Ruin(0.0, 3, 2, rng), 20, 4, rng), 0.0, 0.95)
    assert s["estimate"] == 0.0 and s["lower"] == 0.0 and s["upper"] == np.inf


def test_a_run_continued_from_a_saved_state_is_the_engines_own_run(tmp_path):
    """Lanes at different blocks side by side: a state saved after 3 blocks and continued
    with its own key is, 4 blocks later, the state the engine's plain segment reaches
    after 7 (exactly); the host store gives back every byte of a state. Seeded mistake
    tried: every lane's noise drawn for the first lane's block: fails."""
    from verify.engine import simulate as E
    from verify.engine.campaign import load_campaign
    from verify.engine.runner import horizons
    from verify.rare.splitting import EngineRuns, _Store

    campaign = load_campaign(tiny_campaign(tmp_path))
    runs = EngineRuns(campaign, 64, 0, np.random.default_rng(0))
    cm, steps = runs.cm, runs.block_steps
    ids = np.arange(64)
    keys, params, start, padding, cols = E.prepare_batch(campaign, cm, ids, 64)
    _, horizon = horizons(campaign, cm, runs.ideal, cols, 64)
    carry = E.init_carry(start, params, runs.ctx, padding, horizon)
    plain = E.make_segment(steps, blocks=7)(carry, keys, params, runs.ctx, 0)[0]
    saving = E.make_saving_segment(steps, 4)
    after3 = jax.tree.map(
        lambda a: a[2], saving(carry, keys, params, runs.ctx, np.zeros(64, np.int32))[0]
    )
    store = _Store()
    back = store.load(store.save(jax.tree.map(np.asarray, after3), ids, np.full(64, 3)))
    mixed = jax.tree.map(  # odd lanes from the saved state at block 3, even from block 0
        lambda a, b: np.where(np.reshape(ids % 2 == 1, (-1,) + (1,) * (a.ndim - 1)), b, a),
        jax.tree.map(np.asarray, carry),
        back,
    )
    first = np.where(ids % 2 == 1, 3, 0).astype(np.int32)
    out = jax.tree.map(lambda a: a[3], saving(mixed, keys, params, runs.ctx, first)[0])
    for got, want in zip(jax.tree.leaves(out), jax.tree.leaves(plain), strict=True):
        np.testing.assert_array_equal(np.asarray(got)[1::2], np.asarray(want)[1::2])
    moved = np.asarray(out.sim.boat.x)[1::2] != np.asarray(after3.sim.boat.x)[1::2]
    assert moved.all()  # the odd lanes did sail on


@pytest.mark.parametrize(
    "args",
    [
        ["--method", "splitting", "--property", "any"],
        ["--method", "splitting", "--budget", "16"],
        ["--method", "splitting", "--budget", "0"],
        ["--method", "splitting", "--budget", "-1"],
        ["--method", "is", "--budget", "0"],  # not the default budget instead
    ],
)
def test_estimate_refuses_what_it_cannot_do(tmp_path, capsys, args):
    c = tiny_campaign(tmp_path / "in")
    out = tmp_path / "e"
    code, _, err = run_cli(["estimate", c, "--out", out, *args], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("sailverify: error:"), err
    assert not out.exists()
