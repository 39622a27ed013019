"""Run a campaign into a results folder: chunk after chunk, resumable, with progress.

Memory is bounded by the chunk: each chunk's rows are written (atomically) as soon as its
last scenario ends, and nothing of it is kept; the lanes of ended scenarios take the next
chunks' meanwhile (`verify.engine.stream`). A killed run resumes from its part files
(`--resume`) and computes every missing scenario exactly as an uninterrupted run would,
because a scenario's randomness depends only on the seed and its id.
"""

from __future__ import annotations

import shutil
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from verify.engine import results as R
from verify.engine.aggregates import chunk_aggregates, coverage_edges, coverage_grid
from verify.engine.campaign import HORIZON_MARGIN, tracked
from verify.errors import COMMAND_LINE, InputError, Stopped


def _check_folder(out: Path, campaign, resume: bool, force: bool, log=print):
    """Decide what to do with an existing folder. Returns the chunks already done."""
    if not (out / R.MANIFEST).is_file():
        if out.exists() and any(p.name != R.LOCK for p in out.iterdir()):
            raise InputError(
                out,
                "--out",
                "exists, is not empty and holds no manifest.json: not a sailverify results folder",
            )
        return set(), None
    if force:
        for name in (*R.PARTS, R.MISSION, "report"):
            shutil.rmtree(out / name, ignore_errors=True)
        for name in R.AGGREGATES + (R.MANIFEST,):
            (out / name).unlink(missing_ok=True)
        return set(), None
    manifest = R.check_manifest(out)
    mine = campaign.resolved()
    theirs = manifest["campaign"]
    for key in ("scenarios", "seed"):
        if theirs.get(key) != mine[key]:
            raise InputError(
                out,
                "--out",
                f"holds results of another campaign ({key} differs); "
                "use another folder or --force to start over",
            )
    if theirs["sha256"] != mine["sha256"]:
        what = (
            f"the mission ({campaign.mission.path} or its map)"
            if manifest["mission"]["sha256"] != campaign.mission.sha256
            else f"the campaign file ({campaign.path})"
        )
        raise InputError(
            out,
            "--out",
            f"{what} changed since this folder was written; "
            "use another folder or --force to start over",
        )
    complete = manifest.get("status") == "complete"
    if not complete and "aggregates_grid" not in manifest:
        raise InputError(
            out,
            "--out",
            "was started by an older sailverify (no aggregates): use another folder or --force",
        )
    if not resume:
        what = "a finished" if complete else "an unfinished"
        hint = "--resume (does nothing)" if complete else "--resume to finish it"
        raise InputError(out, "--out", f"already holds {what} campaign; use {hint} or --force")
    R.clean_temporaries(out)
    for name, entry in manifest["files"].items():  # resume only on sound parts
        R.verify_file(out, name, entry)
    for name in R.discard_unlisted(out, manifest):
        log(f"discarded {name}: written but not recorded in the manifest; its chunk runs again")
    return R.done_chunks(manifest), manifest


def run_campaign(
    campaign,
    out,
    resume=False,
    force=False,
    quiet=False,
    log=print,
    until_decided=False,
    cluster=None,
    progress=None,
) -> dict:
    """Run (or finish) ``campaign`` into folder ``out``. Returns the manifest.

    ``progress``: called as ``progress(done, total, steps_per_s)`` (scenarios, and boat-steps
    per second so far) after every segment of a chunk, for watchers other than the bar.

    ``until_decided``: look after every chunk and stop once the gate's arrival and
    collision checks are decided by anytime-valid bounds (`verify.rare.sequential`),
    or at the campaign's number of scenarios; the folder is then complete with the
    scenarios run, and its manifest's "sequential" entry says how it was decided.

    ``cluster``: a Ray address ("local", "auto", "HOST:PORT"): the chunks run as Ray
    tasks there (`verify.engine.cluster`) and come back to this process, which writes
    them; the manifest's "cluster" entry says where they ran.

    One writer at a time (``OUT/.lock``). A failed write (disk full, no permission) is an
    `InputError` naming the folder, with the parts written so far intact for ``--resume``;
    KeyboardInterrupt and `Stopped` (SIGTERM, see the CLI) end the run between two parts.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "--out", "exists and is not a folder")
    with R.hold_lock(out, log):
        try:
            return _run_locked(
                campaign, out, resume, force, quiet, log, until_decided, cluster, progress
            )
        except OSError as e:
            raise InputError(
                out,
                "--out",
                f"cannot write ({e.strerror or e}); the parts written so far are kept: "
                "make room or fix the permissions, then run again with --resume",
            ) from None


def _run_locked(
    campaign, out: Path, resume, force, quiet, log, until_decided=False, cluster=None, watch=None
) -> dict:

    from verify.analysis.stats import DEFAULTS
    from verify.engine import simulate as E
    from verify.missions.mission import compile_mission, write_geometry

    done, previous = _check_folder(out, campaign, resume, force, log)
    if previous is not None and previous["campaign"]["chunk_size"] != campaign.chunk_size:
        campaign = _with_chunk(campaign, previous["campaign"]["chunk_size"])
        log(f"resuming with the folder's chunk size {campaign.chunk_size}")
    n, size = campaign.scenarios, campaign.chunk_size
    n_chunks = -(-n // size)
    if previous is not None and previous.get("status") == "complete":
        log(f"{out}: campaign already complete, nothing to do")
        return previous

    t_wall = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    cm = compile_mission(campaign.mission)
    files = dict(previous["files"]) if previous else {}
    if previous is None:
        write_geometry(cm, out / R.MISSION)
        for p in sorted((out / R.MISSION).iterdir()):
            files[f"{R.MISSION}/{p.name}"] = R.file_entry(p)

    engine = ChunkEngine(campaign, cm, min(size, n))
    n_lanes = engine.n_lanes

    timings = dict(previous.get("timings", {})) if previous else {}
    timings.pop("compile_s", None)  # this run's
    timings.setdefault("engine_s", 0.0)
    timings.setdefault("boat_steps", 0)
    manifest = {
        "format": R.FORMAT,
        "status": "running",
        "campaign": campaign.resolved(),
        "mission": _mission_info(cm),
        "seed": campaign.seed,
        "versions": R.versions(),
        "chunks": {"total": n_chunks, "size": size, "lanes": n_lanes, "done": sorted(done)},
        "outcomes": list(E.OUTCOMES.values()),
        "aggregates_grid": coverage_grid(
            cm.mission.area.bounds, {**DEFAULTS, **(campaign.report or {})}["last_stretch_s"]
        ),
        "timings": timings,
        "files": files,
    }
    edges = coverage_edges(manifest["aggregates_grid"])
    sample_s = campaign.block_steps * campaign.dt_s
    R.write_manifest(out, manifest)

    todo = [c for c in range(n_chunks) if c not in done]
    progress = _Progress(n, n - sum(min(size, n - c * size) for c in todo), quiet, watch)
    look = _Looks(campaign, out, done) if until_decided else None

    def on_segment(ended, steps):
        _stop_if_asked()
        progress.chunk(ended, steps)

    def write(chunk, table, tracks, run):
        """A finished chunk into the folder: its parts, then the manifest that lists them."""
        timings.setdefault("compile_s", run["compile_s"])
        timings["engine_s"] = round(timings["engine_s"] + run["engine_s"], 3)
        timings["boat_steps"] = int(timings["boat_steps"] + run["boat_steps"])
        ids = table.column("scenario_id").to_numpy()
        outcome = table.column("outcome").to_numpy(zero_copy_only=False)
        failed = outcome != "reached"
        timeout = outcome == "timeout"
        ends = table.column("horizon_s").to_numpy()[timeout]
        agg = chunk_aggregates(
            tracks,
            ids[failed],
            edges,
            len(cm.points),
            sample_s,
            (ids[timeout], ends),
            manifest["aggregates_grid"]["last_stretch_s"],
        )
        keep = ids[tracked(campaign.tracks, ids, failed, campaign.scenarios)]
        sid = tracks.column("scenario_id")
        tracks = tracks.filter(pc.is_in(sid, pa.array(keep).cast(sid.type)))
        files.update([R.write_part(out, R.AGG, chunk, agg)])
        files.update([R.write_part(out, R.TRACKS, chunk, tracks)])
        files.update([R.write_part(out, R.SCENARIOS, chunk, table)])
        done.add(chunk)
        manifest["chunks"]["done"] = sorted(done)
        if look is not None:
            manifest["sequential"] = look.add(Counter(table.column("outcome").to_pylist()))
        R.write_manifest(out, manifest)
        progress.chunk_done(table.num_rows, run["boat_steps"])
        _stop_if_asked()

    try:
        if cluster is not None:
            _on_cluster(cluster, campaign, todo, size, manifest, write, log)
        decided = look is not None and look.decided  # a resumed folder may be decided
        chunks = [] if cluster is not None or decided else todo
        ranges = [(c, np.arange(c * size, min(n, (c + 1) * size))) for c in chunks]
        for chunk, result in engine.stream(ranges, on_segment):
            write(chunk, *result)
            if look is not None and look.decided:
                break
    except (KeyboardInterrupt, Stopped) as e:
        progress.close()
        code = e.code if isinstance(e, Stopped) else 130
        raise Stopped(
            code,
            f"stopped: {len(done)} of {n_chunks} chunks are written in {out}; finish with "
            f"sailverify run {campaign.path} --out {out} --resume",
        ) from None
    finally:
        progress.close()
    if look is not None:
        look.finish(manifest, log)
    manifest["status"] = "complete"
    timings["wall_s"] = round(timings.get("wall_s", 0.0) + time.perf_counter() - t_wall, 3)
    if timings["engine_s"] > 0:
        timings["boat_steps_per_s"] = round(timings["boat_steps"] / timings["engine_s"])
    R.write_manifest(out, manifest)
    _warn_short_horizon(out, campaign, log)
    return manifest


def _on_cluster(address, campaign, todo, size, manifest, write, log) -> None:
    """Run the chunks of ``todo`` on a Ray cluster, writing each as it returns."""
    from verify.engine import cluster

    info = cluster.connect(address)
    workers: dict = {}
    manifest["cluster"] = {**info, "workers": workers}
    log(f"cluster {address}: {info['nodes']} nodes, {info['cpus']} CPUs, {info['gpus']} GPUs")

    def done(chunk, table, tracks, run, worker, elapsed):
        name = f"{worker['host']}:{worker['pid']}"
        w = workers.setdefault(name, {"devices": worker["devices"], "chunks": 0, "engine_s": 0.0})
        w["chunks"] += 1
        w["engine_s"] = round(w["engine_s"] + run["engine_s"], 3)
        w["boat_steps"] = w.get("boat_steps", 0) + run["boat_steps"]
        write(chunk, table, tracks, run)
        steps = sum(v.get("boat_steps", 0) for v in workers.values())
        log(
            f"chunk {chunk} from {name}: {len(manifest['chunks']['done'])} of "
            f"{manifest['chunks']['total']} chunks, {len(workers)} workers, "
            f"{steps / max(elapsed, 1e-9) / 1e6:.2f} M boat-steps/s"
        )

    try:
        cluster.run_chunks(campaign, todo, size, info, done)
    finally:
        cluster.shutdown(address)


class ChunkEngine:
    """The engine for one campaign: compiled once, then runs batches of at most
    ``batch`` scenarios (the campaign's, by id, or explicit columns) to their end."""

    def __init__(self, campaign, cm, batch: int):
        import jax

        from verify.engine import simulate as E
        from verify.engine.ideal import Polar, water_route

        self.campaign, self.cm = campaign, cm
        self.ideal = (water_route(cm), Polar(cm.mission))  # for each scenario's ideal time
        self.devices = jax.devices()
        self.n_lanes = E.lanes(batch, len(self.devices))
        self.ctx = E.make_context(cm, campaign.dt_s, campaign.horizon_steps)
        self.segment = E.make_segment(campaign.block_steps)
        self.shard, replicate = _shardings(self.devices)
        self.ctx_d = jax.device_put(self.ctx, replicate)  # shared by every batch

    def stream(self, chunks, on_segment=None):
        """Run the campaign's ``chunks`` ([(chunk, ids)]) with each lane refilled as its
        scenario ends (`verify.engine.stream`); yields (chunk, the result of `run`)."""
        from verify.engine.stream import Stream

        return Stream(self, chunks, on_segment)

    def run(self, ids, cols=None, on_segment=None):
        """Run the scenarios at positions ``ids`` (or given by ``cols``, explicit columns
        with their ``scenario_id``): (scenarios table, tracks table, {"engine_s",
        "compile_s", "boat_steps"})."""
        import jax

        from verify.engine import simulate as E

        campaign, steps = self.campaign, self.campaign.block_steps
        keys, params, start, padding, cols = E.prepare_batch(
            campaign, self.cm, ids, self.n_lanes, cols=cols
        )
        ideal_s, horizon = horizons(campaign, self.cm, self.ideal, cols, self.n_lanes)
        carry = E.init_carry(start, params, self.ctx, padding, horizon)
        carry, keys, params = (jax.device_put(x, self.shard) for x in (carry, keys, params))
        t0 = time.perf_counter()
        compiled, compile_s = E.compiled(self.segment, carry, keys, params, self.ctx_d, 0)
        real = len(cols["scenario_id"])
        carry, samples = E.run_to_end(
            compiled,
            carry,
            keys,
            params,
            self.ctx_d,
            campaign.horizon_steps,
            steps,
            real,
            on_segment,
            compact=self.segment,
        )
        rec = jax.tree.map(lambda a, k=real: np.asarray(a)[:k], carry.rec)
        end = jax.tree.map(lambda a, k=real: np.asarray(a)[:k], carry.sim.boat)
        engine_s = time.perf_counter() - t0
        tracks = _tracks_table(cols["scenario_id"], samples, steps, campaign.dt_s)
        table = _scenarios_table(cols, rec, end, self.cm, campaign, ideal_s)
        return (
            table,
            tracks,
            {
                "engine_s": engine_s,
                "compile_s": compile_s,
                "boat_steps": int(rec.end_step.sum()),
            },
        )


class _Looks:
    """The sequential stopping rule's state: outcome counts of the chunks run so far."""

    def __init__(self, campaign, out: Path, done):
        self.thresholds = campaign.gate
        self.confidence = campaign.report["confidence"]
        self.cap = campaign.scenarios
        self.counts = Counter()
        self.state = None
        if done:  # resumed: the chunks already written count
            self.add(R.outcome_counts(out))

    @property
    def decided(self) -> bool:
        return self.state is not None and self.state["decided"]

    @property
    def n(self) -> int:
        """Scenarios counted so far."""
        return self.counts.total()

    def add(self, counts: dict) -> dict:
        """Count more scenarios: ``counts`` of them by outcome."""
        from verify.rare.sequential import summary

        self.counts.update(counts)
        alpha = 1.0 - self.confidence
        self.state = summary(self.counts, self.n, self.thresholds, alpha, self.confidence)
        self.state["max_scenarios"] = self.cap
        return self.state

    def finish(self, manifest: dict, log) -> None:
        """The folder holds the scenarios run: record their number as the campaign's."""
        manifest["campaign"]["scenarios"] = self.n
        manifest["sequential"] = self.state
        checks = ", ".join(
            f"{k} {c['verdict'] or 'undecided'}" for k, c in self.state["checks"].items()
        )
        if self.state["decided"]:
            fixed = max(c["fixed_size_needed"] or 0 for c in self.state["checks"].values())
            log(
                f"decided after {self.n} of at most {self.cap} scenarios ({checks}); "
                f"a fixed-size campaign would have needed {fixed}"
            )
        else:
            log(f"not decided after {self.n} scenarios, the most asked for ({checks})")


def _warn_short_horizon(out: Path, campaign, log) -> None:
    """Say when the horizon is shorter than 1.5 x the ideal time of some scenarios: their
    timeouts are the campaign's, not the mission's."""
    short = n = 0
    for part in R.scenario_parts(out, ["ideal_time_s", "horizon_s"]):
        short, n = short + short_horizons(part), n + len(part)
    if short:
        log(
            f"warning: {campaign.path}: horizon_s: the horizon is shorter than "
            f"{HORIZON_MARGIN:g} x the ideal time of {short} of {n} scenarios "
            "(columns horizon_s, ideal_time_s): no boat could be sure to arrive in time there"
        )


def short_horizons(scenarios) -> int:
    """How many scenarios (a table with horizon_s and ideal_time_s) have a horizon under
    HORIZON_MARGIN ideal times."""
    return int(np.sum(scenarios["horizon_s"] < HORIZON_MARGIN * scenarios["ideal_time_s"]))


# A signal (see the CLI) only asks: the run stops at the next safe point, after a segment
# (the current chunk is discarded, nothing of it written) or after a chunk's part and
# manifest are written, never between the two.
_STOP = {"code": None}


def request_stop(code: int) -> None:
    """Ask a running `run_campaign` to stop at its next safe point (exit ``code``)."""
    _STOP["code"] = code


def stop_on_signals() -> None:
    """SIGTERM and Ctrl-C ask a run to stop at its next safe point (between two parts);
    the run then raises `Stopped` with exit status 128 + the signal's number."""
    import signal

    def stop(signum, frame):
        request_stop(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def _stop_if_asked() -> None:
    code, _STOP["code"] = _STOP["code"], None
    if code is not None:
        raise Stopped(code, "stopped by a signal")


def _with_chunk(campaign, size):
    from dataclasses import replace

    return replace(campaign, chunk_size=size)


def _shardings(devices):
    import jax
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = jax.sharding.Mesh(np.array(devices), ("s",))
    return NamedSharding(mesh, P("s")), NamedSharding(mesh, P())


def _mission_info(cm) -> dict:
    m = cm.mission
    return {
        "name": m.name,
        "path": str(m.path),
        "sha256": m.sha256,
        "frame": m.frame,
        "origin_lonlat": m.origin,
        "sites": [s.name for s in m.sites],
        "raster_shape": list(cm.land_sdf.values.shape),
        "compile_s": round(cm.compile_s, 3),
    }


def horizons(campaign, cm, ideal, cols, n_lanes: int):
    """(ideal time (s) of each scenario of ``cols``, horizon (steps) of each of the
    ``n_lanes`` lanes); ``ideal`` is (water route, Polar)."""
    from verify.engine.ideal import ideal_times

    ideal_s = ideal_times(
        *ideal, cols["wind_from_deg"], cols["wind_speed_mps"], cm.mission.target_radius_m
    )
    steps = np.ceil(campaign.scenario_horizons(ideal_s) / campaign.dt_s - 1e-9)
    steps = np.minimum(np.nan_to_num(steps, posinf=campaign.horizon_steps), campaign.horizon_steps)
    pad = np.full(n_lanes - len(steps), campaign.horizon_steps)
    return ideal_s, np.concatenate([steps, pad]).astype(np.int32)


def _scenarios_table(cols, rec, end, cm, campaign, ideal_s) -> pa.Table:
    from model.angles import math_to_bearing
    from verify.engine.causes import classify
    from verify.engine.robustness import robustness
    from verify.engine.simulate import OUTCOMES
    from verify.missions.mission import nearest_site

    dt = campaign.dt_s
    data = dict(cols)
    data["outcome"] = np.array([OUTCOMES.get(int(o), "padding") for o in rec.outcome])
    data["end_time_s"] = rec.end_step * dt
    data["boat_steps"] = rec.end_step.astype(np.int64)
    data["end_x_m"], data["end_y_m"] = end.x.astype(np.float64), end.y.astype(np.float64)
    data["end_heading_deg"] = math_to_bearing(end.theta.astype(np.float64))
    data["min_clearance_m"] = rec.min_clearance.astype(np.float64)
    data["min_clearance_x_m"] = rec.min_x.astype(np.float64)
    data["min_clearance_y_m"] = rec.min_y.astype(np.float64)
    data["end_site"] = nearest_site(cm.points, end.x, end.y).astype(np.int32)
    data["site_changes"] = rec.site_changes.astype(np.int32)
    data["heading_switches"] = rec.heading_switches.astype(np.int32)
    data["sail_sweeps"] = rec.sail_sweeps.astype(np.int32)
    data["distance_m"] = rec.distance.astype(np.float64)
    for i in range(cm.points.shape[0]):
        data[f"time_in_site_{i}_s"] = rec.time_in_site[:, i].astype(np.float64)
    data["irons_max_s"] = rec.irons_max.astype(np.float64)
    data["pinned_max_s"] = rec.pinned_max.astype(np.float64)
    data["site_returns"] = rec.site_returns.astype(np.int32)
    data["min_target_distance_m"] = rec.min_target.astype(np.float64)
    data["ideal_time_s"] = ideal_s
    data["horizon_s"] = rec.horizon.astype(np.float64) * dt
    m = cm.mission
    data["robustness_m"] = robustness(
        data["outcome"],
        data["min_clearance_m"],
        m.hull_margin_m,
        data["min_target_distance_m"],
        m.target_radius_m,
        data["end_time_s"],
        data["horizon_s"],
    )
    data["cause"] = classify(
        data["outcome"],
        data["irons_max_s"],
        data["pinned_max_s"],
        data["site_returns"],
        data["min_target_distance_m"],
        cm.mission.target_radius_m,
    )
    return pa.table(data)


TRACK_COLUMNS = (
    "scenario_id",
    "t_s",
    "x_m",
    "y_m",
    "heading_deg",
    "speed_mps",
    "site",
    "heading_idx",
)


def _tracks_table(ids, samples, steps: int, dt: float) -> pa.Table:
    n, parts, block = len(ids), [], 0
    for s in samples:
        alive = s.alive[:, :n]
        blocks = block + 1 + np.arange(alive.shape[0])
        block += alive.shape[0]
        b, i = np.nonzero(alive)
        parts.append(_track_columns(ids[i], blocks[b] * steps * dt, s, b, i))
    return _tracks_of(parts)


def _tracks_of(parts) -> pa.Table:
    """The tracks table of pieces made by `_track_columns` (none: an empty table)."""
    return pa.table(
        {k: np.concatenate([p[k] for p in parts]) if parts else np.zeros(0) for k in TRACK_COLUMNS}
    )


def _track_columns(scenario_ids, t_s, s, b, i) -> dict:
    """The tracks' columns of the samples ``s`` at blocks ``b`` of lanes ``i`` (each row's
    scenario id and time given)."""
    from model.angles import math_to_bearing

    return {
        "scenario_id": scenario_ids,
        "t_s": t_s,
        "x_m": s.x[b, i].astype(np.float32),
        "y_m": s.y[b, i].astype(np.float32),
        "heading_deg": math_to_bearing(s.theta[b, i].astype(np.float32)),
        "speed_mps": s.v[b, i].astype(np.float32),
        "site": s.site[b, i].astype(np.int16),
        "heading_idx": s.heading_idx[b, i].astype(np.int16),
    }


class _Progress:
    """A rich progress bar on stderr: scenarios done, boat-steps per second, ETA."""

    def __init__(self, total: int, already: int, quiet: bool, watch=None):
        self.total, self.base, self.current = total, already, 0
        self.steps_done, self.chunk_steps = 0, 0
        self.t0 = time.perf_counter()
        self.bar, self.watch = None, watch
        self._tell()
        if quiet:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("scenarios"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.task = self.bar.add_task("run", total=total, completed=already, rate="")
        self.bar.start()

    def _rate(self) -> float:
        steps = self.steps_done + self.chunk_steps
        return steps / max(time.perf_counter() - self.t0, 1e-9)

    def _tell(self):
        if self.watch is not None:
            self.watch(self.base + self.current, self.total, self._rate())

    def chunk(self, ended: int, steps: int):
        self.current, self.chunk_steps = ended, steps
        self._tell()
        if self.bar is not None:
            self.bar.update(
                self.task,
                completed=self.base + ended,
                rate=f"{self._rate() / 1e6:.2f} M boat-steps/s",
            )

    def chunk_done(self, n: int, steps: int):
        """A chunk of ``n`` scenarios and ``steps`` boat-steps written: no longer in flight."""
        self.base += n
        self.steps_done += steps
        self.current = max(self.current - n, 0)
        self.chunk_steps = max(self.chunk_steps - steps, 0)
        self._tell()

    def close(self):
        if self.bar is not None:
            self.bar.stop()


def replay_scenario(folder, scenario_id: int):
    """Re-simulate one scenario of a results folder alone, recording every step.

    Returns ``(row, trace)``: the campaign row (a dict) and a DataFrame with one row per
    step. The scenario is rebuilt from the manifest's campaign (its file must still hash
    the same) and run through the same engine blocks, so it reaches the same outcome.
    """
    import jax
    import pandas as pd

    from verify.engine import simulate as E
    from verify.engine.campaign import load_campaign
    from verify.missions.mission import compile_mission

    folder = Path(folder)
    manifest = R.check_folder(folder, complete=False)
    resolved = manifest["campaign"]
    n = resolved["scenarios"]
    campaign = load_campaign(
        resolved["path"], scenarios=n, seed=resolved["seed"], chunk_size=resolved["chunk_size"]
    )
    if campaign.explicit is None and not 0 <= scenario_id < n:
        raise InputError(COMMAND_LINE, "--scenario", f"must be in [0, {n - 1}], got {scenario_id}")
    if campaign.explicit is not None and scenario_id not in set(campaign.explicit["scenario_id"]):
        raise InputError(COMMAND_LINE, "--scenario", f"{scenario_id} is not one of the campaign's")
    if campaign.sha256 != resolved["sha256"]:
        raise InputError(
            resolved["path"],
            "sha256",
            "the campaign or its mission changed since "
            "this folder was written; replay needs the same files",
        )
    rows = R.read_scenarios(folder)
    match = rows[rows["scenario_id"] == scenario_id]
    if match.empty:
        raise InputError(
            COMMAND_LINE, "--scenario", f"scenario {scenario_id} is not in {folder} yet"
        )
    row = match.iloc[0].to_dict()

    cm = compile_mission(campaign.mission)
    from verify.engine.ideal import Polar, water_route

    ctx = E.make_context(cm, campaign.dt_s, campaign.horizon_steps)
    n_lanes = E.lanes(1, 1)
    at = campaign.positions([scenario_id])
    keys, params, start, padding, cols = E.prepare_batch(campaign, cm, at, n_lanes)
    _, horizon = horizons(campaign, cm, (water_route(cm), Polar(cm.mission)), cols, n_lanes)
    carry = E.init_carry(start, params, ctx, padding, horizon)
    block = E.make_replay_block(campaign.block_steps)
    steps, traces, b = campaign.block_steps, [], 0
    while int(carry.rec.outcome[0]) == E.RUNNING and b * steps < int(horizon[0]):
        prev_end = b * steps
        carry, per_step = block(carry, keys, params, ctx, b)
        s = jax.tree.map(lambda a: np.asarray(a)[:, 0], per_step)
        end = int(carry.rec.end_step[0]) if int(carry.rec.outcome[0]) != E.RUNNING else None
        k = steps if end is None else end - prev_end
        traces.append(_trace_frame(s, k, prev_end, campaign, params))
        b += 1
    rec = jax.tree.map(lambda a: np.asarray(a)[0], carry.rec)
    trace = pd.concat(traces, ignore_index=True) if traces else pd.DataFrame()
    trace.insert(0, "scenario_id", scenario_id)
    replayed = {
        "outcome": E.OUTCOMES.get(int(rec.outcome), "running"),
        "end_time_s": int(rec.end_step) * campaign.dt_s,
        "min_clearance_m": float(rec.min_clearance),
    }
    return row, replayed, trace, campaign, cm


def _trace_frame(sim, k: int, first_step: int, campaign, params):
    """Per-step replay rows (the first k steps of a block) from stacked SimStates."""
    import pandas as pd

    from model.angles import math_to_bearing, psi_to_wind_from, rad_to_deg
    from model.controller import sheet_command
    from model.environment import wind_now
    from model.line_following import LineState

    b, c = sim.boat, sim.ctrl
    one = lambda tree: type(tree)(*(np.asarray(v)[0] for v in tree))  # noqa: E731
    cp, wp = one(params.controller), one(params.wind)
    a, psi = wind_now(sim.wind, wp)
    if isinstance(c, LineState):  # the line follower: its leg, its tack, no sail search
        kind = {
            "leg": c.leg[:k],
            "tack": c.q[:k],
            "vane_ok": sim.vane.ok[:k],
            "vane_deg": psi_to_wind_from(np.asarray(c.wind)[:k]),
        }
    else:
        kind = {
            "heading_idx": c.heading_idx[:k],
            "phase": c.phase[:k],
            "sheet_deg": rad_to_deg(np.asarray(sheet_command(c, cp))[:k]),
        }
    return pd.DataFrame(
        {
            "t_s": (first_step + 1 + np.arange(k)) * campaign.dt_s,
            "x_m": b.x[:k],
            "y_m": b.y[:k],
            "heading_deg": math_to_bearing(b.theta[:k]),
            "speed_mps": b.v[:k],
            "yaw_rate_dps": rad_to_deg(b.omega[:k]),
            "site": c.site[:k],
            **kind,
            "rudder_deg": rad_to_deg(c.rudder[:k]),
            "gps_ok": sim.sensors.gps_ok[:k],
            "compass_ok": sim.sensors.compass_ok[:k],
            "wind_from_deg": psi_to_wind_from(np.asarray(psi)[:k]),
            "wind_speed_mps": np.asarray(a)[:k],
        }
    )
