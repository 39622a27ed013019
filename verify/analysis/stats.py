"""Robustness statistics of a results folder: outcome rates with exact bounds, per-site
attribution and verdicts. Reads only the folder (manifest, scenarios, tracks).

Rates carry exact Clopper-Pearson bounds (two-sided, 95 % by default): for k events in n
trials, the lower bound is the alpha/2 quantile of Beta(k, n - k + 1) and the upper bound
the 1 - alpha/2 quantile of Beta(k + 1, n - k) (0 and 1 at the ends).

Attribution of a failure to a site (documented rule):

* a collision or an escape belongs to the site the boat was in when it happened (its
  nearest reference point at the end);
* a timeout belongs to the site where the boat spent most of its last stretch: the track
  samples of the last ``last_stretch_s`` seconds before the horizon (ties: lowest index);
* a numerical failure belongs to no site (it is a fault of the simulation, reported
  campaign-wide).

A site's failure rate is its attributed failures over the scenarios that entered it
(spent any time in its cell). Verdict: ``unsafe`` when any collision is attributed to it
or the lower bound of its failure rate is above the threshold, ``marginal`` when only the
upper bound is, ``untested`` when no scenario entered it (its bounds are 0 and 1: nothing
is known of it), ``ok`` otherwise.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy.stats import beta

from verify.engine.causes import CAUSES

FAILURES = ("collision", "escaped", "timeout", "numerical")
DEFAULTS = {"threshold": 0.01, "confidence": 0.95, "sector_deg": 30.0, "last_stretch_s": 600.0}


def clopper_pearson(k, n, confidence: float = 0.95):
    """Exact two-sided bounds (lo, hi) for k successes in n trials; arrays broadcast."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    a = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, beta.ppf(a / 2, k, n - k + 1), 0.0)
        hi = np.where(k < n, beta.ppf(1 - a / 2, k + 1, n - k), 1.0)
    empty = n == 0
    return np.where(empty, 0.0, lo), np.where(empty, 1.0, hi)


def rate_table(outcomes: pd.Series, confidence: float, names=("reached", *FAILURES)):
    """Count, rate and bounds of each outcome in a Series of outcome names."""
    n = len(outcomes)
    counts = outcomes.value_counts()
    k = np.array([int(counts.get(o, 0)) for o in names])
    lo, hi = clopper_pearson(k, n, confidence)
    return pd.DataFrame(
        {
            "outcome": list(names),
            "count": k,
            "n": n,
            "rate": k / max(n, 1),
            "lower": lo,
            "upper": hi,
        }
    )


def sectors(wind_from_deg, width: float):
    """Wind sector of each direction: the sector's start bearing, sectors centred on 0."""
    return (np.floor(((np.asarray(wind_from_deg) + width / 2) % 360.0) / width) * width) % 360.0


def attribute(
    df: pd.DataFrame, tracks: pd.DataFrame, horizon_s: float, last_stretch_s: float, last=None
):
    """Site index each failed scenario's failure belongs to (-1: none or not a failure).

    A timeout belongs to the site it spent most of its last ``last_stretch_s`` in, before
    its own horizon (the column horizon_s; ``horizon_s`` for folders without it): from
    ``last`` ({id: site}, the folder's aggregates) when given, else from ``tracks``."""
    from verify.engine.aggregates import last_stretch_sites

    site = np.full(len(df), -1, dtype=np.int64)
    at_end = df["outcome"].isin(["collision", "escaped"]).to_numpy()
    site[at_end] = df["end_site"].to_numpy()[at_end]
    timeout = (df["outcome"] == "timeout").to_numpy()
    if timeout.any() and (last is not None or not tracks.empty):
        ids = df.loc[timeout, "scenario_id"]
        if last is None:
            ends = df.loc[timeout, "horizon_s"] if "horizon_s" in df else horizon_s
            ends = np.broadcast_to(np.asarray(ends, float), (len(ids),))
            last = last_stretch_sites(
                tracks["scenario_id"], tracks["t_s"], tracks["site"], ids, ends, last_stretch_s
            )
        mapped = ids.map(last)
        # a timeout with no track in its last stretch falls back to its end site
        fallback = df.loc[timeout, "end_site"]
        site[timeout] = np.where(mapped.isna(), fallback, mapped).astype(np.int64)
    return site


def _causes(df) -> np.ndarray:
    """The failure cause of each row ('' for arrivals); folders from before causes: ''."""
    if "cause" not in df:
        return np.full(len(df), "", dtype=object)
    return df["cause"].fillna("").to_numpy()


def cause_counts(df) -> dict:
    """How many failures each cause explains, in the order of `CAUSES`."""
    cause = _causes(df)
    return {c: int((cause == c).sum()) for c in CAUSES}


class SiteTime(NamedTuple):
    """What the statistics need of the scenarios' time in each site (the columns
    ``time_in_site_<i>_s``: most of a table, 155 of its 200 columns on Brest)."""

    spent: np.ndarray  # [scenarios, sites] bool: spent any time in the site's cell
    median_s: np.ndarray  # [sites] median time of the scenarios that spent any there (0: none)


def site_time(parts, ids, n_sites) -> SiteTime:
    """`SiteTime` from DataFrames of scenario_id and the time-in-site columns (a folder's
    parts, read one at a time, or the whole table), rows in the order of ``ids`` (sorted)."""
    spent = np.zeros((len(ids), n_sites), bool)
    times = [[] for _ in range(n_sites)]
    for part in parts:
        at = np.searchsorted(ids, part["scenario_id"].to_numpy())
        for i in range(n_sites):  # a column at a time: no float copy of the whole table
            col = f"time_in_site_{i}_s"
            if col not in part:
                continue
            t = part[col].to_numpy()
            spent[at, i] = t > 0
            times[i].append(t[t > 0].astype(float))
    median = [np.median(np.concatenate(t)) if sum(map(len, t)) else 0.0 for t in times]
    return SiteTime(spent, np.array(median, float))


def visits(spent, owner, n_sites) -> np.ndarray:
    """[scenarios, sites] bool: the scenario entered the site (spent time in its cell, or
    a failure attributed there: a boat can end in a cell its controller never switched to,
    the site margin's hysteresis, and a failure there still counts it as entered)."""
    return spent | (owner[:, None] == np.arange(n_sites))


def _per_site(owner, selected, n_sites) -> np.ndarray:
    """How many of the ``selected`` scenarios are attributed to each site."""
    return np.bincount(owner[selected & (owner >= 0)], minlength=n_sites)[:n_sites]


def _verdict(entered: int, collisions: int, lo: float, hi: float, threshold: float) -> str:
    if collisions > 0 or lo > threshold:
        return "unsafe"
    if entered == 0:
        return "untested"
    return "marginal" if hi > threshold else "ok"


def site_table(df, tracks, names, settings, switches=None, last=None, times=None):
    """Per-site statistics and verdicts (one row per site, in order), and each scenario's
    site (`attribute`). ``switches``: heading switches per site, ``last``: the timeouts'
    last-stretch sites (both from the folder's aggregates), else counted from ``tracks``;
    ``times``: the `SiteTime` of ``df``'s rows, else from its own time-in-site columns."""
    conf, thr = settings["confidence"], settings["threshold"]
    n_sites = len(names)
    if times is None:
        times = site_time([df], df["scenario_id"].to_numpy(), n_sites)
    owner = attribute(df, tracks, settings["horizon_s"], settings["last_stretch_s"], last)
    if switches is None:
        switches = _switches_by_site(tracks, n_sites)
    cause = _causes(df)
    outcome = df["outcome"].to_numpy()
    every = np.ones(len(df), bool)
    entered = visits(times.spent, owner, n_sites).sum(axis=0)
    failures = _per_site(owner, every, n_sites)
    by = {o: _per_site(owner, outcome == o, n_sites) for o in ("collision", "escaped", "timeout")}
    by_cause = {c: _per_site(owner, cause == c, n_sites) for c in CAUSES}
    lo, hi = clopper_pearson(failures, entered, conf)
    rows = []
    for i, name in enumerate(names):
        n, k, collisions = int(entered[i]), int(failures[i]), int(by["collision"][i])
        verdict = _verdict(n, collisions, lo[i], hi[i], thr)
        rows.append(
            {
                "site": i,
                "name": name,
                "entered": n,
                "failures": k,
                "collisions": collisions,
                "escapes": int(by["escaped"][i]),
                "timeouts": int(by["timeout"][i]),
                "failure_rate": k / n if n else 0.0,
                "failure_lower": float(lo[i]),
                "failure_upper": float(hi[i]),
                # 0 for a site entered only by a failure attributed there (no time in it)
                "median_time_s": float(times.median_s[i]),
                "heading_switches_per_entry": switches[i] / n if n else 0.0,
                "verdict": verdict,
                **{f"cause_{c}": int(by_cause[c][i]) for c in CAUSES},
            }
        )
    return pd.DataFrame(rows), owner


def _switches_by_site(tracks: pd.DataFrame, n_sites: int) -> np.ndarray:
    """Heading switches seen in the tracks, per site (folders without aggregates)."""
    from verify.engine.aggregates import switches_by_site

    if tracks.empty:
        return np.zeros(n_sites)
    return switches_by_site(
        tracks["scenario_id"], tracks["t_s"], tracks["site"], tracks["heading_idx"], n_sites
    )


def sector_matrix(df, owner, n_sites, width, confidence, spent):
    """Failure rate per (site, wind sector): failures attributed there over entries there
    (``spent``: `SiteTime.spent` of ``df``'s rows)."""
    sec = sectors(df["wind_from_deg"], width)
    visited = visits(spent, owner, n_sites)
    rows = []
    for s in np.arange(0.0, 360.0, width):
        in_sec = sec == s
        entered = visited[in_sec].sum(axis=0)
        failures = _per_site(owner, in_sec, n_sites)
        lo, hi = clopper_pearson(failures, entered, confidence)
        for i in range(n_sites):
            n, k = int(entered[i]), int(failures[i])
            rows.append(
                {
                    "site": i,
                    "sector_deg": s,
                    "entered": n,
                    "failures": k,
                    "failure_rate": k / n if n else math.nan,
                    "failure_lower": float(lo[i]),
                    "failure_upper": float(hi[i]),
                }
            )
    return pd.DataFrame(rows)


def settings_from(manifest: dict, overrides=None) -> dict:
    """Thresholds: defaults, then the campaign's [report] table, then overrides."""
    s = dict(DEFAULTS)
    s.update(manifest["campaign"].get("report", {}))
    s.update(overrides or {})
    s["horizon_s"] = manifest["campaign"]["horizon_s"]
    return s


class Loaded(NamedTuple):
    """What a report reads of a results folder, read once for the statistics and the
    figures: the manifest, the scenario table, the aggregates (None: an older folder) and
    the time in each site."""

    manifest: dict
    scenarios: pd.DataFrame  # every column but the time in each site
    aggregates: dict | None
    site_time: SiteTime


def load(folder) -> Loaded:
    """The folder's `Loaded`; refuses a damaged or unfinished folder (exit 2). The time in
    each site is read a part at a time into `SiteTime` (a million Brest scenarios: 3.5 GB
    as one table)."""
    import pyarrow.parquet as pq

    from verify.engine.aggregates import read_aggregates
    from verify.engine.results import SCENARIOS, check_folder, read_scenarios, scenario_parts

    manifest = check_folder(folder)
    first = min((Path(folder) / SCENARIOS).glob("part-*.parquet"))
    names = pq.read_schema(first).names
    timed = [c for c in names if c.startswith("time_in_site_")]
    df = read_scenarios(folder, columns=[c for c in names if c not in timed])
    n_sites = len(manifest["mission"]["sites"])
    ids = df["scenario_id"].to_numpy()
    times = site_time(scenario_parts(folder, ["scenario_id", *timed]), ids, n_sites)
    return Loaded(manifest, df, read_aggregates(folder, manifest), times)


def analyze(folder, overrides=None, loaded: Loaded | None = None) -> dict:
    """Statistics of a finished results folder (``loaded``: its `load`, when at hand);
    writes sites.parquet, summary.json and summary.md there (atomically) and returns the
    summary."""
    import json

    from verify.atomic import atomic_path
    from verify.engine.results import read_tracks, record_aggregates

    folder = Path(folder)
    manifest, df, agg, times = loaded or load(folder)
    s = settings_from(manifest, overrides)
    names = manifest["mission"]["sites"]
    switches, last, tracks = None, None, pd.DataFrame()
    if agg is not None:
        switches = agg["switches"]
        if agg["last_stretch_s"] == s["last_stretch_s"]:
            last = agg["last_stretch"]
    if last is None:  # an older folder, or another last stretch: the timeouts' tracks
        tracks = read_tracks(folder, df.loc[df["outcome"] == "timeout", "scenario_id"])
    sites, owner = site_table(df, tracks, names, s, switches, last, times)
    matrix = sector_matrix(df, owner, len(names), s["sector_deg"], s["confidence"], times.spent)
    overall = rate_table(df["outcome"], s["confidence"])
    sec = sectors(df["wind_from_deg"], s["sector_deg"])
    by_sector = []
    for c in np.arange(0.0, 360.0, s["sector_deg"]):
        t = rate_table(df.loc[sec == c, "outcome"], s["confidence"]).set_index("outcome")
        r = t.loc["reached"]
        outcomes = {
            o: {
                "count": int(v["count"]),
                "rate": float(v["rate"]),
                "lower": float(v["lower"]),
                "upper": float(v["upper"]),
            }
            for o, v in t.iterrows()
        }
        by_sector.append(
            {
                "sector_deg": float(c),
                "n": int(r["n"]),
                "reached": int(r["count"]),
                "rate": float(r["rate"]),
                "lower": float(r["lower"]),
                "upper": float(r["upper"]),
                "outcomes": outcomes,
            }
        )
    unsafe = sites.loc[sites["verdict"] == "unsafe", "name"].tolist()
    marginal = sites.loc[sites["verdict"] == "marginal", "name"].tolist()
    untested = sites.loc[sites["verdict"] == "untested", "name"].tolist()
    summary = {
        "campaign": manifest["campaign"]["name"],
        "campaign_sha256": manifest["campaign"]["sha256"],
        "mission": manifest["mission"]["name"],
        "mission_sha256": manifest["mission"]["sha256"],
        "scenarios": int(len(df)),
        "settings": {k: s[k] for k in ("threshold", "confidence", "sector_deg", "last_stretch_s")},
        "verdict": "unsafe" if unsafe else ("marginal" if marginal else "ok"),
        "unsafe_sites": unsafe,
        "marginal_sites": marginal,
        "untested_sites": untested,
        "outcomes": {
            r.outcome: {
                "count": int(r.count),
                "rate": float(r.rate),
                "lower": float(r.lower),
                "upper": float(r.upper),
            }
            for r in overall.itertuples()
        },
        "causes": cause_counts(df),
        "success_by_sector": by_sector,
        "sites": json.loads(sites.to_json(orient="records")),
        "clearance_m": {
            q: float(df["min_clearance_m"].quantile(float(q))) for q in ("0.01", "0.05", "0.5")
        },
    }
    if "sequential" in manifest:  # its size was chosen by looking: anytime-valid bounds
        from verify.rare.sequential import anytime_outcomes

        alpha = 1.0 - s["confidence"]
        summary["outcomes"] = anytime_outcomes(summary["outcomes"], len(df), alpha)
        summary["sequential"] = manifest["sequential"]
    if (folder / "estimate.json").exists():  # `sailverify estimate --out` this folder
        summary["estimate"] = json.loads((folder / "estimate.json").read_text())
    with atomic_path(folder / "sites.parquet") as tmp:
        sites.to_parquet(tmp, index=False)
    with atomic_path(folder / "site_sectors.parquet") as tmp:
        matrix.to_parquet(tmp, index=False)
    with atomic_path(folder / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    with atomic_path(folder / "summary.md") as tmp:
        tmp.write_text(summary_markdown(summary))
    record_aggregates(folder)
    return summary


def summary_markdown(s: dict) -> str:
    """A short Markdown summary that fits a CI job summary."""
    pct = lambda r: f"{100 * r['rate']:.1f} % [{100 * r['lower']:.1f}, {100 * r['upper']:.1f}]"  # noqa: E731
    lines = [
        f"## sailverify: {s['mission']} ({s['scenarios']} scenarios): **{s['verdict'].upper()}**",
        "",
        "| outcome | count | rate [95 % bounds] |",
        "|---|---:|---:|",
    ]
    lines += [f"| {o} | {r['count']} | {pct(r)} |" for o, r in s["outcomes"].items()]
    if "estimate" in s:
        e = s["estimate"]
        lines += [
            "",
            f"{e.get('title', 'Importance-sampling estimate')} of the {e['property']} failure "
            "probability: "
            f"{e['estimate']:.3g} [{e['lower']:.3g}, {e['upper']:.3g}] from {e['simulated']} "
            "scenarios (`sailverify estimate`)",
        ]
    lines += [
        "",
        "| site | verdict | entered | failures | failure rate [bounds] |",
        "|---|---|---:|---:|---:|",
    ]
    for site in s["sites"]:
        r = {
            "rate": site["failure_rate"],
            "lower": site["failure_lower"],
            "upper": site["failure_upper"],
        }
        lines.append(
            f"| {site['name']} | {site['verdict']} | {site['entered']} | "
            f"{site['failures']} | {pct(r) if site['entered'] else '-'} |"
        )
    lines.append("")
    return "\n".join(lines)
