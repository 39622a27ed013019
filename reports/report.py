"""The HTML report of a results folder: verdict first, then the figures, then the settings.

Reads only files of the folder (manifest.json, summary.json, sites.parquet,
site_sectors.parquet, scenarios/, tracks/, mission/); writes ``report/index.html`` and
its PNG figures beside it, so the page opens offline from the folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.colors import LogNorm, Normalize  # noqa: E402

from reports.figures import _features, mission_map, save_figure  # noqa: E402

KIND_COLOURS = {
    "collision": "red",
    "escaped": "darkorange",
    "timeout": "purple",
    "numerical": "black",
    "reached": "green",
}


def _tracks(folder: Path, ids=None) -> pd.DataFrame:
    from verify.engine.results import read_tracks

    return read_tracks(folder, ids, columns=["scenario_id", "t_s", "x_m", "y_m", "site"])


def coverage(folder, agg):
    """Boat-time per cell of the fixed grid, from the folder's aggregates ``agg`` (every
    scenario, whatever tracks were kept); None (a folder from before them): its tracks,
    all kept."""
    fig = mission_map(folder / "mission", title="Coverage: where the boats sailed (all scenarios)")
    ax = fig.axes[0]
    if agg is not None:
        h = agg["coverage"]
        xe, ye = (e / 1000 for e in agg["edges"])
        label = "boat-time per cell (s, log)"
    else:
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        tracks = _tracks(folder)
        h, xe, ye = np.histogram2d(
            tracks["x_m"] / 1000, tracks["y_m"] / 1000, bins=160, range=[[x0, x1], [y0, y1]]
        )
        h = h.T
        label = "track samples per cell (log)"
    h = np.ma.masked_equal(h, 0)
    low = float(h.min()) if h.count() else 1.0
    mesh = ax.pcolormesh(
        xe,
        ye,
        h,
        norm=LogNorm(vmin=low, vmax=max(float(h.max()) if h.count() else 0.0, 2 * low)),
        cmap="viridis",
        alpha=0.85,
        zorder=2,
        shading="auto",
    )
    fig.colorbar(mesh, ax=ax, shrink=0.7, label=label)
    return fig


def failures(folder, df, agg):
    """Where failures ended, over where the failing boats spent their time (aggregates)."""
    fig = mission_map(folder / "mission", title="Where failures ended, by kind")
    ax = fig.axes[0]
    if agg is not None and agg["coverage_failed"].any():
        h = np.ma.masked_equal(agg["coverage_failed"], 0)
        xe, ye = (e / 1000 for e in agg["edges"])
        mesh = ax.pcolormesh(
            xe, ye, h, norm=LogNorm(), cmap="Greys", alpha=0.5, zorder=2, shading="auto"
        )
        fig.colorbar(mesh, ax=ax, shrink=0.7, label="failing boats' time per cell (s, log)")
    for kind in ("collision", "escaped", "timeout", "numerical"):
        sel = df[df["outcome"] == kind]
        if len(sel):
            ax.scatter(
                sel["end_x_m"] / 1000,
                sel["end_y_m"] / 1000,
                s=8,
                color=KIND_COLOURS[kind],
                alpha=0.6,
                zorder=9,
                label=f"{kind} ({len(sel)})",
            )
    ax.legend(loc="upper left", fontsize=9, framealpha=0.9)
    return fig


def site_safety(folder, sites, threshold):
    unsafe = sites.loc[sites["verdict"] == "unsafe", "name"].tolist()
    fig = mission_map(
        folder / "mission",
        highlight=unsafe,
        title="Site safety: failure rate of each cell (unsafe outlined red)",
    )
    ax = fig.axes[0]
    cmap, norm = plt.get_cmap("Reds"), Normalize(0.0, max(0.05, sites["failure_rate"].max()))
    cells = {p["name"]: g for g, p in _features(folder / "mission" / "cells.geojson")}
    import shapely

    minx, miny, maxx, maxy = shapely.union_all(list(cells.values())).bounds
    band = 0.2 * (maxy - miny)
    bands = (shapely.box(minx, maxy - band, maxx, maxy), shapely.box(minx, miny, maxx, miny + band))
    for row in sites.itertuples():
        g = cells[row.name]
        # labels of neighbouring cells alternate between a top and a bottom band
        part = g.intersection(bands[row.site % 2])
        anchor = (part if not part.is_empty else g).representative_point()
        for poly in getattr(g, "geoms", [g]):
            x, y = poly.exterior.xy
            ax.fill(
                np.asarray(x) / 1000,
                np.asarray(y) / 1000,
                color=cmap(norm(row.failure_rate)),
                alpha=0.45,
                zorder=1.5,
                lw=0,
            )
        ax.text(
            anchor.x / 1000,
            anchor.y / 1000,
            f"{row.name}: {row.verdict}\n{100 * row.failure_rate:.1f} % "
            f"[{100 * row.failure_lower:.1f}, {100 * row.failure_upper:.1f}]",
            ha="center",
            va="center",
            fontsize=8,
            zorder=12,
            color="darkred" if row.verdict == "unsafe" else "black",
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.5", alpha=0.85),
        )
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.7, label=f"failure rate (threshold {threshold:.0%})")
    return fig


def success_polar(summary):
    rows = summary["success_by_sector"]
    width = summary["settings"]["sector_deg"]
    theta = np.deg2rad([r["sector_deg"] for r in rows] + [rows[0]["sector_deg"]])
    rate = [r["rate"] for r in rows] + [rows[0]["rate"]]
    lo = [r["lower"] for r in rows] + [rows[0]["lower"]]
    hi = [r["upper"] for r in rows] + [rows[0]["upper"]]
    fig = plt.figure(figsize=(7, 7))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    ax.fill_between(theta, lo, hi, color="tab:blue", alpha=0.25, label="95 % bounds")
    ax.plot(theta, rate, "-o", color="tab:blue", label="reached the target")
    ax.set_ylim(0, 1)
    ax.set_title(f"Success rate against the wind's FROM direction ({width:g} deg sectors)", pad=20)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.15), ncol=2, frameon=False)
    return fig


def sector_matrix(matrix, sites, threshold):
    names = sites["name"].tolist()
    secs = sorted(matrix["sector_deg"].unique())
    m = matrix.pivot(index="site", columns="sector_deg", values="failure_rate")
    lower = matrix.pivot(index="site", columns="sector_deg", values="failure_lower")
    fig, ax = plt.subplots(figsize=(11, 1.2 + 0.55 * len(names)))
    im = ax.imshow(m.to_numpy(dtype=float), cmap="Reds", vmin=0, vmax=1, aspect="auto")
    for (i, j), v in np.ndenumerate(m.to_numpy(dtype=float)):
        if np.isfinite(v):
            bad = lower.to_numpy()[i, j] > threshold
            ax.text(
                j,
                i,
                f"{100 * v:.0f}{' !' if bad else ''}",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if v > 0.5 else "black",
                fontweight="bold" if bad else "normal",
            )
    ax.set_xticks(range(len(secs)), [f"{s:g}" for s in secs])
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("wind FROM sector centre (deg)")
    ax.set_title("Failure rate (%) of each site by wind sector; ! = lower bound above threshold")
    fig.colorbar(im, ax=ax, label="failure rate")
    fig.tight_layout()
    return fig


def distributions(df, margin):
    fair = "ideal_time_s" in df  # folders from before the ideal time have two panels
    fig, axes = plt.subplots(1, 3 if fair else 2, figsize=(16 if fair else 12, 4.5))
    a, b = axes[0], axes[1]
    clear = df["min_clearance_m"].clip(lower=-10)
    a.hist(clear, bins=60, color="tab:blue")
    a.axvline(margin, color="red", ls="--", label=f"hull margin {margin:g} m")
    a.set_xlabel("minimum clearance to land (m)")
    a.set_ylabel("scenarios")
    a.set_yscale("log")
    a.legend()
    reached = df.loc[df["outcome"] == "reached", "end_time_s"] / 60
    b.hist(reached, bins=40, color="tab:green")
    b.set_xlabel("time to target (min), scenarios that reached it")
    b.set_ylabel("scenarios")
    a.set_title("Closest approach to land")
    b.set_title(f"Time to target ({len(reached)} arrivals)")
    if fair:
        c = axes[2]
        arrived = df[df["outcome"] == "reached"]
        ratio = (arrived["end_time_s"] / arrived["ideal_time_s"]).replace(np.inf, np.nan)
        c.hist(ratio.dropna(), bins=40, color="tab:olive")
        allowed = (df.get("horizon_s", np.nan) / df["ideal_time_s"]).replace(np.inf, np.nan)
        if allowed.notna().any():
            c.axvline(allowed.median(), color="red", ls="--", label="horizon (median)")
            c.legend()
        c.set_xlabel("arrival time / ideal time (perfect tacking at the polar's best)")
        c.set_ylabel("scenarios")
        c.set_title("Arrival time over ideal time")
    fig.tight_layout()
    return fig


def worst_tracks(folder, df, n=3):
    fail = df[df["outcome"] != "reached"]
    low = fail.nsmallest(n, "min_clearance_m")
    stuck = fail[fail["outcome"] == "timeout"].nlargest(n, "heading_switches")
    picks = pd.concat([low, stuck]).drop_duplicates("scenario_id")
    tracks = _tracks(folder, picks["scenario_id"])
    fig = mission_map(
        folder / "mission", title="Worst failures (replay: sailverify replay DIR --scenario ID)"
    )
    ax = fig.axes[0]
    for k, row in enumerate(picks.itertuples()):
        t = tracks[tracks["scenario_id"] == row.scenario_id].sort_values("t_s")
        colour = plt.get_cmap("tab10")(k)
        ax.plot(
            t["x_m"] / 1000,
            t["y_m"] / 1000,
            "-",
            color=colour,
            lw=1.5,
            zorder=10,
            label=f"#{row.scenario_id}: {row.outcome}, wind from {row.wind_from_deg:.0f}, "
            f"min clearance {row.min_clearance_m:.0f} m",
        )
        ax.plot(row.end_x_m / 1000, row.end_y_m / 1000, "X", color=colour, ms=9, zorder=11)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    return fig, picks


TEMPLATE = Path(__file__).with_name("report.html.j2")  # the page, a Jinja2 template


def write_report(folder, overrides=None) -> tuple[dict, Path]:
    """Statistics (`verify.analysis.stats.analyze`), then the report, of a finished
    results folder, reading it once; returns the summary and the page."""
    from verify.analysis.stats import analyze, load

    loaded = load(folder)
    summary = analyze(folder, overrides, loaded)
    return summary, build(folder, loaded)


def build(folder, loaded=None) -> Path:
    """Write the report of ``folder`` (after `verify.analysis.stats.analyze`; ``loaded``:
    the folder's `verify.analysis.stats.load`, when at hand); returns the page."""
    import jinja2

    from verify.analysis.stats import load

    folder = Path(folder)
    out = folder / "report"
    out.mkdir(exist_ok=True)
    manifest, df, agg, _ = loaded or load(folder)
    summary = json.loads((folder / "summary.json").read_text())
    mission = json.loads((folder / "mission" / "mission.json").read_text())
    sites = pd.read_parquet(folder / "sites.parquet")
    matrix = pd.read_parquet(folder / "site_sectors.parquet")
    threshold = summary["settings"]["threshold"]
    worst_fig, worst = worst_tracks(folder, df)
    figures = [
        ("site_safety.png", "Site safety map", site_safety(folder, sites, threshold)),
        ("coverage.png", "Coverage heatmap", coverage(folder, agg)),
        ("failures.png", "Failure heatmap", failures(folder, df, agg)),
        ("success_polar.png", "Success rate against wind direction", success_polar(summary)),
        (
            "site_sectors.png",
            "Site x wind-sector failure rates",
            sector_matrix(matrix, sites, threshold),
        ),
        (
            "distributions.png",
            "Clearance, time to target, and time over the ideal time",
            distributions(df, mission["hull_margin_m"]),
        ),
        ("worst_tracks.png", "Worst failure tracks", worst_fig),
    ]
    for name, _, fig in figures:
        tmp = out / f".{name}.tmp"  # whole files only, as everywhere in the folder
        save_figure(fig, out / name, tmp)
        tmp.replace(out / name)
    html = (
        jinja2.Environment(autoescape=True)
        .from_string(TEMPLATE.read_text())
        .render(
            s=summary,
            campaign=manifest["campaign"],
            versions=manifest["versions"],
            timings=manifest["timings"],
            worst=worst.to_dict("records"),
            figures=[{"file": n, "title": t} for n, t, _ in figures],
        )
    )
    index = out / "index.html"
    tmp = out / ".index.html.tmp"
    tmp.write_text(html)
    tmp.replace(index)
    return index
