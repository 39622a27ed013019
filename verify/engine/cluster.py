"""Run a campaign's chunks as Ray tasks (`sailverify run --cluster ADDRESS`).

Ray (https://docs.ray.io) schedules the tasks on the cluster's CPUs (a GPU per task
where the cluster has GPUs) and runs a task again when its worker dies (``max_retries``):
a lost worker costs its chunk only. The driver (the `sailverify run` process) keeps the
results folder: it writes each chunk's parts atomically as its task returns, exactly as a
single-process run does, so the folder is the same whatever ran it (a scenario's result
depends on its id only), and a driver stopped mid-run resumes with ``--resume``, with or
without the cluster.

A task gets the campaign itself (pickled: mission geometry and all), so workers need
sailverify installed, not the campaign's files. Each worker process compiles the mission
and the chunk program once and keeps them for the chunks that follow.

Addresses: ``local`` starts a Ray instance on this machine for the run (as many workers
as cores; ``local:N``, N workers); ``auto`` connects to the cluster this machine is part
of (``ray start``); ``HOST:PORT`` to the head at that address.
"""

from __future__ import annotations

import os
import socket
import time

from verify.errors import COMMAND_LINE, InputError

INSTALL = "pip install -e '.[cluster]'"
RETRIES = 3
_WORKER: dict = {}  # per worker process: campaign sha256 -> (ChunkEngine, size)


def require_ray():
    """The ray module, or one line saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(
            COMMAND_LINE, "--cluster", f"Ray is not installed: {INSTALL} (the cluster extra)"
        ) from None
    return ray


def connect(address: str) -> dict:
    """Connect to (or start, for "local") a Ray cluster; returns what the manifest says
    about it."""
    ray = require_ray()
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        try:
            if address == "local" or address.startswith("local:"):
                n = address.partition(":")[2]
                if n and not (n.isdigit() and int(n) > 0):
                    raise InputError(COMMAND_LINE, "--cluster", f"local:N needs N >= 1: {address}")
                ray.init(num_cpus=int(n) if n else (os.cpu_count() or 1), **kwargs)
            else:
                ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise InputError(
                COMMAND_LINE, "--cluster", f"cannot connect to {address}: {e}".splitlines()[0]
            ) from None
    res = ray.cluster_resources()
    return {
        "address": address,
        "nodes": len([n for n in ray.nodes() if n.get("Alive")]),
        "cpus": int(res.get("CPU", 0)),
        "gpus": int(res.get("GPU", 0)),
    }


def _task():
    import ray

    @ray.remote(max_retries=RETRIES, retry_exceptions=False)
    def simulate_chunk(campaign, chunk: int, size: int):
        """Run one chunk in a worker: (scenarios table, tracks table, timings, worker)."""
        import numpy as np

        from verify.engine.runner import ChunkEngine
        from verify.missions.mission import compile_mission

        key = (campaign.sha256, campaign.seed, size)
        if key not in _WORKER:
            _WORKER[key] = ChunkEngine(campaign, compile_mission(campaign.mission), size)
        engine = _WORKER[key]
        ids = np.arange(chunk * size, min(campaign.scenarios, (chunk + 1) * size))
        table, tracks, run = engine.run(ids)
        import jax

        worker = {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "devices": [str(d) for d in jax.devices()],
        }
        return table, tracks, run, worker

    return simulate_chunk


def run_chunks(campaign, todo, size: int, info: dict, on_done, progress=None):
    """Submit every chunk of ``todo`` and call ``on_done(chunk, table, tracks, run,
    worker)`` as each returns (in the order they finish)."""
    import ray

    task = _task()
    gpus = 1 if info["gpus"] > 0 else 0
    remote = task.options(num_cpus=1, num_gpus=gpus)
    ref = ray.put(campaign)
    pending = {remote.remote(ref, c, size): c for c in todo}
    t0 = time.perf_counter()
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for r in ready:
            chunk = pending.pop(r)
            try:
                table, tracks, run, worker = ray.get(r)
            except ray.exceptions.RayError as e:
                raise RuntimeError(f"chunk {chunk} failed on the cluster: {e}") from None
            on_done(chunk, table, tracks, run, worker, time.perf_counter() - t0)


def shutdown(address: str) -> None:
    """Stop the Ray instance this run started (``local`` only)."""
    if address.startswith("local"):
        import ray

        ray.shutdown()


class JudgeOnCluster:
    """The design search's evaluations on the cluster (`verify.design.evaluate.Judge`'s
    executor): a batch of lanes is cut into one part per worker, each part runs in a
    worker's own Judge (kept per campaign, given the current mission when its sites
    change), and the parts' results are put back together in order."""

    def __init__(self, address: str):
        self.address = address
        self.info = connect(address)
        self._cm = (None, None)  # (the driver's CompiledMission, its object ref)

    def __call__(self, judge, tables, scenarios, controller):
        import numpy as np
        import ray

        if self._cm[0] is not judge.cm:  # sites moved or split: send the new mission once
            self._cm = (judge.cm, ray.put(judge.cm))
        setup = ray.put((judge.campaign, judge.cols, judge.lane_block))
        parts = max(1, min(self.info["cpus"], len(scenarios) // judge.lane_block))
        cuts = np.array_split(np.arange(len(scenarios)), parts)
        task = _judge_task()
        refs = [
            task.remote(
                setup,
                self._cm[1],
                [tables[i] for i in cut],
                np.asarray(scenarios)[cut],
                None if controller is None else [controller[i] for i in cut],
            )
            for cut in cuts
            if len(cut)
        ]
        results = ray.get(refs)
        judge.evaluations += len(scenarios)
        judge.engine_s += sum(r.pop("_engine_s") for r in results)
        return {k: np.concatenate([r[k] for r in results]) for k in results[0]}


def _judge_task():
    import ray

    @ray.remote(max_retries=RETRIES, retry_exceptions=False)
    def judge_lanes(setup, cm, tables, scenarios, controller):
        from verify.design.evaluate import Judge

        campaign, cols, block = setup
        key = ("judge", campaign.name, campaign.sha256, campaign.seed)
        if key not in _WORKER:
            _WORKER[key] = Judge(cm, campaign, cols, lane_block=block)
        judge = _WORKER[key]
        # the training scenarios change once (`Judge.focus`), a sweep's screen shortens
        # the horizons
        judge.cm, judge.cols, judge.campaign = cm, cols, campaign
        before = judge.engine_s
        out = judge.run_here(tables, scenarios, controller)
        out["_engine_s"] = judge.engine_s - before
        return out

    return judge_lanes
