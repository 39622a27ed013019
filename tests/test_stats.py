"""Statistics: exact bounds against the binomial tails, attribution and verdict rules."""

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binom

from verify.analysis.stats import attribute, clopper_pearson, rate_table, sectors, site_table


@pytest.mark.parametrize("k, n", [(0, 299), (1, 299), (5, 20), (20, 20), (37, 1000)])
def test_clopper_pearson_bounds_are_the_binomial_tail_quantiles(k, n):
    lo, hi = clopper_pearson(k, n, 0.95)
    # the defining property, checked with the binomial distribution itself
    if k > 0:
        assert binom.sf(k - 1, n, lo) == pytest.approx(0.025, rel=1e-6)  # P(X >= k | lo)
    else:
        assert lo == 0.0
    if k < n:
        assert binom.cdf(k, n, hi) == pytest.approx(0.025, rel=1e-6)  # P(X <= k | hi)
    else:
        assert hi == 1.0


def test_zero_failures_in_299_bound_the_rate_near_one_percent():
    lo, hi = clopper_pearson(0, 299, 0.95)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 299), rel=1e-9)  # 0.0123
    assert clopper_pearson(0, 299, 0.90)[1] == pytest.approx(0.00997, abs=1e-5)  # one side 5 %
    assert float(clopper_pearson(5, 20)[0]) == pytest.approx(0.0866, abs=1e-4)
    assert float(clopper_pearson(5, 20)[1]) == pytest.approx(0.4910, abs=1e-4)


def test_rate_table_counts_every_outcome():
    t = rate_table(pd.Series(["reached"] * 7 + ["collision"] * 2 + ["timeout"]), 0.95)
    assert dict(zip(t.outcome, t["count"], strict=True)) == {
        "reached": 7,
        "collision": 2,
        "escaped": 0,
        "timeout": 1,
        "numerical": 0,
    }
    assert (t["lower"] <= t["rate"]).all() and (t["rate"] <= t["upper"]).all()


def test_sectors_are_centred_on_the_bearing():
    assert list(sectors([0.0, 14.9, 15.0, 350.0, 345.0, 180.0], 30.0)) == [
        0.0,
        0.0,
        30.0,
        0.0,
        0.0,
        180.0,
    ]


def _frame(rows):
    cols = [
        "scenario_id",
        "outcome",
        "end_site",
        "time_in_site_0_s",
        "time_in_site_1_s",
        "wind_from_deg",
    ]
    return pd.DataFrame(rows, columns=cols)


def test_attribution_rule():
    df = _frame(
        [
            (0, "collision", 1, 10.0, 50.0, 0.0),  # at the end site
            (1, "escaped", 0, 90.0, 0.0, 0.0),
            (2, "timeout", 0, 500.0, 3000.0, 0.0),  # most of its last stretch in site 1
            (3, "reached", 1, 10.0, 10.0, 0.0),
            (4, "numerical", 0, 1.0, 0.0, 0.0),
        ]
    )
    t = np.arange(3000.0, 3610.0, 10.0)
    tracks = pd.DataFrame(
        {"scenario_id": 2, "t_s": t, "site": np.where(t > 3400, 1, 0), "heading_idx": 0}
    )
    owner = attribute(df, tracks, horizon_s=3600.0, last_stretch_s=300.0)
    assert list(owner) == [1, 0, 1, -1, -1]


def test_verdicts():
    settings = {"confidence": 0.95, "threshold": 0.01, "horizon_s": 100.0, "last_stretch_s": 50.0}
    rows = [(i, "reached", 0, 10.0, 10.0, 0.0) for i in range(400)]
    rows.append((400, "collision", 1, 10.0, 10.0, 0.0))  # one collision: site 1 unsafe
    rows += [(401 + i, "escaped", 0, 10.0, 0.0, 0.0) for i in range(2)]  # 2 escapes of 403
    table, _ = site_table(_frame(rows), pd.DataFrame(), ["a", "b"], settings)
    a, b = table.iloc[0], table.iloc[1]
    assert b.verdict == "unsafe" and b.collisions == 1
    assert a.failures == 2 and a.entered == 403
    assert a.failure_lower < 0.01 < a.failure_upper and a.verdict == "marginal"
    rows = [(i, "reached", 0, 10.0, 0.0, 0.0) for i in range(1000)]
    table, _ = site_table(_frame(rows), pd.DataFrame(), ["a", "b"], settings)
    assert table.iloc[0].verdict == "ok" and table.iloc[1].entered == 0
    # no boat entered b: nothing is known of it, which is not a marginal rate
    assert table.iloc[1].verdict == "untested"


def test_a_site_entered_only_by_an_attributed_failure_has_a_finite_row():
    """A boat can end in a cell its controller never switched to (the site margin's
    hysteresis): its collision is attributed there and counts the site as entered, with no
    time spent in it; the row's median time is 0, not NaN (which summary.json writes as
    null and the report's page cannot format)."""
    settings = {"confidence": 0.95, "threshold": 0.01, "horizon_s": 100.0, "last_stretch_s": 50.0}
    rows = [(i, "reached", 0, 10.0, 0.0, 0.0) for i in range(10)]
    rows.append((10, "collision", 1, 10.0, 0.0, 0.0))  # ends in site 1, no time there
    table, _ = site_table(_frame(rows), pd.DataFrame(), ["a", "b"], settings)
    b = table.iloc[1]
    assert b.entered == 1 and b.collisions == 1 and b.verdict == "unsafe"
    assert b.median_time_s == 0.0
    assert table.notna().all().all()
