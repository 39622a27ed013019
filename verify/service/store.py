"""The service's job store: one SQLite file under the data folder (no server to install).

Every process (the web server, its scheduler thread, each job's process) opens its own
short-lived connection; WAL mode lets the readers of a busy page run beside a job that
writes its progress. A job's results folder, not this table, holds its results: the
table holds what a list of jobs and a progress bar need.
"""

from __future__ import annotations

import json
import secrets
import sqlite3
import time
from contextlib import closing
from pathlib import Path

STATUSES = ("queued", "running", "finished", "failed", "cancelled")
ENDED = ("finished", "failed", "cancelled")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    mission TEXT NOT NULL,
    campaign TEXT NOT NULL,
    source TEXT NOT NULL,
    scenarios INTEGER,
    seed INTEGER,
    status TEXT NOT NULL,
    done INTEGER NOT NULL DEFAULT 0,
    total INTEGER NOT NULL,
    rate REAL,
    eta_s REAL,
    started REAL,
    finished REAL,
    cancel INTEGER NOT NULL DEFAULT 0,
    pid INTEGER,
    error TEXT,
    summary TEXT
);
CREATE INDEX IF NOT EXISTS jobs_mission ON jobs (mission, created);
"""


def new_id() -> str:
    """A job id nobody can guess: 96 random bits, URL-safe."""
    return secrets.token_urlsafe(12)


class JobStore:
    """Jobs in ``DATA/jobs.sqlite``."""

    def __init__(self, data: Path):
        self.path = Path(data) / "jobs.sqlite"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with closing(self._connect()) as db, db:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(_SCHEMA)

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=30.0)
        db.row_factory = sqlite3.Row
        return db

    def _write(self, sql: str, args=()) -> int:
        with closing(self._connect()) as db, db:
            return db.execute(sql, args).rowcount

    def add(self, job_id: str, mission: str, campaign: str, source: str, scenarios, seed, total):
        self._write(
            "INSERT INTO jobs (id, created, mission, campaign, source, scenarios, seed, status,"
            " total) VALUES (?, ?, ?, ?, ?, ?, ?, 'queued', ?)",
            (job_id, time.time(), mission, campaign, source, scenarios, seed, int(total)),
        )

    def get(self, job_id: str) -> dict | None:
        with closing(self._connect()) as db:
            row = db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return _job(row) if row is not None else None

    def list(self, mission: str | None = None, status: str | None = None) -> list[dict]:
        sql, args = "SELECT * FROM jobs WHERE 1 = 1", []
        if mission is not None:
            sql, args = sql + " AND mission = ?", [*args, mission]
        if status is not None:
            sql, args = sql + " AND status = ?", [*args, status]
        with closing(self._connect()) as db:
            rows = db.execute(sql + " ORDER BY created", args).fetchall()
        return [_job(r) for r in rows]

    def next_queued(self) -> dict | None:
        jobs = self.list(status="queued")
        return jobs[0] if jobs else None

    def set(self, job_id: str, **fields) -> None:
        if "summary" in fields and fields["summary"] is not None:
            fields["summary"] = json.dumps(fields["summary"])
        cols = ", ".join(f"{k} = ?" for k in fields)
        self._write(f"UPDATE jobs SET {cols} WHERE id = ?", (*fields.values(), job_id))

    def start(self, job_id: str, pid: int) -> bool:
        """Mark a queued job running in process ``pid``; False if it is no longer queued."""
        n = self._write(
            "UPDATE jobs SET status = 'running', pid = ?, started = ?, error = NULL"
            " WHERE id = ? AND status = 'queued'",
            (pid, time.time(), job_id),
        )
        return n == 1

    def cancel(self, job_id: str) -> str:
        """Cancel a queued job at once, or ask a running one to stop; returns the status."""
        with closing(self._connect()) as db, db:
            db.execute(
                "UPDATE jobs SET status = 'cancelled', finished = ? WHERE id = ? AND status ="
                " 'queued'",
                (time.time(), job_id),
            )
            db.execute("UPDATE jobs SET cancel = 1 WHERE id = ? AND status = 'running'", (job_id,))
            row = db.execute("SELECT status FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return row["status"]

    def requeue(self, job_id: str) -> bool:
        """A cancelled or failed job queued again (its folder resumes); False otherwise."""
        n = self._write(
            "UPDATE jobs SET status = 'queued', cancel = 0, error = NULL, finished = NULL"
            " WHERE id = ? AND status IN ('cancelled', 'failed')",
            (job_id,),
        )
        return n == 1

    def recover(self) -> list[str]:
        """At a server's start: jobs left running by a previous one are queued again (their
        folders resume chunk by chunk), or cancelled if that had been asked."""
        with closing(self._connect()) as db, db:
            ids = [r["id"] for r in db.execute("SELECT id FROM jobs WHERE status = 'running'")]
            db.execute(
                "UPDATE jobs SET status = 'cancelled', finished = ? WHERE status = 'running'"
                " AND cancel = 1",
                (time.time(),),
            )
            db.execute("UPDATE jobs SET status = 'queued', pid = NULL WHERE status = 'running'")
        return ids


def _job(row: sqlite3.Row) -> dict:
    d = dict(row)
    d["summary"] = json.loads(d["summary"]) if d["summary"] else None
    d["cancel"] = bool(d["cancel"])
    return d
