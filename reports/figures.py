"""Figures, from result tables only (matplotlib, no GUI backend)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def polar_figure(table, no_go_deg: float, wind_speed: float, title: str | None = None):
    """A sailor's polar: true wind angle around (wind from the top), boat speed outward.

    ``table`` has columns ``twa_deg`` and ``speed_mps`` (NaN where the boat cannot hold
    the course); both tacks are drawn, the no-go cone is shaded and the best upwind and
    downwind VMG angles are marked. Returns the matplotlib Figure.
    """
    twa = np.asarray(table["twa_deg"], dtype=float)
    speed = np.asarray(table["speed_mps"], dtype=float)
    vmg = speed * np.cos(np.deg2rad(twa))
    fig = plt.figure(figsize=(7.5, 7.5))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    for sign, label in ((1, "steady speed through the water"), (-1, None)):
        ax.plot(sign * np.deg2rad(twa), speed, "-o", color="tab:blue", ms=3, lw=1.8, label=label)
    vmax = float(np.nanmax(speed)) if np.isfinite(speed).any() else 1.0
    cone = np.deg2rad(np.linspace(-no_go_deg, no_go_deg, 50))
    ax.fill_between(
        cone,
        0,
        1.08 * vmax,
        color="tab:red",
        alpha=0.15,
        lw=0,
        label=f"no-go zone: \N{PLUS-MINUS SIGN}{no_go_deg:.1f} deg",
    )
    if np.isfinite(vmg).any():
        marks = (
            (int(np.nanargmax(vmg)), "best upwind VMG", "D"),
            (int(np.nanargmin(vmg)), "best downwind VMG", "s"),
        )
        for idx, name, marker in marks:
            for sign in (1, -1):
                ax.plot(
                    sign * math.radians(twa[idx]),
                    speed[idx],
                    marker,
                    color="tab:orange",
                    ms=8,
                    label=f"{name}: {twa[idx]:.0f} deg" if sign == 1 else None,
                )
    ax.set_ylim(0, 1.1 * vmax)
    ax.set_thetagrids(
        range(0, 360, 30),
        [f"{t if t <= 180 else 360 - t}\N{DEGREE SIGN}" for t in range(0, 360, 30)],
    )
    ax.set_rlabel_position(95)
    ax.text(math.radians(84), 1.02 * vmax, "m/s", color="0.3", fontsize=9, ha="center")
    ax.set_title(
        title
        or f"Polar of the boat, wind speed a = {wind_speed:g} m/s\n"
        "true wind angle around (wind from the top), speed through the water outward",
        pad=18,
        fontsize=11,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, fontsize=9, frameon=False)
    fig.tight_layout()
    return fig


def save_figure(fig, path, tmp_path=None) -> None:
    """Save a figure (format from ``path``'s suffix) to ``tmp_path`` or ``path``, then close it."""
    fmt = str(path).rsplit(".", 1)[-1].lower()
    fig.savefig(tmp_path or path, format=fmt, dpi=130, bbox_inches="tight")
    plt.close(fig)


# --- the mission map --------------------------------------------------------------------


def _features(path):
    import json
    from pathlib import Path

    from shapely.geometry import shape

    doc = json.loads(Path(path).read_text())
    return [(shape(f["geometry"]), f["properties"]) for f in doc["features"]]


WATER = "#eaf3fb"


def _fill(ax, geom, **kw):
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty:
            continue
        x, y = poly.exterior.xy
        ax.fill(np.asarray(x) / 1000, np.asarray(y) / 1000, **kw)
        for hole in poly.interiors:
            hx, hy = hole.xy
            ax.fill(np.asarray(hx) / 1000, np.asarray(hy) / 1000, color=WATER, lw=0)


def _outline(ax, geom, **kw):
    for poly in getattr(geom, "geoms", [geom]):
        if not poly.is_empty:
            x, y = poly.exterior.xy
            ax.plot(np.asarray(x) / 1000, np.asarray(y) / 1000, **kw)


def _bearing_vector(bearing_deg):
    """Unit vector (east, north) of a compass bearing, for drawing only."""
    b = math.radians(bearing_deg)
    return math.sin(b), math.cos(b)


MANY_SITES = 24  # above this, a mission map names only the highlighted sites


def mission_map(folder, highlight=(), title=None):
    """The mission as a sailor checks it, from a compiled mission folder (`write_geometry`).

    Land, operating area, Voronoi cells, reference points with their names, headings as
    numbered arrows (1 = first tried), start and target, a scale bar and a north arrow.
    Sites named in ``highlight`` are outlined in red. Axes in km of the local frame.
    """
    import json
    from pathlib import Path

    import shapely

    folder = Path(folder)
    info = json.loads((folder / "mission.json").read_text())
    land = _features(folder / "land.geojson")
    area = _features(folder / "area.geojson")[0][0]
    cells = _features(folder / "cells.geojson")
    sites = _features(folder / "sites.geojson")

    minx, miny, maxx, maxy = area.bounds
    span = max(maxx - minx, maxy - miny)
    width = 11.0
    height = min(max(width * (maxy - miny) / (maxx - minx), 4.5), 11.0) + 1.2
    fig, ax = plt.subplots(figsize=(width, height))
    ax.set_facecolor(WATER)
    for geom, _ in land:
        _fill(ax, geom, color="#d9cfb8", ec="#6b5b3e", lw=0.6, zorder=1)
    edges = shapely.union_all([g.boundary for g, _ in cells])  # each shared edge once
    for line in getattr(edges, "geoms", [edges]):
        x, y = line.xy
        ax.plot(np.asarray(x) / 1000, np.asarray(y) / 1000, color="#c0392b", lw=1.0, zorder=3)
    for geom, props in cells:
        if props["name"] in highlight:
            _outline(ax, geom, color="red", lw=2.5, zorder=4)
    _outline(ax, area, color="tab:blue", lw=1.4, ls="--", zorder=2, label="operating area")

    # A designed mission has a hundred sites or more: then each site's arrows are scaled
    # to its cell, the order of its headings is shown by shade alone (darkest first), and
    # only the highlighted sites are named (the full table is beside the map).
    many = len(sites) > MANY_SITES
    for (geom, props), (cell, _) in zip(sites, cells, strict=False):
        x, y = geom.x / 1000, geom.y / 1000
        arrow_len = 0.045 * span / 1000
        if many:
            arrow_len = min(arrow_len, 0.45 * math.sqrt(max(cell.area, 1.0)) / 1000)
        ax.plot(
            x,
            y,
            "o",
            ms=3 if many else 7,
            mfc="white",
            mec="#c0392b",
            mew=1 if many else 2,
            zorder=6,
        )
        for k, bearing in enumerate(props["headings_deg"]):
            ex, ny = _bearing_vector(bearing)
            shade = max(0.15, 1.0 - 0.35 * k)
            ax.annotate(
                "",
                xy=(x + arrow_len * ex, y + arrow_len * ny),
                xytext=(x, y),
                arrowprops=dict(
                    arrowstyle="-|>",
                    color=(0.75, 0.1, 0.1, shade),
                    lw=0.8 if many else 1.8,
                    mutation_scale=6 if many else 12,
                ),
                zorder=5,
            )
            if many:
                continue
            ax.text(
                x + 1.2 * arrow_len * ex,
                y + 1.2 * arrow_len * ny,
                str(k + 1),
                fontsize=8,
                ha="center",
                va="center",
                color="#7b1010",
                zorder=7,
                bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec="none", alpha=0.8),
            )
        if many and props["name"] not in highlight:
            continue
        # the name goes above or below the point, on the side the arrows point least
        north = np.mean([_bearing_vector(b)[1] for b in props["headings_deg"]])
        below = north >= 0.0
        ax.text(
            x,
            y + (-0.3 if below else 0.3) * arrow_len,
            props["name"],
            fontsize=9,
            ha="center",
            va="top" if below else "bottom",
            zorder=7,
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.6", alpha=0.85),
        )

    sx, sy = (v / 1000 for v in info["start"])
    ax.plot(sx, sy, "^", ms=12, color="tab:green", mec="k", zorder=8, label="start")
    if info.get("start_jitter_m"):
        ax.add_patch(
            plt.Circle(
                (sx, sy), info["start_jitter_m"] / 1000, fc="none", ec="tab:green", ls=":", zorder=8
            )
        )
    tx, ty = (v / 1000 for v in info["target"])
    ax.add_patch(
        plt.Circle((tx, ty), info["target_radius_m"] / 1000, fc="gold", ec="k", alpha=0.6, zorder=8)
    )
    ax.plot(tx, ty, "*", ms=16, color="gold", mec="k", zorder=9, label="target")
    ax.plot([], [], "o", mfc="white", mec="#c0392b", mew=2, label="reference point")
    ax.plot([], [], color="#c0392b", lw=1.0, label="Voronoi cell edge")
    ax.plot(
        [],
        [],
        color="#a02020",
        marker=">",
        label="heading (darkest tried first)" if many else "heading (1 = tried first)",
    )

    pad = 0.03 * span / 1000
    ax.set_xlim(minx / 1000 - pad, maxx / 1000 + pad)
    ax.set_ylim(miny / 1000 - pad, maxy / 1000 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")
    _scale_bar(ax, span / 1000)
    _north_arrow(ax)
    origin = info.get("origin_lonlat")
    where = (
        f"local frame around lon {origin[0]:.4f}, lat {origin[1]:.4f}"
        if origin
        else "local metric frame"
    )
    ax.set_title(title or f"{info['name']}: {len(sites)} sites ({where})", fontsize=12)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=6, fontsize=9, frameon=False)
    fig.tight_layout()
    return fig


def _scale_bar(ax, span_km):
    nice = [0.05, 0.1, 0.2, 0.25, 0.5, 1, 2, 5, 10, 20, 50]
    length = max(v for v in nice if v <= 0.25 * span_km) if span_km > 0.2 else 0.05
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    bx, by = x0 + 0.04 * (x1 - x0), y0 + 0.05 * (y1 - y0)
    ax.plot([bx, bx + length], [by, by], color="k", lw=4, solid_capstyle="butt", zorder=10)
    label = f"{length * 1000:g} m" if length < 1 else f"{length:g} km"
    ax.text(
        bx + length / 2,
        by + 0.015 * (y1 - y0),
        label,
        ha="center",
        va="bottom",
        fontsize=9,
        zorder=10,
    )


def _north_arrow(ax):
    ax.annotate(
        "N",
        xy=(0.96, 0.95),
        xytext=(0.96, 0.83),
        xycoords="axes fraction",
        ha="center",
        va="center",
        fontsize=12,
        fontweight="bold",
        arrowprops=dict(arrowstyle="-|>", lw=2, color="k"),
        zorder=10,
    )


def track_figure(mission_folder, trace, title: str):
    """One scenario's track over the mission map, coloured by time."""
    fig = mission_map(mission_folder, title=title)
    ax = fig.axes[0]
    x, y = np.asarray(trace["x_m"]) / 1000, np.asarray(trace["y_m"]) / 1000
    sc = ax.scatter(x, y, c=np.asarray(trace["t_s"]) / 60, s=1.5, cmap="viridis", zorder=11)
    ax.plot(x[-1:], y[-1:], "X", color="k", ms=10, zorder=12)
    fig.colorbar(sc, ax=ax, shrink=0.7, label="time (min)")
    return fig


def wind_rose(runs):
    """Outcome of the audit's deterministic runs against the wind's FROM direction."""
    import pandas as pd

    df = pd.DataFrame(runs)
    speeds = sorted(df["wind_speed_mps"].unique())
    winds = np.sort(df["wind_from_deg"].unique())
    width = np.deg2rad(360.0 / len(winds))
    fig = plt.figure(figsize=(7.5, 7.5))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    colours = {
        "reached": "tab:green",
        "collision": "red",
        "escaped": "darkorange",
        "timeout": "purple",
        "numerical": "black",
    }
    for k, a in enumerate(speeds):
        sel = df[df["wind_speed_mps"] == a].set_index("wind_from_deg").loc[winds]
        ax.bar(
            np.deg2rad(winds),
            0.9,
            width=width,
            bottom=k + 0.5,
            color=[colours.get(o, "grey") for o in sel["outcome"]],
            edgecolor="white",
            lw=0.5,
        )
    ax.set_yticks(np.arange(len(speeds)) + 0.95, [f"{a:g} m/s" for a in speeds], fontsize=8)
    ax.set_ylim(0, len(speeds) + 0.5)
    for name, c in colours.items():
        ax.bar([0], [0], color=c, label=name)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.14), ncol=5, frameon=False)
    ax.set_title("Audit wind sweep: outcome by wind FROM direction (rings: wind speed)", pad=20)
    return fig


def compare_rose(rates, labels, width_deg: float):
    """Two success roses on one polar plot: for each of A and B a dict {sector start
    bearing (wind from, deg): arrival rate}, drawn as closed outlines (north up,
    clockwise), so that the sectors where one controller beats the other stand out."""
    fig = plt.figure(figsize=(7.0, 7.0))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    for r, label, colour in zip(rates, labels, ("tab:blue", "tab:orange"), strict=True):
        starts = np.array(sorted(r))
        centres = np.deg2rad(starts)  # sectors are centred on their start bearing
        values = np.array([r[s] for s in starts])
        ax.plot(
            np.r_[centres, centres[:1]],
            np.r_[values, values[:1]],
            "-o",
            color=colour,
            lw=2,
            ms=4,
            label=label,
        )
        ax.fill(np.r_[centres, centres[:1]], np.r_[values, values[:1]], color=colour, alpha=0.12)
    ax.set_ylim(0, 1)
    ax.set_yticks([0.25, 0.5, 0.75, 1.0], ["25 %", "50 %", "75 %", "100 %"])
    ax.set_title(f"arrival by wind direction (from; sectors of {width_deg:g} deg)", pad=18)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), fontsize=8, frameon=False)
    fig.tight_layout()
    return fig
