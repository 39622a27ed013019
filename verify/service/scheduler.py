"""The server's worker pool: queued jobs started as processes, at most ``workers`` at once.

Each job runs in a fresh process (`verify.service.job`), so that JAX, a crash or a
cancelled run never touches the server. The processes get SIGTERM when the server's
process dies (Linux's parent-death signal), which stops them between two parts of the
results folder; the next server queues them again and they resume.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from verify.service.store import JobStore

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class Scheduler:
    """Starts queued jobs, reaps ended processes, passes cancellations on as SIGTERM."""

    def __init__(self, data: Path, workers: int = 1, cluster: str | None = None, poll_s=0.25):
        self.data, self.workers, self.cluster, self.poll_s = Path(data), workers, cluster, poll_s
        self.store = JobStore(self.data)
        self.running: dict[str, subprocess.Popen] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="sailverify-jobs", daemon=True)

    def start(self) -> None:
        self.store.recover()
        self._thread.start()

    def stop(self) -> None:
        """Stop the pool: running jobs are interrupted (queued again), not cancelled."""
        self._stop.set()
        self._thread.join(timeout=10)
        for p in self.running.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.running.values():
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._tick()
            except Exception as e:  # keep serving; the next tick tries again
                print(f"sailverify serve: scheduler: {e}", file=sys.stderr, flush=True)
            self._stop.wait(self.poll_s)

    def _tick(self) -> None:
        for job_id, p in list(self.running.items()):
            job = self.store.get(job_id)
            if p.poll() is None:
                if job is not None and job["cancel"]:
                    p.send_signal(signal.SIGTERM)
                continue
            del self.running[job_id]
            if job is not None and job["status"] == "running":  # died without a word
                self.store.set(
                    job_id,
                    status="failed",
                    pid=None,
                    finished=time.time(),
                    error=f"sailverify: error: the job's process ended with code {p.returncode}"
                    f" (see {self.log_path(job_id)})",
                )
        while len(self.running) < self.workers:
            job = self.store.next_queued()
            if job is None or not self._launch(job["id"]):
                break

    def log_path(self, job_id: str) -> Path:
        return self.data / "logs" / f"{job_id}.log"

    def _launch(self, job_id: str) -> bool:
        if not self.store.start(job_id, pid=0):
            return True  # cancelled meanwhile: look at the next one
        log = self.log_path(job_id)
        log.parent.mkdir(exist_ok=True)
        cmd = [sys.executable, "-m", "verify.service.job", str(self.data), job_id]
        if self.cluster is not None:
            cmd.append(self.cluster)
        with open(log, "ab") as f:
            p = subprocess.Popen(
                cmd,
                stdout=f,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                preexec_fn=_die_with_parent,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
            )
        self.store.set(job_id, pid=p.pid)
        self.running[job_id] = p
        return True
