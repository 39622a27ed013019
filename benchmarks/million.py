"""A campaign of many Brest Gulf scenarios end to end: `sailverify run` (interrupted once
and resumed), then `sailverify report`, each with its wall time and peak memory, and the
results folder's size.

    python benchmarks/million.py [--scenarios 1000000] [--horizon-s 600] [--tracks none]
        [--interrupt-after 300] [--work DIR]

The campaign is the shipped default (`campaigns/brest_gulf/campaign.toml`: its mission,
winds, waves, sensor faults and outages) with ``--scenarios`` scenarios, a fixed horizon
of ``--horizon-s`` seconds instead of the fair one (4 ideal times, up to a day: about
225,000 boat-steps a scenario, days for a million on a 2-core machine) and ``[campaign]
tracks`` as given. With ``--interrupt-after S`` the run is killed (SIGKILL: nothing of
it gets to tidy up) after S seconds and finished with `run --resume`; the work lost is
what the killed run had computed beyond its last finished chunk. Smaller sizes make a
quick check: ``--scenarios 8192 --horizon-s 120``.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "campaigns" / "brest_gulf"
CLI = [sys.executable, "-c", "from verify.cli import main; main()"]


def make_campaign(work: Path, scenarios: int, horizon_s: float, tracks: str) -> Path:
    """The default campaign with its size, horizon and tracks changed, beside copies of
    its mission and land file."""
    work.mkdir(parents=True, exist_ok=True)
    for name in ("mission.toml", "land.geojson"):
        shutil.copy(SOURCE / name, work / name)
    text = (SOURCE / "campaign.toml").read_text()
    text = re.sub(r"(?m)^scenarios = .*$", f"scenarios = {scenarios}", text)
    text = re.sub(r"(?m)^horizon_(factor|max_s) = .*\n", "", text)
    text = re.sub(r"(?m)^horizon_s = .*$", f'horizon_s = {horizon_s}\ntracks = "{tracks}"', text)
    path = work / "campaign.toml"
    path.write_text(text)
    return path


def timed(args: list[str], kill_after: float | None = None) -> dict:
    """Run a command under /usr/bin/time -v: wall (s), peak RSS (GB), return code."""
    cmd = ["/usr/bin/time", "-v", *CLI, *args]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=kill_after)
    except subprocess.TimeoutExpired:
        # /usr/bin/time's child is the run itself: kill that one, as a power cut would
        child = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        for pid in child.stdout.split():
            subprocess.run(["kill", f"-{signal.SIGKILL.value}", pid])
        out, err = proc.communicate()
    wall = time.perf_counter() - t0
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", err)
    if proc.returncode not in (0, 1) and kill_after is None:
        sys.exit(f"{' '.join(args)} failed ({proc.returncode}):\n{err[-2000:]}")
    return {"wall_s": wall, "rss_gb": int(rss.group(1)) / 1e6 if rss else float("nan")}


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=1_000_000)
    ap.add_argument("--horizon-s", type=float, default=600.0)
    ap.add_argument("--tracks", choices=["none", "failures", "all"], default="none")
    ap.add_argument("--interrupt-after", type=float, default=None, help="seconds")
    ap.add_argument("--work", type=Path, default=None)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="sailverify-million-"))
    campaign = make_campaign(work, args.scenarios, args.horizon_s, args.tracks)
    out = work / "results"
    rows = []
    run = ["run", str(campaign), "--out", str(out), "--quiet"]
    if args.interrupt_after:
        first = timed([*run, "--force"], kill_after=args.interrupt_after)
        m = json.loads((out / "manifest.json").read_text())
        done_at_kill = len(m["chunks"]["done"])
        if m["status"] == "complete":
            sys.exit(f"the run ended in {first['wall_s']:.0f} s: interrupt it sooner")
        rows.append(("run, killed", first, f"{done_at_kill} of {m['chunks']['total']} chunks"))
        rest = timed([*run, "--resume"])
        m = json.loads((out / "manifest.json").read_text())
        resumed = m["chunks"]["total"] - done_at_kill
        per_chunk = rest["wall_s"] / max(resumed, 1)
        lost = max(0.0, first["wall_s"] - done_at_kill * per_chunk) / per_chunk
        rows.append(("run --resume", rest, f"{resumed} chunks; lost about {lost:.1f} chunks"))
    else:
        rows.append(("run", timed([*run, "--force"]), ""))
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "complete", m["status"]
    size = folder_bytes(out)
    steps = m["timings"]["boat_steps"]
    rows.append(("report", timed(["report", str(out)]), ""))
    chunk = m["chunks"]["size"]
    engine_rate = m["timings"].get("boat_steps_per_s", float("nan"))
    print(
        f"{args.scenarios} scenarios (chunks of {chunk}), horizon {args.horizon_s:g} s, "
        f"tracks {args.tracks!r}: {steps:.3g} boat-steps, engine {engine_rate / 1e6:.2f} M/s, "
        f"folder {size / 1e6:.0f} MB ({size / args.scenarios:.0f} B a scenario), in {work}"
    )
    print("\n| step | wall | peak RSS | |\n|---|---|---|---|")
    for name, r, note in rows:
        print(f"| {name} | {r['wall_s']:.0f} s | {r['rss_gb']:.2f} GB | {note} |")


if __name__ == "__main__":
    main()
