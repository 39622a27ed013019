"""Why a run failed: one cause for every scenario that did not arrive.

The engine records, per scenario, what trouble looked like from outside the controller
(the simulation knows the wind, the controller never does): the longest stretch in irons
(no way on, speed through the water below ``IRONS_SPEED``, with the heading inside the
boat's no-go zone), the longest stretch pinned (the rudder at its limit with the target
more than 45 deg away), the number of returns to the site before the last one (A -> B ->
A), and the closest approach to the target. The cause is the first rule that holds:

=============== =========================================================================
numerical       the state stopped being finite
in_irons        in irons for ``IRONS_S`` seconds or more at a stretch
pinned          pinned for ``PINNED_S`` seconds or more at a stretch
cycle           ``CYCLE_RETURNS`` or more returns to the previous site
shore           a collision otherwise: the boat drifted onto the shore on some heading
missed_target   came within ``NEAR_RADII`` arrival radii of the target without arriving
escaped         left the operating area otherwise
slow            a timeout otherwise: still sailing, no trouble seen, too slow
=============== =========================================================================

Arrivals have no cause (an empty string).
"""

from __future__ import annotations

import numpy as np

IRONS_S = 300.0
PINNED_S = 300.0
CYCLE_RETURNS = 3
NEAR_RADII = 3.0
CAUSES = (
    "numerical",
    "in_irons",
    "pinned",
    "cycle",
    "shore",
    "missed_target",
    "escaped",
    "slow",
)


def classify(outcome, irons_max_s, pinned_max_s, site_returns, min_target_m, radius_m):
    """The cause of each scenario (numpy arrays in, an array of strings out)."""
    outcome = np.asarray(outcome)
    rules = [
        (outcome == "numerical", "numerical"),
        (np.asarray(irons_max_s) >= IRONS_S, "in_irons"),
        (np.asarray(pinned_max_s) >= PINNED_S, "pinned"),
        (np.asarray(site_returns) >= CYCLE_RETURNS, "cycle"),
        (outcome == "collision", "shore"),
        (np.asarray(min_target_m) <= NEAR_RADII * radius_m, "missed_target"),
        (outcome == "escaped", "escaped"),
        (np.ones(outcome.shape, bool), "slow"),
    ]
    cause = np.select([r for r, _ in rules], [c for _, c in rules], default="slow")
    return np.where(np.isin(outcome, ["reached", "padding"]), "", cause).astype(object)
