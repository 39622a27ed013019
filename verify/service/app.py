"""The verification service's HTTP API and web page (FastAPI).

`create_app(config)` builds the application; `sailverify serve` runs it with uvicorn.
The API calls the same library functions as the command line (load_campaign through
`verify.service.uploads`, the gate, the comparison) and never the command line itself;
jobs run in their own processes (`verify.service.scheduler`). Errors are JSON
``{"error": "<one line>"}``: 400 bad input, 401 no valid token, 404 unknown job or file,
409 a job not in a state for the request, 411/413 an upload without a length or over
the limits.
"""

import importlib
import json
import secrets
import shutil
import threading
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from verify.errors import InputError
from verify.service import uploads as U
from verify.service.job import folders
from verify.service.scheduler import Scheduler
from verify.service.store import ENDED, STATUSES, JobStore, new_id

STATIC = Path(__file__).resolve().parent / "static"
TOKEN_COOKIE = "sailverify_token"
GATE_FIELDS = (
    "min_success",
    "max_collision",
    "clearance_quantile",
    "min_clearance_m",
    "allow_unsafe_sites",
    "alpha",
)


@dataclass
class ServiceConfig:
    """How a server runs: where its data lives, who may write, what a job may ask."""

    data: Path
    token: str
    private: bool = False  # reads need the token too
    workers: int = 1
    cluster: str | None = None
    limits: U.Limits = field(default_factory=U.Limits)


def load_token(data: Path, token_file: Path | None) -> tuple[str, bool]:
    """The write token: from ``token_file``, else ``DATA/token`` (made at first start).
    Returns (token, made_now)."""
    if token_file is not None:
        try:
            token = Path(token_file).read_text().strip()
        except OSError as e:
            raise InputError(token_file, "--token-file", f"cannot read ({e.strerror})") from None
        if len(token) < 16:
            raise InputError(token_file, "--token-file", "the token needs 16 characters or more")
        return token, False
    path = Path(data) / "token"
    if path.exists():
        return path.read_text().strip(), False
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(token + "\n")
    tmp.chmod(0o600)
    tmp.replace(path)
    return token, True


def create_app(config: ServiceConfig, start_jobs: bool = True):
    data = Path(config.data)
    data.mkdir(parents=True, exist_ok=True)
    store = JobStore(data)
    scheduler = Scheduler(data, config.workers, config.cluster)
    folder_locks: dict[str, threading.Lock] = {}

    @asynccontextmanager
    async def lifespan(app):
        # a job's inputs are validated as `sailverify run` does (JAX, the mission
        # compiler): imported before the first answer, not inside the first upload's
        await run_in_threadpool(importlib.import_module, "verify.engine.campaign")
        if start_jobs:
            scheduler.start()
        yield
        if start_jobs:
            await run_in_threadpool(scheduler.stop)

    app = FastAPI(
        title="sailverify",
        summary="Monte Carlo verification of sailboat missions, as a shared service.",
        lifespan=lifespan,
    )

    class Refused(Exception):
        def __init__(self, status: int, message: str):
            self.status, self.message = status, message

    @app.exception_handler(Refused)
    async def _refused(request, e: Refused):
        return JSONResponse({"error": e.message}, status_code=e.status)

    @app.exception_handler(HTTPException)
    async def _http(request, e: HTTPException):
        return JSONResponse({"error": f"sailverify: error: {e.detail}"}, status_code=e.status_code)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request, e: RequestValidationError):
        first = e.errors()[0] if e.errors() else {"loc": ("request",), "msg": "invalid"}
        where = ".".join(str(x) for x in first.get("loc", ()) if x not in ("body", "query"))
        return JSONResponse(
            {"error": f"sailverify: error: request: {where}: {first.get('msg')}"}, status_code=400
        )

    def bad(e: InputError):
        e = U.scrub(e, {data / "results": "job", data: "DATA"})
        return Refused(413 if isinstance(e, U.TooLarge) else 400, e.line())

    def bearer(request: Request) -> str | None:
        h = request.headers.get("authorization", "")
        return h[7:].strip() if h.lower().startswith("bearer ") else None

    def _valid(token: str | None) -> bool:
        return token is not None and secrets.compare_digest(token, config.token)

    def writer(request: Request) -> None:
        if not _valid(bearer(request)):
            raise Refused(401, "sailverify: error: request: Authorization: needs 'Bearer <token>'")

    def reader(request: Request) -> None:
        if config.private and not (
            _valid(bearer(request)) or _valid(request.cookies.get(TOKEN_COOKIE))
        ):
            raise Refused(401, "sailverify: error: request: Authorization: this server is private")

    def job_or_404(job_id: str) -> dict:
        job = store.get(job_id)
        if job is None:
            raise Refused(404, f"sailverify: error: request: job: no job {job_id!r}")
        return job

    def finished(job_id: str) -> dict:
        job = job_or_404(job_id)
        if job["status"] != "finished":
            raise Refused(409, f"sailverify: error: request: job: {job_id} is {job['status']}")
        return job

    def public(job: dict) -> dict:
        inputs, results = folders(data, job["id"])
        return {
            "id": job["id"],
            "status": job["status"],
            "mission": job["mission"],
            "campaign": job["campaign"],
            "source": job["source"],
            "scenarios": job["total"],
            "seed": job["seed"],
            "created": job["created"],
            "started": job["started"],
            "finished": job["finished"],
            "progress": {
                "done": job["done"],
                "total": job["total"],
                "rate_boat_steps_per_s": job["rate"],
                "eta_s": job["eta_s"],
            },
            "error": job["error"],
            "cancel_requested": job["cancel"],
            "summary": job["summary"],
            "links": {
                "report": f"/api/jobs/{job['id']}/report/",
                "scenarios": f"/api/jobs/{job['id']}/scenarios.parquet",
                "summary": f"/api/jobs/{job['id']}/summary.json",
            },
        }

    def prepare(campaign_upload, mission_upload, extra, shipped, scenarios, seed):
        """Inputs saved into a new job's folder and validated; the job queued."""
        job_id = new_id()
        inputs, _ = folders(data, job_id)
        staging = data / "inputs" / f".staging-{job_id}"
        try:
            if shipped:
                U.copy_shipped(staging, shipped)
            else:
                U.write_inputs(staging, campaign_upload, [mission_upload, *extra], config.limits)
            campaign = U.load(staging, scenarios, seed, config.limits)
        except InputError as e:
            shutil.rmtree(staging, ignore_errors=True)
            raise bad(e) from None
        staging.replace(inputs)
        source = f"shipped:{shipped}" if shipped else "upload"
        store.add(
            job_id,
            campaign.mission.name,
            campaign.name,
            source,
            scenarios,
            seed,
            campaign.scenarios,
        )
        return job_id

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", media_type="text/html")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/api/shipped", dependencies=[Depends(reader)])
    def shipped_campaigns():
        """The shipped campaign folders a job may name (form field `shipped`)."""
        return {"shipped": U.shipped_names()}

    @app.post("/api/jobs", status_code=201, dependencies=[Depends(writer)])
    async def submit(request: Request):
        """Queue a campaign: multipart `campaign`, `mission`, `files` (repeated), or `shipped`;
        optional `scenarios`, `seed`."""
        length = request.headers.get("content-length", "")
        if not length.isdigit():
            raise Refused(411, "sailverify: error: upload: Content-Length: required")
        if int(length) > config.limits.job_bytes + 2**20:
            raise Refused(
                413,
                f"sailverify: error: upload: size: {length} bytes; at most "
                f"{config.limits.job_bytes} for one job",
            )
        try:
            form = await request.form(max_files=config.limits.files + 2, max_fields=16)
        except HTTPException as e:  # a malformed body, too many parts
            raise Refused(400, f"sailverify: error: upload: body: {e.detail}") from None
        try:
            known = {"campaign", "mission", "files", "shipped", "scenarios", "seed"}
            for key in form.keys():
                if key not in known:
                    raise InputError(
                        "upload", key, f"unknown field; the fields are {sorted(known)}"
                    )
            shipped = form.get("shipped") or None
            if shipped is not None and not isinstance(shipped, str):
                raise InputError("upload", "shipped", "a campaign folder's name, not a file")
            scenarios = _int_field(form.get("scenarios"), "scenarios", 1)
            seed = _int_field(form.get("seed"), "seed", 0)
            campaign_upload, mission_upload, extra = None, None, []
            if shipped is None:
                campaign_upload = await _file(form, "campaign", config.limits)
                mission_upload = await _named_file(form.get("mission"), "mission", config.limits)
                extra = [
                    await _named_file(f, "files", config.limits) for f in form.getlist("files")
                ]
            elif form.get("campaign") is not None or form.get("mission") is not None:
                raise InputError("upload", "shipped", "give either files or a shipped campaign")
        except InputError as e:
            raise bad(e) from None
        finally:
            await form.close()
        job_id = await run_in_threadpool(
            prepare, campaign_upload, mission_upload, extra, shipped, scenarios, seed
        )
        return {"id": job_id, "status": "queued"}

    @app.get("/api/jobs", dependencies=[Depends(reader)])
    def list_jobs(mission: str | None = None, status: str | None = None):
        """Every job, oldest first; filter by mission name and status."""
        if status is not None and status not in STATUSES:
            raise Refused(400, f"sailverify: error: request: status: one of {', '.join(STATUSES)}")
        return {"jobs": [public(j) for j in store.list(mission, status)]}

    @app.get("/api/jobs/{job_id}", dependencies=[Depends(reader)])
    def get_job(job_id: str):
        """Status, progress (scenarios done, rate, ETA) and, once finished, the summary."""
        return public(job_or_404(job_id))

    @app.delete("/api/jobs/{job_id}", dependencies=[Depends(writer)])
    def cancel_job(job_id: str):
        """Cancel a queued job, or stop a running one at its next chunk (folder kept)."""
        job = job_or_404(job_id)
        if job["status"] in ENDED:
            raise Refused(409, f"sailverify: error: request: job: {job_id} is {job['status']}")
        return public({**job, "status": store.cancel(job_id), "cancel": True})

    @app.post("/api/jobs/{job_id}/resume", dependencies=[Depends(writer)])
    def resume_job(job_id: str):
        """Queue a cancelled or failed job again; its folder resumes chunk by chunk."""
        job_or_404(job_id)
        if not store.requeue(job_id):
            raise Refused(409, f"sailverify: error: request: job: {job_id} is not cancelled")
        return public(store.get(job_id))

    @app.get("/api/jobs/{job_id}/log", dependencies=[Depends(reader)])
    def job_log(job_id: str):
        """What the job's process printed (warnings, the traceback of a crash)."""
        job_or_404(job_id)
        path = scheduler.log_path(job_id)
        text = path.read_text(errors="replace")[-100_000:] if path.exists() else ""
        return Response(text, media_type="text/plain")

    @app.get("/api/jobs/{job_id}/summary.json", dependencies=[Depends(reader)])
    def job_summary(job_id: str):
        finished(job_id)
        return FileResponse(folders(data, job_id)[1] / "summary.json")

    @app.get("/api/jobs/{job_id}/scenarios.parquet", dependencies=[Depends(reader)])
    def job_scenarios(job_id: str):
        """The per-scenario table, one Parquet file."""
        finished(job_id)
        path = data / "exports" / job_id / "scenarios.parquet"
        if not path.exists():
            _export_scenarios(folders(data, job_id)[1], path)
        return FileResponse(path, media_type="application/vnd.apache.parquet")

    @app.get("/api/jobs/{job_id}/report/{name:path}", dependencies=[Depends(reader)])
    def job_report(job_id: str, name: str = ""):
        """The job's HTML report and its figures."""
        finished(job_id)
        root = (folders(data, job_id)[1] / "report").resolve()
        path = (root / (name or "index.html")).resolve()
        if path.parent != root or not path.is_file():
            raise Refused(404, f"sailverify: error: request: report: no file {name!r}")
        return FileResponse(path)

    @app.post("/api/jobs/{job_id}/gate", dependencies=[Depends(writer)])
    async def gate_job(job_id: str, request: Request):
        """The gate's verdict on a finished job: JSON thresholds (as `sailverify gate`'s
        options) and an optional `baseline` job id."""
        from verify.analysis.gate import gate

        finished(job_id)
        body = await request.body()
        try:
            t = json.loads(body) if body.strip() else {}
        except ValueError as e:
            raise Refused(400, f"sailverify: error: request: body: not JSON ({e})") from None
        if not isinstance(t, dict):
            raise Refused(400, "sailverify: error: request: body: a JSON object of thresholds")
        baseline = t.pop("baseline", None)
        for key in t:
            if key not in GATE_FIELDS:
                raise Refused(
                    400,
                    f"sailverify: error: request: {key}: unknown threshold; the thresholds are "
                    f"{', '.join(GATE_FIELDS)}, baseline",
                )
        base_folder = None
        if baseline is not None:
            base_folder = folders(data, finished(str(baseline))["id"])[1]
        lock = folder_locks.setdefault(job_id, threading.Lock())

        def judge():
            with lock:
                return gate(folders(data, job_id)[1], base_folder, t)

        try:
            result = await run_in_threadpool(judge)
        except InputError as e:
            raise bad(e) from None
        return {"id": job_id, **result}

    @app.get("/api/compare", dependencies=[Depends(reader)])
    def compare_jobs(a: str, b: str, unpaired: bool = False):
        """The paired (or `unpaired`) comparison of two finished jobs' outcomes."""
        from verify.analysis.compare import compare

        finished(a), finished(b)
        try:
            return compare(
                folders(data, a)[1],
                folders(data, b)[1],
                data / "compare" / f"{a}-{b}",
                unpaired=unpaired,
            )
        except InputError as e:
            raise bad(e) from None

    @app.get("/api/missions", dependencies=[Depends(reader)])
    def missions():
        """Per mission, its finished jobs' arrival rates and verdicts, oldest first."""
        out: dict[str, list] = {}
        for j in store.list(status="finished"):
            s = j["summary"] or {}
            reached = s.get("outcomes", {}).get("reached", {})
            out.setdefault(j["mission"], []).append(
                {
                    "id": j["id"],
                    "finished": j["finished"],
                    "scenarios": s.get("scenarios"),
                    "arrival": reached.get("rate"),
                    "lower": reached.get("lower"),
                    "upper": reached.get("upper"),
                    "verdict": s.get("verdict"),
                    "gate": (s.get("gate") or {}).get("pass"),
                }
            )
        return {"missions": out}

    app.state.scheduler, app.state.store = scheduler, store
    return app


def _int_field(value, name: str, lowest: int):
    if value is None or value == "":
        return None
    if not isinstance(value, str):
        raise InputError("upload", name, "a number, not a file")
    try:
        n = int(value)
    except ValueError:
        raise InputError("upload", name, f"{value!r} is not an integer") from None
    if n < lowest or n > 2**31 - 1:
        raise InputError("upload", name, f"{n} is out of range (>= {lowest})")
    return n


async def _read(f, name: str, limits: U.Limits) -> bytes:
    """An uploaded file's bytes, never more than the per-file limit held in memory."""
    data = await f.read(limits.file_bytes + 1)
    if len(data) > limits.file_bytes:
        raise U.TooLarge(
            "upload", name, f"{len(data)}+ bytes; at most {limits.file_bytes} per file"
        )
    return data


async def _file(form, name: str, limits: U.Limits) -> bytes:
    f = form.get(name)
    if f is None or isinstance(f, str):
        raise InputError("upload", name, "missing: upload the file (or give `shipped`)")
    return await _read(f, name, limits)


async def _named_file(f, field: str, limits: U.Limits) -> tuple[str, bytes]:
    if f is None or isinstance(f, str):
        raise InputError("upload", field, "missing: upload the file (or give `shipped`)")
    name = U.check_name(f.filename or "", field)
    return name, await _read(f, name, limits)


def _export_scenarios(results: Path, path: Path) -> None:
    """The folder's scenario parts as one Parquet file (written once, atomically)."""
    from verify.atomic import atomic_path
    from verify.engine.results import read_scenarios

    with atomic_path(path) as tmp:
        read_scenarios(results).to_parquet(tmp, index=False)
