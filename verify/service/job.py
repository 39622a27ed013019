"""One job, run in its own process: ``python -m verify.service.job DATA JOB_ID``.

The process runs the job's campaign into ``DATA/results/<id>/`` with the same library
calls as ``sailverify run`` and ``sailverify report`` (resuming the folder when a
previous process left it unfinished), writes its progress into the job store, and
ends the job as finished, failed (with the one-line error) or cancelled. SIGTERM stops
it between two parts of the folder, like the command line: the job is cancelled when
that was asked, queued again otherwise (a server shutting down), so that the next
server resumes it. A job's lock file makes a second process for the same job wait.
"""

from __future__ import annotations

import fcntl
import sys
import time
import traceback
from pathlib import Path

from verify.errors import InputError, Stopped
from verify.service.store import JobStore


def folders(data: Path, job_id: str) -> tuple[Path, Path]:
    """(inputs, results) folders of a job."""
    return data / "inputs" / job_id, data / "results" / job_id


def run_job(data: Path, job_id: str, cluster: str | None = None) -> str:
    """Run one job to its end; returns its final status."""
    from verify.engine.cores import use_all_cores

    if cluster is None:
        use_all_cores()
    store = JobStore(data)
    (data / "locks").mkdir(exist_ok=True)
    with open(data / "locks" / f"{job_id}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the previous process of this job has ended
        job = store.get(job_id)
        if job is None or job["status"] != "running":
            return job["status"] if job else "missing"
        return _run(store, data, job, cluster)


def _run(store: JobStore, data: Path, job: dict, cluster) -> str:
    from reports.report import write_report
    from verify.engine.runner import run_campaign, stop_on_signals
    from verify.service.uploads import load

    job_id = job["id"]
    inputs, results = folders(data, job_id)
    last = [0.0]

    def progress(done, total, rate):
        now = time.monotonic()
        if now - last[0] < 0.5 and done < total:
            return
        last[0] = now
        eta = (total - done) / (done / (now - t0)) if done and now > t0 else None
        store.set(job_id, done=int(done), total=int(total), rate=float(rate), eta_s=eta)

    stop_on_signals()
    t0 = time.monotonic()
    try:
        campaign = load(inputs, job["scenarios"], job["seed"])
        resume = (results / "manifest.json").exists()
        run_campaign(
            campaign,
            results,
            resume=resume,
            quiet=True,
            log=lambda m: print(m, file=sys.stderr, flush=True),
            cluster=cluster,
            progress=progress,
        )
        summary, _ = write_report(results)
    except Stopped as e:
        cancelled = store.get(job_id)["cancel"]
        status = "cancelled" if cancelled else "queued"
        store.set(job_id, status=status, pid=None, finished=time.time() if cancelled else None)
        print(e.message, file=sys.stderr, flush=True)
        return status
    except InputError as e:
        store.set(job_id, status="failed", error=e.line(), finished=time.time(), pid=None)
        return "failed"
    except Exception as e:  # the job fails, the server goes on; the log has the traceback
        traceback.print_exc()
        line = f"sailverify: error: {type(e).__name__}: {e}".splitlines()[0]
        store.set(job_id, status="failed", error=line, finished=time.time(), pid=None)
        return "failed"
    store.set(
        job_id,
        status="finished",
        summary=summary,
        done=summary["scenarios"],
        total=summary["scenarios"],
        eta_s=0.0,
        finished=time.time(),
        pid=None,
    )
    return "finished"


def main(argv=None) -> None:
    args = sys.argv[1:] if argv is None else argv
    data, job_id = Path(args[0]), args[1]
    cluster = args[2] if len(args) > 2 else None
    status = run_job(data, job_id, cluster)
    sys.exit(0 if status in ("finished", "cancelled", "queued") else 1)


if __name__ == "__main__":
    main()
