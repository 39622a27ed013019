"""The gate: pass or fail a finished campaign in CI, alone or against a baseline.

Checks (thresholds from the campaign's ``[gate]`` table, overridable on the command line):

* success: the lower confidence bound of the arrival rate is at least ``min_success``;
* collision: the upper bound of the collision rate is at most ``max_collision``;
* clearance: the ``clearance_quantile`` quantile of the scenarios' minimum clearance to
  land is at least ``min_clearance_m`` (default: the hull margin);
* sites: no site is ``unsafe`` (unless ``allow_unsafe_sites``).

With a baseline folder, two more:

* no regression in success: a one-sided Fisher exact test of "the new arrival rate is
  lower than the baseline's" on the 2 x 2 table of arrivals and failures; fails when its
  p-value is below ``alpha`` (0.05). Exact for any sample size, no normal approximation;
* no new unsafe site: a site (by name) unsafe now and not in the baseline fails.

Bounds are the report's exact Clopper-Pearson bounds at its confidence (95 %).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import fisher_exact

from verify.errors import InputError

GATE_DEFAULTS = {
    "min_success": 0.95,
    "max_collision": 0.01,
    "clearance_quantile": 0.01,
    "min_clearance_m": None,
    "allow_unsafe_sites": False,
    "alpha": 0.05,
}


def _check(name: str, ok: bool, detail: str) -> dict:
    return {"check": name, "pass": bool(ok), "detail": detail}


def _refuse_short_horizon(folder: Path) -> None:
    """A timeout no boat could have beaten says nothing about the mission: the arrival
    rate of a campaign whose horizon is under 1.5 ideal times is not judged (exit 2)."""
    import pyarrow.parquet as pq

    from verify.engine.results import SCENARIOS, read_scenarios
    from verify.engine.runner import short_horizons

    parts = sorted((folder / SCENARIOS).glob("part-*.parquet"))
    if not parts or "horizon_s" not in pq.read_schema(parts[0]).names:
        return  # a folder from before per-scenario horizons: nothing to judge it by
    t = read_scenarios(folder, columns=["horizon_s", "ideal_time_s"])
    short = short_horizons(t)
    if short:
        raise InputError(
            folder / "scenarios",
            "horizon_s",
            f"the horizon is shorter than 1.5 x the ideal time of {short} of {len(t)} "
            'scenarios: arrival cannot be judged; use horizon_s = "auto" in the campaign',
        )


def gate(folder, baseline=None, overrides=None) -> dict:
    """Run the checks; returns {"pass": bool, "checks": [...]} and records it in the
    folder's summary.json and summary.md."""
    import json

    from verify.analysis.stats import analyze, summary_markdown
    from verify.atomic import atomic_path
    from verify.engine.results import read_manifest, read_scenarios, record_aggregates

    folder = Path(folder)
    summary = analyze(folder)  # refuses an unfinished folder (exit 2)
    _refuse_short_horizon(folder)
    manifest = read_manifest(folder)
    t = dict(GATE_DEFAULTS)
    t.update(manifest["campaign"].get("gate", {}))
    t.update({k: v for k, v in (overrides or {}).items() if v is not None})
    if t["min_clearance_m"] is None:
        mission = json.loads((folder / "mission" / "mission.json").read_text())
        t["min_clearance_m"] = mission["hull_margin_m"]

    out = summary["outcomes"]
    n = summary["scenarios"]
    reached, coll = out["reached"], out["collision"]
    checks = [
        _check(
            "success",
            reached["lower"] >= t["min_success"],
            f"arrival rate {100 * reached['rate']:.2f} % of {n}, lower bound "
            f"{100 * reached['lower']:.2f} % (needs >= {100 * t['min_success']:.2f} %)",
        ),
        _check(
            "collision",
            coll["upper"] <= t["max_collision"],
            f"collision rate {100 * coll['rate']:.2f} %, upper bound {100 * coll['upper']:.2f} %"
            f" (needs <= {100 * t['max_collision']:.2f} %)",
        ),
    ]
    clearance = read_scenarios(folder, columns=["min_clearance_m"])["min_clearance_m"]
    q = float(np.quantile(clearance, t["clearance_quantile"]))
    checks.append(
        _check(
            "clearance",
            q >= t["min_clearance_m"],
            f"{100 * t['clearance_quantile']:g} % quantile of minimum clearance {q:.1f} m "
            f"(needs >= {t['min_clearance_m']:g} m)",
        )
    )
    unsafe = summary["unsafe_sites"]
    checks.append(
        _check(
            "sites",
            t["allow_unsafe_sites"] or not unsafe,
            ("unsafe: " + ", ".join(unsafe)) if unsafe else "no unsafe site",
        )
    )

    if baseline is not None:
        checks += _against_baseline(summary, Path(baseline), t["alpha"])

    result = {
        "pass": all(c["pass"] for c in checks),
        "checks": checks,
        "thresholds": t,
        "baseline": str(baseline) if baseline is not None else None,
    }
    summary["gate"] = result
    with atomic_path(folder / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    lines = [summary_markdown(summary), "| gate check | result | detail |", "|---|---|---|"]
    lines += [
        f"| {c['check']} | {'pass' if c['pass'] else '**FAIL**'} | {c['detail']} |" for c in checks
    ]
    with atomic_path(folder / "summary.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    record_aggregates(folder)
    return result


def _against_baseline(summary: dict, baseline: Path, alpha: float) -> list[dict]:
    import json

    from verify.engine.results import check_aggregates, check_folder

    try:
        m = check_folder(baseline)  # a damaged or unfinished baseline is refused (exit 2)
    except InputError as e:
        raise InputError(e.where, f"--baseline {e.field}", e.message) from None
    if "summary.json" in (m.get("aggregates") or {}) and not check_aggregates(baseline, m):
        base = json.loads((baseline / "summary.json").read_text())
    else:
        from verify.analysis.stats import analyze

        base = analyze(baseline)
    k1, n1 = summary["outcomes"]["reached"]["count"], summary["scenarios"]
    k0, n0 = base["outcomes"]["reached"]["count"], base["scenarios"]
    _, p = fisher_exact([[k1, n1 - k1], [k0, n0 - k0]], alternative="less")
    detail = (
        f"arrivals {k1}/{n1} ({100 * k1 / n1:.2f} %) against the baseline's {k0}/{n0} "
        f"({100 * k0 / n0:.2f} %): one-sided Fisher exact p = {p:.3g} (fails below {alpha:g})"
    )
    before = {s["name"] for s in base["sites"] if s["verdict"] == "unsafe"}
    new = [
        s["name"] for s in summary["sites"] if s["verdict"] == "unsafe" and s["name"] not in before
    ]
    return [
        _check("no regression", p >= alpha, detail),
        _check(
            "no new unsafe site",
            not new,
            ("newly unsafe: " + ", ".join(new)) if new else "no site became unsafe",
        ),
    ]
