"""Estimate a small failure probability by importance sampling.

The campaign's scenarios are points u of the unit cube with the uniform distribution p
(`verify.rare.space`). The failure probability P = E_p[1{robustness(u) < 0}] is
estimated from scenarios drawn from a proposal q that puts more of them where failures
are, each weighted by the likelihood ratio p(u) / q(u):

    P_hat = (1 / N) sum_i 1{fail_i} p(u_i) / q(u_i),

unbiased for any q that covers the failure region. q is fitted by the cross-entropy
method (Rubinstein and Kroese 2004): rounds of ``batch`` scenarios, each round's level
the 10 % quantile of the robustness (but not below 0), the next proposal the product-
Beta fitted to the scenarios below it, weighted by their likelihood ratios; the
adaptation ends when the level reaches 0 (failures are common under q) or after its
share of the budget. The estimate then uses fresh scenarios only (the adaptation's are
not reused, so the estimate is unbiased), from the defensive mixture 0.8 q + 0.2 p,
whose likelihood ratio is at most 5 (Hesterberg 1995), so one unlucky scenario cannot
dominate the estimate. The interval is the wider of the normal one from the weighted
sample's standard error and the estimate scaled by Garwood's exact Poisson interval on
the number of failures sampled (with a few dozen failures the counting noise dominates
and the normal interval alone is too narrow); the relative error and effective sample
size are reported, and the plain Monte Carlo size with the same relative error,
(1 - P) / (P re^2), beside them.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.stats import norm

from verify.errors import COMMAND_LINE, InputError
from verify.rare.falsify import ID_BASE, PROPERTIES, Search
from verify.rare.space import ProductBeta, relevant

LEVEL = 0.1  # the quantile of robustness each round aims below
DEFENSIVE = 0.2  # share of the campaign's own distribution in the estimating proposal
ADAPT_SHARE = 0.5  # the most of the budget the adaptation may use
MAX_ROUNDS = 6
# a + b of each Beta at most this (sd >= 0.1 of the range): a proposal much narrower than
# the failure region misses part of it, and its rare heavy weights then hide from the
# interval
CAP = 20.0


def _counting_interval(k: int, p_hat: float, confidence: float):
    """The estimate scaled by Garwood's exact Poisson interval on its k failures: with
    few failures sampled, the counting noise dominates and the normal interval is too
    narrow, so the reported interval is the wider of the two."""
    from scipy.stats import chi2

    a = 1.0 - confidence
    if k == 0:
        return 0.0, math.inf
    lo = chi2.ppf(a / 2, 2 * k) / (2 * k)
    hi = chi2.ppf(1 - a / 2, 2 * k + 2) / (2 * k)
    return p_hat * lo, p_hat * hi


def _mixture_log_density(q: ProductBeta, u) -> np.ndarray:
    """log of (1 - DEFENSIVE) q(u) + DEFENSIVE p(u), with p = 1 on the cube."""
    lq = q.log_density(u)
    return np.logaddexp(np.log1p(-DEFENSIVE) + lq, np.log(DEFENSIVE))


def estimate(
    campaign, out, budget: int, seed: int = 0, prop: str = "any", confidence=0.95, log=print
) -> dict:
    """Importance-sampling estimate of the campaign's failure probability (failure: any,
    or collisions only); writes estimate.json and estimate.md into ``out``."""
    if budget < 2:
        raise InputError(COMMAND_LINE, "--budget", f"must be >= 2, got {budget}")
    if prop not in PROPERTIES:
        raise InputError(COMMAND_LINE, "--property", f"one of {', '.join(PROPERTIES)}")
    out = Path(out)
    batch = min(campaign.chunk_size, 256, budget)
    search = Search(campaign, batch, ID_BASE + 500_000_000 + seed * 10_000_000, branches=False)
    rng = np.random.default_rng(seed)
    q = ProductBeta.uniform(search.space.size)
    rounds, t0 = [], time.perf_counter()

    def draw(dist_sample, n):
        u = dist_sample(n)
        return u, search.scored(u, search.fresh_ids(n), prop)[1]

    # 1. adaptation: each round refits only the dimensions along which its elite differs
    # from the proposal it was drawn from (once in, a dimension stays in)
    active = np.zeros(search.space.size, bool)
    while search.started + batch <= ADAPT_SHARE * budget and len(rounds) < MAX_ROUNDS:
        current = q
        u, rho = draw(lambda n, q=current: q.sample(rng, n), batch)
        level = max(float(np.quantile(rho, LEVEL)), 0.0)
        below = rho <= level
        active |= relevant(u, below, q)
        w = np.exp(-q.log_density(u[below]))  # p / q, with p = 1
        rounds.append(
            {"simulated": search.started, "level_m": level, "failures": int((rho < 0).sum())}
        )
        log(f"estimate: adapting, {search.started} scenarios, level {level:.1f} m")
        q = q.fitted(u[below], w, active, cap=CAP)
        if level == 0.0:
            break
    adapt = search.started

    # 2. estimation, on fresh scenarios from the defensive mixture
    n_est = budget - adapt
    us, fails = [], []
    while sum(len(f) for f in fails) < n_est:
        n = min(batch, n_est - sum(len(f) for f in fails))

        def mixture(n):
            own = rng.random(n) < DEFENSIVE
            return np.where(own[:, None], rng.random((n, search.space.size)), q.sample(rng, n))

        u, rho = draw(mixture, n)
        us.append(u)
        fails.append(rho < 0)
        log(f"estimate: sampling, {search.started} of {budget} scenarios")
    u, fail = np.concatenate(us), np.concatenate(fails)
    w = np.exp(-_mixture_log_density(q, u))
    terms = fail * w
    p_hat = float(terms.mean())
    se = float(terms.std(ddof=1) / math.sqrt(len(terms))) if len(terms) > 1 else math.inf
    z = norm.ppf(0.5 + confidence / 2)
    rel = se / p_hat if p_hat > 0 else math.inf
    ess = float(terms.sum() ** 2 / (terms**2).sum()) if fail.any() else 0.0
    counted = _counting_interval(int(fail.sum()), p_hat, confidence)
    result = {
        "campaign": str(campaign.path),
        "title": "Importance-sampling estimate",
        "method": "importance sampling, cross-entropy proposal (product Beta), defensive 0.2",
        "property": prop,
        "budget": budget,
        "seed": seed,
        "estimate": p_hat,
        "standard_error": se,
        "relative_error": rel,
        "confidence": confidence,
        "lower": min(max(0.0, p_hat - z * se), counted[0]),
        "upper": max(p_hat + z * se, counted[1]),
        "failures_sampled": int(fail.sum()),
        "effective_sample_size": ess,
        "simulated": search.started,
        "adaptation_scenarios": adapt,
        "estimation_scenarios": len(terms),
        "plain_mc_for_same_relative_error": (
            math.ceil((1 - p_hat) / (p_hat * rel**2)) if p_hat > 0 and rel > 0 else None
        ),
        "screened_in": [d for d, a in zip(search.space.dims, active, strict=True) if a],
        "proposal": {
            d: {"a": float(a), "b": float(b)}
            for d, a, b in zip(search.space.dims, q.a, q.b, strict=True)
        },
        "rounds": rounds,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    write(out, result, campaign.sha256)
    return result


def markdown(r: dict) -> str:
    """estimate.md: the estimate, its interval and cost, of either method."""
    if "adaptation_scenarios" in r:
        spent = (
            f"{r['adaptation_scenarios']} adapting, {r['estimation_scenarios']} estimating; "
            f"{r['failures_sampled']} failures sampled, effective sample size "
            f"{r['effective_sample_size']:.0f}"
        )
    else:
        spent = (
            f"scenario equivalents: {r['boat_steps']} boat-steps over a plain run's mean "
            f"{r['plain_run_steps']:.0f}; {len(r['replicates'])} estimates, "
            f"{r['failures_sampled']} collisions at the end"
        )
    lines = [
        f"# {r.get('title', 'Importance-sampling estimate')} of the failure probability",
        "",
        f"failure: {'collision' if r['property'] == 'collision' else 'any failure'}; {r['method']}",
        "",
        f"**{r['estimate']:.3g}** [{r['lower']:.3g}, {r['upper']:.3g}] "
        f"({100 * r['confidence']:g} %), relative error {100 * r['relative_error']:.1f} %, "
        f"from {r['simulated']} simulated scenarios ({spent})",
        "",
        f"plain Monte Carlo with the same relative error: about "
        f"{r['plain_mc_for_same_relative_error']} scenarios",
    ]
    if "plain" in r:
        p = r["plain"]
        lines += [
            "",
            f"plain Monte Carlo of this folder: {p['rate']:.3g} [{p['lower']:.3g}, "
            f"{p['upper']:.3g}] from {p['n']} scenarios",
        ]
    return "\n".join(lines) + "\n"


def write(out: Path, result: dict, sha256: str) -> None:
    """estimate.json and estimate.md; in a finished results folder of the same campaign
    (same sha256), with the folder's own plain figure beside it (the report shows both)."""
    from verify.analysis.stats import clopper_pearson
    from verify.atomic import atomic_path
    from verify.engine.results import read_manifest, read_scenarios

    out.mkdir(parents=True, exist_ok=True)
    m = read_manifest(out) if (out / "manifest.json").exists() else None
    if m is not None and m.get("status") == "complete" and m["campaign"]["sha256"] == sha256:
        df = read_scenarios(out, columns=["outcome"])
        failed = (
            df["outcome"] == "collision"
            if result["property"] == "collision"
            else (df["outcome"] != "reached")
        )
        lo, hi = clopper_pearson(int(failed.sum()), len(df), result["confidence"])
        result["plain"] = {
            "n": len(df),
            "failures": int(failed.sum()),
            "rate": float(failed.mean()),
            "lower": float(lo),
            "upper": float(hi),
        }
    with atomic_path(out / "estimate.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2))
    with atomic_path(out / "estimate.md") as tmp:
        tmp.write_text(markdown(result))
