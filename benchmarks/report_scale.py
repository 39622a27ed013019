"""How `sailverify report` scales with the campaign: a results folder of N scenarios made
by repeating a real folder's chunks (fresh scenario ids, the tracks and aggregates of the
repeated chunks kept), then `report` timed on it, with its peak memory.

    python benchmarks/report_scale.py SOURCE_DIR N [--out DIR]

SOURCE_DIR: a finished results folder (e.g. the demo's). The made folder is a sound
results folder (every part listed with its hash), only its scenarios repeat, and only the
first copy of each chunk keeps its tracks; it is not a campaign anyone ran.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq


def build(source: Path, n: int, out: Path) -> None:
    from verify.engine import results as R

    m = json.loads((source / R.MANIFEST).read_text())
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(source / R.MISSION, out / R.MISSION)
    files = {k: v for k, v in m["files"].items() if k.startswith(R.MISSION + "/")}
    size = m["chunks"]["size"]
    src_chunks = sorted(R.done_chunks(m))
    n_src = m["campaign"]["scenarios"]
    chunks = -(-n // size)
    for c in range(chunks):
        s = src_chunks[c % len(src_chunks)]
        shift = c * size - s * size
        rows = min(size, n - c * size)
        for kind in R.PARTS:
            t = pq.read_table(source / kind / R.part_name(s))
            if kind == R.SCENARIOS:
                t = t.slice(0, rows)
            if kind == R.TRACKS and c >= len(src_chunks):
                t = t.slice(0, 0)  # the report reads tracks of a few picks only: spare the disk
            if "scenario_id" in t.column_names:
                sid = t.column("scenario_id")
                ids = pc.add(sid, pa.scalar(shift, sid.type))
                t = t.set_column(t.column_names.index("scenario_id"), "scenario_id", ids)
                if kind == R.TRACKS:
                    t = t.filter(pc.less(ids, pa.scalar(c * size + rows, sid.type)))
            files.update([R.write_part(out, kind, c, t)])
    m["campaign"]["scenarios"] = n
    m["chunks"].update(total=chunks, done=list(range(chunks)))
    m["files"] = files
    m.pop("aggregates", None)
    R.write_manifest(out, m)
    print(f"made {out}: {n} scenarios from {n_src} ({chunks} chunks of {size})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", type=Path)
    ap.add_argument("n", type=int)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="sailverify-scale-")) / "folder"
    build(args.source, args.n, out)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-c", "from verify.cli import main; main()", "report", str(out)],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(r.stdout.strip().splitlines()[0] if r.stdout else r.stderr.strip())
    print(f"folder {size / 1e6:.0f} MB; report {wall:.1f} s wall, peak RSS {peak:.0f} MB")


if __name__ == "__main__":
    main()
