"""Two results folders side by side: which controller or mission does better, and is the
difference real.

Paired (the default): two runs of the same campaign and seed that differ only in the
controller or the mission. Scenario i of both then had the same wind, waves, sensor
noise and start (its randomness depends on its id alone), so each scenario is a pair and
only the discordant pairs carry information: for arrival (and for collision), b
scenarios where A succeeds and B does not, c the other way round. McNemar's exact test:
under "no difference" c is Binomial(b + c, 1/2), two-sided p = that binomial test's (as
`scipy.stats.binomtest` computes it). The difference of rates, B - A = (c - b) / n, gets
Newcombe's interval for paired proportions (1998, method 10: the two Wilson intervals
combined with the pairs' correlation), which stays inside [-1, 1] and does not collapse
when one of b, c is 0.

Unpaired (``--unpaired``: different seeds or campaigns): Fisher's exact test on the 2 x 2
table, and the difference of rates with Newcombe's hybrid score interval (from the
two Wilson intervals).

Pairs must really be pairs: the folders must have the same seed, the same scenario ids,
and equal values in every column that the campaign sampled for the environment (wind,
waves, GPS, compass, start). The vane's columns and the controller's settings may differ
(the Voronoi controller never reads the vane).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import binomtest, fisher_exact, norm

from verify.analysis.stats import sectors
from verify.errors import COMMAND_LINE, InputError

# sampled columns that must agree for scenarios to be pairs (prefixes)
SHARED = ("wind_", "wave_", "gps_", "compass_", "start_")
METRICS = {"arrival": "reached", "collision": "collision"}


def _load(folder: Path):
    from verify.engine.results import check_folder, read_scenarios

    m = check_folder(folder)  # a damaged or unfinished folder is refused (exit 2)
    df = read_scenarios(folder).sort_values("scenario_id").reset_index(drop=True)
    return m, df


def _label(folder: Path, m: dict) -> str:
    kind = m["campaign"].get("controller", {}).get("kind", "voronoi")
    return f"{folder.name} ({m['mission']['name']}, {kind})"


def _why_not_paired(ma, a, mb, b) -> str | None:
    if ma["seed"] != mb["seed"]:
        return f"different seeds ({ma['seed']} and {mb['seed']})"
    if len(a) != len(b) or not np.array_equal(a["scenario_id"], b["scenario_id"]):
        return f"different scenarios ({len(a)} and {len(b)} rows, or other ids)"
    for col in sorted(set(a.columns) & set(b.columns)):
        if col.startswith(SHARED) and not col.endswith("ideal_time_s"):
            x, y = a[col].to_numpy(), b[col].to_numpy()
            if x.dtype.kind == "f" and not np.allclose(x, y, rtol=0, atol=1e-9, equal_nan=True):
                return f"column {col} differs (not the same campaign)"
    return None


def mcnemar(a: np.ndarray, b: np.ndarray, confidence: float = 0.95) -> dict:
    """Paired comparison of two boolean outcome vectors (same scenarios)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    n = len(a)
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    d = only_a + only_b
    p = binomtest(only_b, d, 0.5).pvalue if d else 1.0
    both, neither = int(np.sum(a & b)), int(np.sum(~a & ~b))
    lo, hi = _newcombe_paired(both, only_a, only_b, neither, confidence)
    return {
        "test": "McNemar exact",
        "n": n,
        "rate_a": float(a.mean()) if n else math.nan,
        "rate_b": float(b.mean()) if n else math.nan,
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "neither": neither,
        "p_value": float(p),
        "difference": (only_b - only_a) / n if n else math.nan,
        "difference_lower": lo,
        "difference_upper": hi,
    }


def _newcombe_paired(both, only_a, only_b, neither, confidence):
    """Interval for rate_B - rate_A from a paired 2 x 2 table (Newcombe 1998, method 10)."""
    n = both + only_a + only_b + neither
    if n == 0:
        return -1.0, 1.0
    z = norm.ppf(0.5 + confidence / 2)
    pa, pb = (both + only_a) / n, (both + only_b) / n
    (la, ua), (lb, ub) = _wilson(both + only_a, n, z), _wilson(both + only_b, n, z)
    margins = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    phi = (both * neither - only_a * only_b) / math.sqrt(margins) if margins else 0.0
    # theta = pa - pb: its lower and upper distances, then B - A = -theta
    down = math.sqrt(max((pa - la) ** 2 - 2 * phi * (pa - la) * (ub - pb) + (ub - pb) ** 2, 0))
    up = math.sqrt(max((ua - pa) ** 2 - 2 * phi * (ua - pa) * (pb - lb) + (pb - lb) ** 2, 0))
    theta = pa - pb
    return max(-1.0, -(theta + up)), min(1.0, -(theta - down))


def _wilson(k, n, z):
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def fisher(a: np.ndarray, b: np.ndarray, confidence: float = 0.95) -> dict:
    """Unpaired comparison of two boolean outcome vectors (different scenarios)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    ka, na, kb, nb = int(a.sum()), len(a), int(b.sum()), len(b)
    p = fisher_exact([[ka, na - ka], [kb, nb - kb]]).pvalue
    z = norm.ppf(0.5 + confidence / 2)
    (la, ua), (lb, ub) = _wilson(ka, na, z), _wilson(kb, nb, z)
    pa, pb = ka / max(na, 1), kb / max(nb, 1)
    diff = pb - pa
    return {
        "test": "Fisher exact",
        "n_a": na,
        "n_b": nb,
        "rate_a": pa,
        "rate_b": pb,
        "p_value": float(p),
        "difference": diff,
        "difference_lower": diff - math.sqrt((pb - lb) ** 2 + (ua - pa) ** 2),
        "difference_upper": diff + math.sqrt((ub - pb) ** 2 + (pa - la) ** 2),
    }


def _vane_groups(a: pd.DataFrame, b: pd.DataFrame):
    """Per scenario, from the side that flies the vane (B first): whether its vane stuck
    before the run ended, and its stuck-vane rate where the campaign varies it (None
    where the folders have no vane columns)."""
    for df in (b, a):
        if "vane_stuck_at_s" in df:
            stuck = df["vane_stuck_at_s"].to_numpy() < df["end_time_s"].to_numpy()
            fault = pd.Series(np.where(stuck, "vane stuck during the run", "vane sound"))
            rate = df["vane_stuck_rate_per_h"]
            if rate.nunique() < 2:
                return fault, None
            return fault, pd.Series([f"{r:g} stuck vanes per hour" for r in rate])
    return None, None


def compare(dir_a, dir_b, out, unpaired: bool = False, sector_deg: float = 45.0) -> dict:
    """Compare two finished results folders; writes compare.json, summary.md and a rose
    figure into ``out`` and returns the comparison."""
    dir_a, dir_b, out = Path(dir_a), Path(dir_b), Path(out)
    ma, a = _load(dir_a)
    mb, b = _load(dir_b)
    why = _why_not_paired(ma, a, mb, b)
    if why is not None and not unpaired:
        raise InputError(
            COMMAND_LINE,
            "DIR_B",
            f"{dir_b} is not paired with {dir_a}: {why}; use --unpaired for a two-sample test",
        )
    paired = why is None and not unpaired
    test = mcnemar if paired else fisher
    overall = {name: test(a["outcome"] == o, b["outcome"] == o) for name, o in METRICS.items()}
    groups = []
    if paired:
        by = [("sector", pd.Series(sectors(a["wind_from_deg"], sector_deg)))]
        by += list(zip(("vane", "vane rate"), _vane_groups(a, b), strict=True))
        for name, labels in by:
            if labels is None:
                continue
            for g in sorted(set(labels)):
                m = (labels == g).to_numpy()
                tests = {
                    k: test(a["outcome"][m] == o, b["outcome"][m] == o) for k, o in METRICS.items()
                }
                label = f"wind from {g:03.0f}" if name == "sector" else g
                groups.append({"group": label, "by": name, **tests})
    result = {
        "a": {"folder": str(dir_a), "label": _label(dir_a, ma)},
        "b": {"folder": str(dir_b), "label": _label(dir_b, mb)},
        "paired": paired,
        "why_unpaired": why,
        "sector_deg": sector_deg,
        "overall": overall,
        "groups": groups,
    }
    _write(result, a, b, out)
    return result


def _pct(x) -> str:
    return f"{100 * x:.1f} %"


def markdown(r: dict) -> str:
    lines = [
        "# sailverify compare",
        "",
        f"A: {r['a']['label']}  ",
        f"B: {r['b']['label']}  ",
        "paired by scenario (same campaign and seed): McNemar's exact test, Newcombe's interval"
        if r["paired"]
        else f"unpaired ({r['why_unpaired'] or '--unpaired'}): Fisher's exact test, "
        "Newcombe's interval",
        "",
        "| | A | B | B - A [95 % interval] | discordant (A only / B only) | p |",
        "|---|---|---|---|---|---|",
    ]

    def row(name, t):
        disc = f"{t['only_a']} / {t['only_b']}" if "only_a" in t else "-"
        return (
            f"| {name} | {_pct(t['rate_a'])} | {_pct(t['rate_b'])} | "
            f"{100 * t['difference']:+.1f} [{100 * t['difference_lower']:+.1f}, "
            f"{100 * t['difference_upper']:+.1f}] pt | {disc} | {t['p_value']:.3g} |"
        )

    for name, t in r["overall"].items():
        lines.append(row(name, t))
    titles = {"sector": "wind sector", "vane": "vane fault", "vane rate": "vane fault rate"}

    def brief(t):
        return (
            f"{_pct(t['rate_a'])} | {_pct(t['rate_b'])} | {100 * t['difference']:+.1f} "
            f"[{100 * t['difference_lower']:+.1f}, {100 * t['difference_upper']:+.1f}] | "
            f"{t['p_value']:.3g}"
        )

    for by, title in titles.items():
        rows = [g for g in r["groups"] if g["by"] == by]
        if rows:
            lines += ["", f"## By {title}", ""]
            lines += [
                "| group | n | arrival A | B | B - A [95 %] pt | p "
                "| collision A | B | B - A [95 %] pt | p |",
                "|---|---|---|---|---|---|---|---|---|---|",
            ]
            lines += [
                f"| {g['group']} | {g['arrival']['n']} | {brief(g['arrival'])} | "
                f"{brief(g['collision'])} |"
                for g in rows
            ]
    return "\n".join(lines) + "\n"


def _write(result: dict, a: pd.DataFrame, b: pd.DataFrame, out: Path) -> None:
    from reports.figures import compare_rose, save_figure
    from verify.atomic import atomic_path

    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "compare.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2))
    with atomic_path(out / "summary.md") as tmp:
        tmp.write_text(markdown(result))
    width = result["sector_deg"]
    rates = []
    for df in (a, b):
        sec = sectors(df["wind_from_deg"], width)
        ok = (df["outcome"] == "reached").to_numpy()
        rates.append({float(s): float(ok[sec == s].mean()) for s in sorted(set(sec))})
    fig = compare_rose(rates, [result["a"]["label"], result["b"]["label"]], width)
    with atomic_path(out / "rose.png") as tmp:
        save_figure(fig, out / "rose.png", tmp)
