"""The rare-failure benchmark (docs/rare-events.md): falsification, importance sampling
and splitting against plain Monte Carlo on a mission that collides about once in 1000 runs.

    .venv/bin/python benchmarks/rare_events.py PLAIN_DIR [--seeds 5] [--falsify-budget 4096]
        [--estimate-budget 8192] [--splitting-budget 4096] [--only falsify,is,splitting]
        [--campaign benchmarks/rare_mission/campaign.toml]

PLAIN_DIR: a finished plain run of the campaign (`sailverify run CAMPAIGN --out DIR`, its
100,000 scenarios). Plain Monte Carlo's scenarios to the first and to the tenth collision
are read from it, its 100,000 scenarios cut into five independent runs of 20,000 in
id order (the median over them); falsify and estimate run once per seed (collisions only).
Prints the two tables of the docs.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from verify.analysis.stats import clopper_pearson

EXE = str(Path(sys.executable).with_name("sailverify"))


def plain_counts(folder: Path, run: int = 20_000):
    d = pd.read_parquet(folder / "scenarios", columns=["scenario_id", "outcome", "boat_steps"])
    hit = (d.sort_values("scenario_id")["outcome"] == "collision").to_numpy()
    first, tenth = [], []
    for start in range(0, len(hit) - run + 1, run):
        at = np.flatnonzero(hit[start : start + run]) + 1
        first.append(at[0] if len(at) else math.inf)
        tenth.append(at[9] if len(at) >= 10 else math.inf)
    k, n = int(hit.sum()), len(hit)
    return first, tenth, k, n, float(d["boat_steps"].mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("plain", type=Path)
    ap.add_argument("--campaign", default="benchmarks/rare_mission/campaign.toml")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--falsify-budget", type=int, default=4096)
    ap.add_argument("--estimate-budget", type=int, default=8192)
    ap.add_argument("--splitting-budget", type=int, default=4096)
    ap.add_argument("--only", default="falsify,is,splitting", help="which tools, comma-separated")
    a = ap.parse_args()
    only = set(a.only.split(","))
    first, tenth, k, n, plain_steps = plain_counts(a.plain)
    p = k / n
    lo, hi = clopper_pearson(k, n)
    falsified, estimates, split = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(a.first_seed, a.first_seed + a.seeds):
            for tool, cmd in (
                ("falsify", ["falsify", "--budget", str(a.falsify_budget), "--quiet"]),
                ("is", ["estimate", "--budget", str(a.estimate_budget)]),
                ("splitting", ["estimate", "--method", "splitting"]),
            ):
                if tool not in only:
                    continue
                out = Path(tmp) / f"{tool}{s}"
                args = [EXE, cmd[0], a.campaign, "--out", out, "--seed", str(s), *cmd[1:]]
                if tool == "splitting":
                    args += ["--budget", str(a.splitting_budget)]
                else:
                    args += ["--property", "collision"]
                # falsify exits 1 when it finds failures
                subprocess.run(args, check=tool != "falsify", capture_output=True)
                name = "falsify.json" if tool == "falsify" else "estimate.json"
                record = json.loads((out / name).read_text())
                {"falsify": falsified, "is": estimates, "splitting": split}[tool].append(record)
    print(f"plain Monte Carlo: {k} collisions in {n} scenarios: {p:.2e} [{lo:.2e}, {hi:.2e}]\n")
    if falsified:
        _falsify_table(first, tenth, falsified, plain_steps)
    for name, rows in (("importance sampling", estimates), ("splitting", split)):
        if rows:
            _estimate_table(name, rows, p)


def _falsify_table(first, tenth, falsified, plain_steps: float) -> None:
    """Scenarios to the first and tenth collision; falsify's in scenarios' worth of
    boat-steps (its branches continue their parents' runs), at the plain runs' mean."""
    med = lambda v: float(np.median([x if x is not None else math.inf for x in v]))  # noqa: E731
    worth = lambda r, k: (  # noqa: E731
        None if r[k] is None else round(r[k] / plain_steps)
    )
    print("| | scenarios to the first collision | to the tenth |")
    print("|---|---|---|")
    print(
        f"| plain Monte Carlo (median of {len(first)} runs of 20,000) | {med(first):.0f} "
        f"| {med(tenth):.0f} |"
    )
    f1 = [worth(r, "first_failure_after_steps") for r in falsified]
    f10 = [worth(r, "tenth_failure_after_steps") for r in falsified]
    print(
        f"| falsify (scenarios' worth of boat-steps; median of {len(falsified)} seeds; each: "
        f"{f1}, {f10}) | {med(f1):.0f} | {med(f10):.0f} |"
    )
    print(f"| ratio | {med(first) / med(f1):.1f} | {med(tenth) / med(f10):.1f} |\n")
    again = sum(bool(r.get("reproduced")) for r in falsified if r["failures"])
    print(f"every failure failed again in its folder's plain run: {again} of {len(falsified)}\n")


def _estimate_table(name: str, rows, p: float) -> None:
    """Per seed: the estimate, whether its interval holds the plain rate p, and the plain
    Monte Carlo size that the same relative error takes at p."""
    print(
        f"| {name}: seed | estimate [95 %] | relative error | contains the plain rate "
        "| simulated | plain MC for that relative error | fewer scenarios |"
    )
    print("|---|---|---|---|---|---|---|")
    for s, r in enumerate(rows):
        re = r["relative_error"]
        mc = (1 - p) / (p * re**2)
        inside = r["lower"] <= p <= r["upper"]
        print(
            f"| {s} | {r['estimate']:.2e} [{r['lower']:.2e}, {r['upper']:.2e}] "
            f"| {100 * re:.0f} % | {inside} | {r['simulated']} | {mc:.0f} "
            f"| {mc / r['simulated']:.1f} x |"
        )
    print()


if __name__ == "__main__":
    main()
