"""How far a run was from failing (m): the robustness of "reach the target circle in
time without coming within the hull margin of land", in the spirit of signal temporal
logic's robustness (Fainekos and Pappas; Donze and Maler), so that a search can go
downhill toward failures.

    robustness = min(clearance, arrival)

- clearance: the smallest clearance to land over the run minus the hull margin (m):
  negative exactly when the run collided;
- arrival: for a run that reached the circle, the arrival radius times the share of its
  horizon left when it arrived (0 when it arrived on the horizon, the radius when at
  once); for one that did not, the arrival radius minus its closest approach to the
  target's centre (negative: metres short of the circle). Both sides meet at 0.

Negative means a failure (collision, escape, timeout); a numerical failure is -inf.
"""

from __future__ import annotations

import numpy as np


def robustness(outcome, min_clearance_m, hull_margin_m, min_target_m, radius_m, end_s, horizon_s):
    """Per scenario (arrays, outcome names): the robustness (m) described above."""
    outcome = np.asarray(outcome)
    clearance = np.asarray(min_clearance_m, float) - hull_margin_m
    reached = outcome == "reached"
    left = 1.0 - np.asarray(end_s, float) / np.maximum(np.asarray(horizon_s, float), 1e-9)
    arrival = np.where(
        reached, radius_m * np.clip(left, 0.0, 1.0), radius_m - np.asarray(min_target_m, float)
    )
    # a run that failed otherwise (escaped, timed out) has not reached: arrival <= 0 there
    r = np.minimum(clearance, arrival)
    return np.where(outcome == "numerical", -np.inf, r)
