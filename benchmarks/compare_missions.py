"""The README's comparison table: missions side by side, from their finished results folders.

    .venv/bin/python benchmarks/compare_missions.py LABEL=DIR [LABEL=DIR ...]

Each DIR is a results folder on which `sailverify report` (or `gate`) has run. Prints a
Markdown table: sites, arrival and collision rates with their 95 % bounds, the failure
causes, and the arrival rate by quadrant of the wind's FROM bearing (north: 315 to 45,
east: 45 to 135, ...; from the report's 30 degree sectors, each given to the quadrant
holding its centre).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

QUADRANTS = (("N", 0.0), ("E", 90.0), ("S", 180.0), ("W", 270.0))


def row(label: str, folder: Path) -> str:
    s = json.loads((folder / "summary.json").read_text())
    o = s["outcomes"]
    r, c = o["reached"], o["collision"]
    quads = []
    for _, centre in QUADRANTS:
        n = k = 0
        for sec in s["success_by_sector"]:
            # a sector is named by its centre bearing; each goes to one quadrant
            if -45.0 <= (sec["sector_deg"] - centre + 180.0) % 360.0 - 180.0 < 45.0:
                n += sec["n"]
                k += sec["reached"]
        quads.append(f"{100 * k / n:.0f} %" if n else "-")
    causes = ", ".join(f"{k} {v}" for k, v in s.get("causes", {}).items() if v)
    return (
        f"| {label} | {len(s['sites'])} | {s['scenarios']} | {100 * r['rate']:.1f} % "
        f"[{100 * r['lower']:.1f}, {100 * r['upper']:.1f}] | {100 * c['rate']:.2f} % "
        f"[{100 * c['lower']:.2f}, {100 * c['upper']:.2f}] | "
        + " | ".join(quads)
        + f" | {causes} |"
    )


def main(args) -> None:
    head = ["mission", "sites", "scenarios", "arrival [95 %]", "collision [95 %]"]
    head += [f"arrival, wind from {q}" for q, _ in QUADRANTS] + ["failure causes"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for a in args:
        label, _, folder = a.partition("=")
        print(row(label, Path(folder)))


if __name__ == "__main__":
    main(sys.argv[1:])
