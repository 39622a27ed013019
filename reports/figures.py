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
