"""The README's table on the paper's reliability claim: the Voronoi controller against
the wind-vane line follower, per stuck-vane rate, from two folders of one campaign.

    .venv/bin/python benchmarks/vane_claim.py LABEL VORONOI_DIR LINE_DIR

LINE_DIR is a run of a campaign whose `[vane] stuck_rate_per_h` is a choice of rates
(campaigns/*/line_following.toml); VORONOI_DIR the same campaign and seed flown by the
Voronoi controller (campaigns/*/campaign.toml). Prints one Markdown row per rate: each
controller's arrival and collision rates with exact 95 % bounds on that rate's
scenarios, and McNemar's paired p-value for the difference (`sailverify compare`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from verify.analysis.compare import mcnemar
from verify.analysis.stats import clopper_pearson


def _rate(ok) -> str:
    lo, hi = clopper_pearson(int(ok.sum()), len(ok))
    return f"{100 * ok.mean():.1f} % [{100 * float(lo):.1f}, {100 * float(hi):.1f}]"


def rows(label: str, voronoi: Path, line: Path) -> list[str]:
    a = pd.read_parquet(voronoi / "scenarios").sort_values("scenario_id").reset_index(drop=True)
    b = pd.read_parquet(line / "scenarios").sort_values("scenario_id").reset_index(drop=True)
    assert (a["scenario_id"] == b["scenario_id"]).all() and (
        a["wind_from_deg"] == b["wind_from_deg"]
    ).all(), "not the same scenarios"
    out = []
    for rate in sorted(b["vane_stuck_rate_per_h"].unique()):
        m = (b["vane_stuck_rate_per_h"] == rate).to_numpy()
        cells = [label, f"{rate:g}", str(int(m.sum()))]
        for outcome in ("reached", "collision"):
            va, vb = (
                (a["outcome"][m] == outcome).to_numpy(),
                (b["outcome"][m] == outcome).to_numpy(),
            )
            cells += [_rate(va), _rate(vb), f"{mcnemar(va, vb)['p_value']:.2g}"]
        out.append("| " + " | ".join(cells) + " |")
    return out


if __name__ == "__main__":
    print(
        "| mission | stuck vanes per hour | scenarios | arrival, Voronoi | arrival, line "
        "follower | p | collision, Voronoi | collision, line follower | p |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    args = sys.argv[1:]
    for i in range(0, len(args), 3):
        print("\n".join(rows(args[i], Path(args[i + 1]), Path(args[i + 2]))))
