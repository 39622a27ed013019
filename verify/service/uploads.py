"""A submitted job's input files: named, bounded, kept inside the job's folder, and
validated by the same `load_campaign` the command line uses.

A job's inputs are a campaign file, its mission file and the files the mission names
(its land GeoJSON, a scenarios file), uploaded together or copied from a shipped
campaign folder. Each file is saved under its own plain name in ``DATA/inputs/<id>/``;
the campaign and the mission may name only those files (no folders, no ``..``), so
nothing a job reads lies outside its own folder. Errors are the CLI's one-line
`InputError`s with the server's paths taken out; `TooLarge` is one over the limits.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from verify.errors import InputError
from verify.missions.tomlread import load_toml

CAMPAIGN_FILE = "campaign.toml"
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
SHIPPED = Path(__file__).resolve().parents[2] / "campaigns"


@dataclass(frozen=True)
class Limits:
    """What one job may ask of the server."""

    file_bytes: int = 20 * 2**20  # each uploaded file
    job_bytes: int = 50 * 2**20  # all of a job's files together
    files: int = 16  # the files besides the campaign and the mission
    sites: int = 2000
    raster_cells: int = 4_000_000  # of the operating area at the mission's resolution
    scenarios: int = 1_000_000
    horizon_s: float = 86_400.0


class TooLarge(InputError):
    """Input over the server's limits (HTTP 413)."""


def shipped_names() -> list[str]:
    """The shipped campaign folders a job may name instead of uploading files."""
    if not SHIPPED.is_dir():
        return []
    return sorted(p.name for p in SHIPPED.iterdir() if (p / CAMPAIGN_FILE).is_file())


def check_name(name: str, field: str) -> str:
    """A file's upload name: a plain file name, nothing that could leave the folder."""
    if not NAME.match(name or "") or ".." in name:
        raise InputError(
            "upload",
            field,
            f"file name {name!r} is not a plain name (letters, digits, '.', '_', '-')",
        )
    return name


def write_inputs(folder: Path, campaign: bytes, files: list[tuple[str, bytes]], limits: Limits):
    """Save a job's uploads into ``folder`` (new) after checking their names and sizes."""
    if len(files) > limits.files + 1:
        raise TooLarge("upload", "files", f"{len(files) - 1} files; at most {limits.files}")
    names = set()
    for i, (name, _) in enumerate(files):
        field = "mission" if i == 0 else "files"
        check_name(name, field)
        if name == CAMPAIGN_FILE or name in names:
            raise InputError("upload", field, f"file name {name!r} is given twice")
        names.add(name)
    for name, data in [(CAMPAIGN_FILE, campaign), *files]:
        if len(data) > limits.file_bytes:
            raise TooLarge(
                "upload", name, f"{len(data)} bytes; at most {limits.file_bytes} per file"
            )
    total = len(campaign) + sum(len(d) for _, d in files)
    if total > limits.job_bytes:
        raise TooLarge("upload", "files", f"{total} bytes in all; at most {limits.job_bytes}")
    folder.mkdir(parents=True)
    for name, data in [(CAMPAIGN_FILE, campaign), *files]:
        (folder / name).write_bytes(data)


def copy_shipped(folder: Path, name: str) -> None:
    """A shipped campaign folder's files (top level only) copied into ``folder`` (new)."""
    if name not in shipped_names():
        raise InputError(
            "upload",
            "shipped",
            f"no shipped campaign {name!r}; one of {', '.join(shipped_names())}",
        )
    folder.mkdir(parents=True)
    for p in (SHIPPED / name).iterdir():
        if p.is_file() and not p.is_symlink() and NAME.match(p.name):
            shutil.copyfile(p, folder / p.name)


def _named_here(folder: Path, where: str, field: str, value) -> None:
    """A file named by an input must be one of the job's own files."""
    if value is None:
        return
    if not isinstance(value, str) or not NAME.match(value) or ".." in value:
        raise InputError(
            where,
            field,
            f"{value!r} is not a file of this upload: name an uploaded file by its plain name",
        )
    p = folder / value
    if not p.is_file() or p.is_symlink() or p.resolve().parent != folder.resolve():
        raise InputError(where, field, f"{value!r} was not uploaded with the job")


def _section(doc: dict, key: str) -> dict:
    t = doc.get(key)
    return t if isinstance(t, dict) else {}


def load(folder: Path, scenarios=None, seed=None, limits: Limits = Limits()):
    """Validate a job's saved inputs as `sailverify run` does, then against ``limits``.

    Returns the `Campaign`. Errors name the input by its upload name, never a server path.
    """
    from verify.engine.campaign import load_campaign

    folder = Path(folder)
    try:
        doc = load_toml(folder / CAMPAIGN_FILE)
        c = _section(doc, "campaign")
        _named_here(folder, CAMPAIGN_FILE, "campaign.mission", c.get("mission"))
        _named_here(folder, CAMPAIGN_FILE, "campaign.scenarios_file", c.get("scenarios_file"))
        mission_name = c.get("mission")
        if mission_name is not None:
            m = load_toml(folder / mission_name)
            _named_here(folder, mission_name, "map.land", _section(m, "map").get("land"))
        if scenarios is not None and scenarios > limits.scenarios:
            raise TooLarge("upload", "scenarios", f"{scenarios}; at most {limits.scenarios}")
        campaign = load_campaign(folder / CAMPAIGN_FILE, scenarios, seed)
    except InputError as e:
        raise _here(e, folder) from None
    _within(campaign, limits)
    return campaign


def _within(campaign, limits: Limits) -> None:
    m = campaign.mission
    if campaign.scenarios > limits.scenarios:
        raise TooLarge(
            CAMPAIGN_FILE,
            "campaign.scenarios",
            f"{campaign.scenarios}; this server runs at most {limits.scenarios}",
        )
    if campaign.horizon_s > limits.horizon_s:
        raise TooLarge(
            CAMPAIGN_FILE,
            "campaign.horizon_s",
            f"{campaign.horizon_s:g} s; this server simulates at most {limits.horizon_s:g} s",
        )
    if len(m.sites) > limits.sites:
        raise TooLarge(m.path.name, "sites", f"{len(m.sites)} sites; at most {limits.sites}")
    w, s, e, n = m.area.bounds
    cells = ((e - w) / m.resolution_m + 1) * ((n - s) / m.resolution_m + 1)
    if cells > limits.raster_cells:
        coarser = ((e - w) * (n - s) / limits.raster_cells) ** 0.5
        raise TooLarge(
            m.path.name,
            "map.resolution_m",
            f"{m.resolution_m:g} m gives {cells:.0f} raster cells over the area; at most "
            f"{limits.raster_cells} (a resolution of {coarser:.0f} m or coarser)",
        )


def _here(e: InputError, folder: Path) -> InputError:
    """The same error with the job folder's path taken out of it."""
    return scrub(e, {folder: ""})


def scrub(e: InputError, paths: dict) -> InputError:
    """The same error with each server path (a key of ``paths``) written as its value
    (``""``: dropped with its slash), so that a user never sees the server's folders."""
    where, message = e.where, e.message
    for path, label in paths.items():
        for p in sorted({str(Path(path).resolve()), str(path)}, key=len, reverse=True):
            old = p if label else p + "/"
            where, message = where.replace(old, label), message.replace(old, label)
    return type(e)(where or "upload", e.field, message)
