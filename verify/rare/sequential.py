"""Stop a campaign when its verdict is decided: anytime-valid bounds on a rate.

A campaign that looks at its results after every chunk and stops when the gate's checks
are decided chose its number of scenarios from the data; Clopper-Pearson bounds at that
number would then be too narrow (the more looks, the more often one of them is wrong by
chance). These bounds are valid at every number of scenarios at once.

The beta-binomial mixture confidence sequence (Robbins 1970; Howard, Ramdas, McAuliffe
and Sekhon 2021): with k events in n scenarios and a Beta(a, b) mixing prior,

    M_n(p) = B(k + a, n - k + b) / (B(a, b) p^k (1 - p)^(n - k))

is, for the true rate p, a nonnegative martingale with mean 1, so by Ville's inequality
P(M_n(p) >= 1/alpha for some n) <= alpha. The set {p : M_n(p) < 1/alpha} is therefore an
interval that holds the true rate at every n simultaneously with probability at least
1 - alpha; its ends are found by bisection on log M_n (convex in p). The prior is
Jeffreys', Beta(1/2, 1/2), which keeps the bounds tight near 0 and 1 where the gate's
thresholds are (1 % collisions, 95 % arrival).

A check is decided when its interval lies wholly on one side of its threshold: arrival
passes when the lower bound is at or above ``min_success`` and fails when the upper bound
is below it; collisions pass when the upper bound is at or below ``max_collision`` and
fail when the lower bound is above it. Each check has its own alpha (1 - the report's
confidence, as the gate's fixed-size bounds do).
"""

from __future__ import annotations

import numpy as np
from scipy.special import betaln

PRIOR = (0.5, 0.5)
CHECKS = {  # check -> (outcome counted, threshold key, the side a pass needs)
    "success": ("reached", "min_success", "above"),
    "collision": ("collision", "max_collision", "below"),
}


def _log_m(p, k, n, a, b):
    with np.errstate(divide="ignore", invalid="ignore"):
        return (
            betaln(k + a, n - k + b)
            - betaln(a, b)
            - np.where(k > 0, k * np.log(p), 0.0)
            - np.where(n - k > 0, (n - k) * np.log1p(-p), 0.0)
        )


def confidence_sequence(k, n, alpha: float = 0.05, prior=PRIOR, iterations: int = 60):
    """Anytime-valid bounds (lo, hi) on a rate from k events in n trials; arrays
    broadcast. (0, 1) where n is 0."""
    k, n = np.broadcast_arrays(np.asarray(k, float), np.asarray(n, float))
    a, b = prior
    c = np.log(1.0 / alpha)
    mode = np.where(n > 0, (k + 1e-12) / np.maximum(n, 1), 0.5).clip(1e-12, 1 - 1e-12)
    # inside: log M < c. Below the mode log M falls with p, above it rises.
    lo_a, lo_b = np.zeros_like(mode), mode.copy()
    hi_a, hi_b = mode.copy(), np.ones_like(mode)
    for _ in range(iterations):
        mid = 0.5 * (lo_a + lo_b)
        out = _log_m(mid, k, n, a, b) >= c
        lo_a, lo_b = np.where(out, mid, lo_a), np.where(out, lo_b, mid)
        mid = 0.5 * (hi_a + hi_b)
        out = _log_m(mid, k, n, a, b) >= c
        hi_a, hi_b = np.where(out, hi_a, mid), np.where(out, mid, hi_b)
    lo = np.where(k > 0, lo_a, 0.0)
    hi = np.where(k < n, hi_b, 1.0)
    empty = n == 0
    return np.where(empty, 0.0, lo), np.where(empty, 1.0, hi)


def verdicts(counts: dict, n: int, thresholds: dict, alpha: float) -> dict:
    """Each check's bounds and verdict ("pass", "fail" or None while undecided) from the
    outcome counts of the first n scenarios."""
    out = {}
    for check, (outcome, key, side) in CHECKS.items():
        k = int(counts.get(outcome, 0))
        lo, hi = (float(v) for v in confidence_sequence(k, n, alpha))
        t = thresholds[key]
        if side == "above":
            verdict = "pass" if lo >= t else ("fail" if hi < t else None)
        else:
            verdict = "pass" if hi <= t else ("fail" if lo > t else None)
        out[check] = {
            "outcome": outcome,
            "count": k,
            "n": n,
            "lower": lo,
            "upper": hi,
            "threshold": t,
            "verdict": verdict,
        }
    return out


def fixed_size_needed(rate: float, threshold: float, confidence: float) -> int | None:
    """The smallest fixed campaign whose Clopper-Pearson bound, at this observed rate,
    would put the rate on the same side of the threshold (None when no size would: the
    rate is on the threshold)."""
    from verify.analysis.stats import clopper_pearson

    if rate == threshold:
        return None
    above = rate > threshold
    n = 1
    while n <= 1 << 30:
        k = np.round(rate * n)
        lo, hi = clopper_pearson(k, n, confidence)
        if (above and lo >= threshold) or (not above and hi <= threshold):
            # the doubling overshoots: search the last octave for the smallest n
            first, last = max(1, n // 2), n
            while first < last:
                mid = (first + last) // 2
                lo, hi = clopper_pearson(np.round(rate * mid), mid, confidence)
                ok = (above and lo >= threshold) or (not above and hi <= threshold)
                first, last = (first, mid) if ok else (mid + 1, last)
            return int(first)
        n *= 2
    return None


def anytime_outcomes(outcomes: dict, n: int, alpha: float) -> dict:
    """The summary's outcome table with the arrival and collision bounds replaced by the
    anytime-valid ones (for a campaign whose size the data chose)."""
    out = {k: dict(v) for k, v in outcomes.items()}
    for name in ("reached", "collision"):
        lo, hi = confidence_sequence(out[name]["count"], n, alpha)
        out[name].update(lower=float(lo), upper=float(hi), bounds="anytime-valid")
    return out


def summary(counts: dict, n: int, thresholds: dict, alpha: float, confidence: float) -> dict:
    """What the manifest records after a look: the verdicts, whether all are decided, and
    for each decided check the fixed-size campaign that would have decided it."""
    v = verdicts(counts, n, thresholds, alpha)
    for check in v.values():
        rate = check["count"] / n if n else 0.0
        check["fixed_size_needed"] = (
            fixed_size_needed(rate, check["threshold"], confidence)
            if check["verdict"] is not None
            else None
        )
    return {
        "method": "beta-binomial mixture confidence sequence, Beta(1/2, 1/2)",
        "alpha": alpha,
        "scenarios": n,
        "decided": all(c["verdict"] is not None for c in v.values()),
        "checks": v,
    }
