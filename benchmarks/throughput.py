"""Throughput of the engine against the scalar reference and a numpy-vectorized step.

    .venv/bin/python benchmarks/throughput.py [--scenarios 4096] [--chunk-size 1024]
        [--seconds 60] [--memory] [--devices N]

On a GPU (``pip install -e '.[gpu]'``; the device it runs on is printed), for instance
``--scenarios 65536 --chunk-size 65536 --compare-chunks``.

Prints useful boat-steps per second (scenario-steps of scenarios still sailing) for:

* the engine: the shipped Brest Gulf campaign's scenarios in chunks, as `sailverify run`
  executes them, float32, the full step (sensors, controller, dynamics, checks, records,
  noise), each chunk sharded over the host's cores; and single chunks of other sizes (a
  chunk much larger than the CPU caches runs slower per scenario);
* the same step in `model.reference` (plain Python, one boat);
* the same step run by numpy on [N] arrays (the model's own code with numpy in place of
  jax.numpy: what vectorizing without XLA gives).

With ``--memory`` it also runs the campaign at two sizes with the same chunk size in
subprocesses and prints each one's peak resident memory: bounded memory means the two
agree. Not a test: numbers depend on the machine; write them down with the command.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "campaigns" / "brest_gulf" / "campaign.toml"


def parse():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--chunk-size", type=int, default=1024, help="scenarios per chunk")
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated time per scenario")
    ap.add_argument(
        "--compare-chunks",
        type=int,
        nargs="*",
        default=[2048, 4096],
        help="also time single chunks of these sizes",
    )
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--memory", action="store_true", help="also measure peak memory at 2 sizes")
    return ap.parse_args()


def engine(n: int, chunk: int, sim_seconds: float):
    """Useful boat-steps/s of ``n`` scenarios run as chunks of ``chunk``, as `run` does."""
    import jax
    import numpy as np

    from verify.engine import simulate as E
    from verify.engine.campaign import load_campaign
    from verify.engine.runner import _shardings
    from verify.missions.mission import compile_mission

    campaign = load_campaign(CAMPAIGN, scenarios=n, chunk_size=chunk)
    cm = compile_mission(campaign.mission)
    devices = jax.devices()
    lanes = E.lanes(chunk, len(devices))
    ctx = E.make_context(cm, campaign.dt_s, 10**9)  # no timeout inside the measurement
    shard, rep = _shardings(devices)
    ctx = jax.device_put(ctx, rep)
    blocks = max(1, round(sim_seconds / campaign.record_every_s))
    segment = E.make_segment(campaign.block_steps, blocks)
    compiled, compile_s, wall, useful = None, 0.0, 0.0, 0
    for first in range(0, n, chunk):
        ids = range(first, min(n, first + chunk))
        keys, params, start, padding, _ = E.prepare_batch(campaign, cm, ids, lanes)
        carry = E.init_carry(start, params, ctx, padding)
        carry, keys, params = (jax.device_put(x, shard) for x in (carry, keys, params))
        if compiled is None:
            t0 = time.perf_counter()
            compiled = segment.lower(carry, keys, params, ctx, 0).compile()
            compile_s = time.perf_counter() - t0
        live0 = np.asarray(carry.rec.outcome) == E.RUNNING
        t0 = time.perf_counter()
        carry, _ = compiled(carry, keys, params, ctx, 0)
        jax.block_until_ready(carry)
        wall += time.perf_counter() - t0
        steps = blocks * campaign.block_steps
        outcome, end = np.asarray(carry.rec.outcome), np.asarray(carry.rec.end_step)
        # useful steps: each lane that was sailing, until it ended (if it did)
        useful += int(np.where(outcome == E.RUNNING, steps, end)[live0].sum())
    return {
        "lanes": lanes,
        "devices": len(devices),
        "device": f"{devices[0].platform} ({devices[0].device_kind})",
        "compile_s": compile_s,
        "wall_s": wall,
        "useful_boat_steps": useful,
        "rate": useful / wall,
    }


def _scalar_inputs():
    """One boat of the Brest campaign, as the reference takes it, plus noise draws."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    from randomized import random_batch, random_lookup, sample

    rng = np.random.default_rng(0)
    lookup = random_lookup(rng)
    batch = random_batch(rng, 4096, lookup, np.float32)
    return rng, lookup, batch, sample


def reference_rate(n_steps: int = 3000):
    from model import reference

    rng, lookup, (state, noise, params, dt), sample = _scalar_inputs()
    s, n, p, d = sample(state, noise, params, dt, lookup, 0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        s, _ = reference.step(s, n, p, d)
    return n_steps / (time.perf_counter() - t0)


def numpy_rate(n_steps: int = 30):
    """The model's step on numpy arrays: the jax.numpy module swapped for numpy."""
    import numpy as np

    import model.angles
    import model.boat
    import model.controller
    import model.environment
    import model.sensors
    import model.step

    for mod in (model.boat, model.controller, model.environment, model.sensors, model.step):
        mod.jnp = np
    rng, lookup, (state, noise, params, dt), _ = _scalar_inputs()
    lk = model.controller.Lookup(
        *(np.asarray(a, np.float32) if a is not None and a.dtype.kind == "f" else a for a in lookup)
    )
    params = params._replace(lookup=lk)

    def batched_step(s):
        # the controller's site lookup is per boat (argmin over sites): vectorize it by hand
        return model.step.step(s, noise, params, dt)[0]

    def skip_upwind(headings, count, first, upwind, known, cp):
        # the same rule as model.controller.skip_upwind, on [N] boats at once
        j = np.arange(headings.shape[-1])
        order = (first[:, None] + j) % count[:, None]
        d = np.take_along_axis(headings, order, axis=1) - upwind[:, None]
        near = np.abs((d + np.pi) % (2 * np.pi) - np.pi) < np.reshape(cp.irons_skip, (-1, 1))
        ok = (j < count[:, None]) & ~(near & known[:, None])
        return np.where(ok.any(-1), order[np.arange(len(first)), np.argmax(ok, -1)], first)

    model.controller.skip_upwind = skip_upwind
    model.controller.nearest_site = lambda x, y, pts: np.argmin(
        (pts[None, :, 0] - np.asarray(x)[..., None]) ** 2
        + (pts[None, :, 1] - np.asarray(y)[..., None]) ** 2,
        axis=-1,
    ).astype(np.int32)
    s = state
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):
        for _ in range(n_steps):
            s = batched_step(s)
    return 4096 * n_steps / (time.perf_counter() - t0)


def peak_memory(scenarios: int, chunk: int) -> float:
    """Peak RSS (MB) of a `sailverify run` of the Brest campaign in a fresh process."""
    import tempfile

    code = (
        "import resource, sys\n"
        "from verify.cli import main\n"
        "try:\n"
        f"    main(['run', {str(CAMPAIGN)!r}, '--out', sys.argv[1], '--scenarios', '{scenarios}',"
        f" '--chunk-size', '{chunk}', '--quiet', '--force'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)\n"
    )
    with tempfile.TemporaryDirectory() as out:
        res = subprocess.run(
            [sys.executable, "-c", code, out], capture_output=True, text=True, check=True, cwd=ROOT
        )
    return float(res.stdout.strip().splitlines()[-1])


def main():
    args = parse()
    flags = os.environ.get("XLA_FLAGS", "")
    if "host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={args.devices}"
    e = engine(args.scenarios, args.chunk_size, args.seconds)
    print(
        f"engine    {e['rate'] / 1e6:8.2f} M boat-steps/s  {args.scenarios} scenarios in chunks"
        f" of {args.chunk_size} ({e['lanes']} lanes) on {e['devices']} {e['device']}"
        f" devices, float32,"
        f" {args.seconds:g} s each, compile {e['compile_s']:.1f} s"
    )
    for chunk in args.compare_chunks:
        c = engine(chunk, chunk, args.seconds)
        print(f"          {c['rate'] / 1e6:8.2f} M boat-steps/s  one chunk of {chunk}")
    ref = reference_rate()
    print(
        f"reference {ref / 1e3:8.2f} k boat-steps/s (plain Python, one boat)"
        f"   engine / reference = {e['rate'] / ref:,.0f}x"
    )
    try:
        vec = numpy_rate()
    except ValueError as err:
        # the port swaps jax.numpy for numpy and vectorizes the per-boat functions by hand;
        # the controller's later per-boat indexing (shore guards, keeping a heading) is
        # inline in controller_step and does not broadcast over [4096] boats
        print(f"numpy     not run: the numpy port lags the controller ({err})")
    else:
        print(
            f"numpy     {vec / 1e6:8.2f} M boat-steps/s (the same step on [4096] numpy arrays)"
            f"   engine / numpy = {e['rate'] / vec:.1f}x"
        )
    if args.memory:
        for n in (2048, 8192):
            print(
                f"peak RSS  {peak_memory(n, 1024):8.0f} MB for a {n}-scenario run in chunks of 1024"
            )


if __name__ == "__main__":
    main()
