"""Where the time of one engine step goes: XLA's thunks, timed, and the step's operations
by the source function they come from.

    .venv/bin/python benchmarks/step_profile.py [CAMPAIGN] [--lanes 512] [--top 25]

Runs one block of the campaign's scenarios on one device (one core) under
`jax.profiler.trace` with XLA:CPU's per-thunk trace events, and prints:

* the thunks of the step loop (each runs once per step: a fused loop over the lanes, a
  copy, a gather) by time per step, and their total;
* from the optimized HLO (dumped to a temporary folder), the number of fused loops and
  copies in the step loop's body, and its element-wise operations counted inside every
  fusion (an operation fused into two loops counts twice) by the model function whose
  source line made them;
* the C library functions that the segment's compiled loops call (``nm``, where
  binutils is installed): each is called once per lane, outside the vector code
  (``fmodf`` is the floored remainder of `model.angles.wrap_pi`).

``--time N`` instead times N segments of the run's shape without the profiler (whose
trace events cost time of their own at every thunk). Not a test; the machine's rate varies
by a third from minute to minute, so compare the shares, not the absolute times, between
runs.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DUMP = tempfile.mkdtemp(prefix="sv-step-profile-")
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "")
    + " --xla_force_host_platform_device_count=1 --xla_cpu_enable_xprof_traceme=true"
    + f" --xla_dump_to={DUMP} --xla_dump_hlo_as_text --xla_dump_hlo_pass_re=^$"
)
sys.path.insert(0, str(ROOT))

NOT_WORK = {"parameter", "get-tuple-element", "constant", "bitcast", "tuple", "fusion"}
OP = re.compile(r"= (?:\([^=]*?\)|\S+) ([\w-]+)\(")  # an HLO instruction's opcode


def parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign", nargs="?", default=str(ROOT / "campaigns/brest_gulf/campaign.toml"))
    ap.add_argument("--lanes", type=int, default=512, help="scenarios side by side")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument(
        "--time",
        type=int,
        metavar="N",
        help="no profiler: time N segments shaped as `run`'s (30 blocks, each lane on its own "
        "clock) and print the best and the median (the trace events cost time of their own)",
    )
    return ap.parse_args()


def _lanes(campaign_path: str, lanes: int):
    """(campaign, carry, keys, params, context) of the campaign's first ``lanes`` scenarios
    side by side, at their start."""
    from verify.engine import simulate as E
    from verify.engine.campaign import load_campaign
    from verify.missions.mission import compile_mission

    campaign = load_campaign(Path(campaign_path), scenarios=lanes, chunk_size=lanes)
    cm = compile_mission(campaign.mission)
    ctx = E.make_context(cm, campaign.dt_s, 10**9)
    keys, params, start, padding, _ = E.prepare_batch(campaign, cm, range(lanes), lanes)
    return campaign, E.init_carry(start, params, ctx, padding), keys, params, ctx


def time_segments(campaign_path: str, lanes: int, reps: int) -> None:
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from verify.engine import simulate as E

    campaign, carry, keys, params, ctx = _lanes(campaign_path, lanes)
    blocks = E.BLOCKS_PER_SEGMENT

    def first(r):
        return jnp.full((lanes,), r * blocks, jnp.int32)

    exe = E.make_segment(campaign.block_steps).lower(carry, keys, params, ctx, first(0)).compile()
    took = []
    for r in range(reps + 1):  # the first warms up
        t0 = time.perf_counter()
        carry, _ = exe(carry, keys, params, ctx, first(r))
        jax.block_until_ready(carry)
        took.append((time.perf_counter() - t0) / (blocks * campaign.block_steps) * 1e6)
    best, median = min(took[1:]), float(np.median(took[1:]))
    print(f"{lanes} lanes, one device: best {best:.1f} us a step, median {median:.1f}")


def profile(campaign_path: str, lanes: int) -> tuple[dict, dict, int]:
    """(µs in all and calls of each trace event over one block, the block's steps)."""
    import jax

    from verify.engine import simulate as E

    campaign, carry, keys, params, ctx = _lanes(campaign_path, lanes)
    segment = E.make_segment(campaign.block_steps, 1)
    exe = segment.lower(carry, keys, params, ctx, 0).compile()
    carry, _ = exe(carry, keys, params, ctx, 0)
    jax.block_until_ready(carry)
    trace = Path(DUMP) / "trace"
    with jax.profiler.trace(str(trace), create_perfetto_trace=True):
        carry, _ = exe(carry, keys, params, ctx, 1)
        jax.block_until_ready(carry)
    events = json.load(gzip.open(next(trace.rglob("*.trace.json.gz"))))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total, calls = defaultdict(float), Counter()
    for e in events:
        if e.get("ph") == "X":
            total[e["name"]] += e.get("dur", 0.0)
            calls[e["name"]] += 1
    return total, calls, campaign.block_steps


def _section(lines, name):
    out = []
    for line in lines[lines.index(name) + 1 :]:
        if not line[:1].isdigit():
            break
        out.append(line)
    return out


def hlo_breakdown():
    """(fusions, copies, operations by (file, function)) of the step loop's body."""
    path = max(Path(DUMP).glob("*jit_segment.cpu_after_optimizations.txt"), key=os.path.getsize)
    lines = path.read_text().splitlines()
    names = {
        key: {int(x.split()[0]): x.split('"')[1].rsplit("/", 1)[-1] for x in _section(lines, key)}
        for key in ("FileNames", "FunctionNames")
    }
    files, funcs = names["FileNames"], names["FunctionNames"]
    locs, frames = {}, {}
    for x in _section(lines, "FileLocations"):
        d = dict(re.findall(r"(\w+)=(\d+)", x))
        locs[int(x.split()[0])] = (files[int(d["file_name_id"])], funcs[int(d["function_name_id"])])
    for x in _section(lines, "StackFrames"):
        d = dict(re.findall(r"(\w+)=(\d+)", x))
        frames[int(x.split()[0])] = int(d["file_location_id"])
    comps, cur = {}, None
    for line in lines:
        m = re.match(r"^(ENTRY )?%?([\w.\-]+) \(.*\{$", line)
        if m:
            cur = comps.setdefault(m.group(2), [])
        elif line.startswith("}"):
            cur = None
        elif cur is not None:
            cur.append(line)

    def ops(name):
        for line in comps[name]:
            m = OP.search(line)
            if m:
                yield m.group(1), line
            for callee in re.findall(r"(?:calls|to_apply)=%([\w.\-]+)", line):
                yield from ops(callee)

    # the step loop: of the innermost while bodies (no loop inside), the one with most
    # fused loops (the others draw the noise)
    bodies = re.findall(r"body=%([\w.\-]+)", "\n".join(lines))
    inner = [b for b in bodies if not any(" while(" in x for x in comps[b])]
    step = max(inner, key=lambda b: _direct(comps[b])["fusion"])
    direct = _direct(comps[step])
    by_func = Counter()
    for op, line in ops(step):
        if op in NOT_WORK:
            continue
        s = re.search(r"stack_frame_id=(\d+)", line)
        by_func[locs[frames[int(s.group(1))]] if s else ("?", "?")] += 1
    return direct["fusion"], direct["copy"], by_func


def _direct(lines) -> Counter:
    """Operations of a computation by kind, without those of what it calls."""
    found = (OP.search(line) for line in lines)
    return Counter(m.group(1) for m in found if m)


def library_calls() -> Counter:
    """{C library function: how many of the segment's compiled loops call it}."""
    found = Counter()
    nm = shutil.which("nm")
    for obj in Path(DUMP).glob("*jit_segment*.o") if nm else ():
        out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True).stdout
        found.update(w.split()[-1] for w in out.splitlines() if w.strip())
    return found


def main():
    args = parse()
    if args.time:
        return time_segments(args.campaign, args.lanes, args.time)
    total, calls, steps = profile(args.campaign, args.lanes)
    per_step = {k: v / steps for k, v in total.items() if calls[k] == steps}
    step_us = sum(per_step.values())
    name = Path(args.campaign).parent.name
    print(f"{name}: {args.lanes} lanes on one core, one block of {steps} steps")
    per_lane = step_us / args.lanes * 1e3
    print(f"step loop: {len(per_step)} thunks, {step_us:.1f} us/step ({per_lane:.0f} ns/lane-step)")
    for name, us in sorted(per_step.items(), key=lambda kv: -kv[1])[: args.top]:
        print(f"  {us:8.2f} us  {100 * us / step_us:5.1f} %  {name}")
    fusions, copies, by_func = hlo_breakdown()
    work = sum(by_func.values())
    print(f"step body: {fusions} fused loops, {copies} copies, {work} operations inside them")
    for (file, func), n in by_func.most_common(args.top):
        print(f"  {n:6d}  {100 * n / work:5.1f} %  {file}:{func}")
    lib = library_calls()
    named = [f"{f} ({n} loops)" for f, n in lib.most_common() if not f.startswith("mem")]
    calls_out = ", ".join(named)
    print(f"C library calls in the compiled loops: {calls_out or 'none'}")


if __name__ == "__main__":
    try:
        main()
    finally:
        shutil.rmtree(DUMP, ignore_errors=True)
