"""Campaign throughput on a local Ray cluster with 1 and 2 workers, against one process.

    .venv/bin/python benchmarks/cluster_scaling.py [CAMPAIGN] [--scenarios 2000]
        [--chunk-size 250]

Runs `sailverify run` three times (no cluster; --cluster local:1; --cluster local:2) and
prints a Markdown table: wall time, boat-steps and boat-steps per second of wall time
(Ray's start and each worker's compile included: what a user waits for).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXE = str(Path(sys.executable).with_name("sailverify"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("campaign", nargs="?", default="campaigns/tiny/campaign.toml")
    ap.add_argument("--scenarios", type=int, default=2000)
    ap.add_argument("--chunk-size", type=int, default=250)
    a = ap.parse_args()
    print("| executor | wall (s) | boat-steps | M boat-steps/s (wall) |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (
            ("one process (both cores)", []),
            ("--cluster local:1", ["--cluster", "local:1"]),
            ("--cluster local:2", ["--cluster", "local:2"]),
        ):
            out = Path(tmp) / label.replace(" ", "_").replace(":", "")
            cmd = [
                EXE,
                "run",
                a.campaign,
                "--out",
                str(out),
                "--quiet",
                "--scenarios",
                str(a.scenarios),
                "--chunk-size",
                str(a.chunk_size),
                *extra,
            ]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            wall = time.perf_counter() - t0
            steps = json.loads((out / "manifest.json").read_text())["timings"]["boat_steps"]
            print(f"| {label} | {wall:.1f} | {steps / 1e6:.1f} M | {steps / wall / 1e6:.2f} |")


if __name__ == "__main__":
    main()
