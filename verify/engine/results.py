"""The results folder: the contract between the engine, the reports and the gate.

```
OUT/manifest.json             resolved campaign and mission (hashes), seed, versions,
                              chunk status, timings
OUT/scenarios/part-NNNNN.parquet  one row per scenario of chunk NNNNN
OUT/tracks/part-NNNNN.parquet     track samples of chunk NNNNN (of the scenarios that
                                  keep them: the campaign's ``tracks``)
OUT/aggregates/part-NNNNN.parquet what the report needs of every track, counted from
                                  chunk NNNNN before its tracks were cut (aggregates.py)
OUT/mission/                  the compiled mission as the engine used it
```

Every file is written atomically (temporary name, then rename). The manifest is the
truth: it lists every file the run wrote (``files``: path -> rows, bytes, sha256) and is
rewritten after each chunk; a chunk is done when its scenarios part is listed there.
A part on disk that the manifest does not list (a run killed between the rename and the
manifest) is discarded and its chunk run again.

Every reader opens a folder through `check_folder`, which refuses (one `InputError`,
exit 2) a manifest that is not JSON or lacks a field, a listed file that is missing,
truncated or edited (size, sha256, row count), a part nobody listed, and, unless asked
otherwise, an unfinished run. A run holds ``.lock`` (pid and host) while it writes.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import re
import socket
from collections import Counter
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from verify.atomic import atomic_path
from verify.errors import InputError

MANIFEST = "manifest.json"
LOCK = ".lock"
SCENARIOS, TRACKS, MISSION, AGG = "scenarios", "tracks", "mission", "aggregates"
PARTS = (SCENARIOS, TRACKS, AGG)  # the per-chunk parts; scenarios is written last
# written after the run by `analyze` and `gate`, listed under the manifest's "aggregates"
AGGREGATES = ("sites.parquet", "site_sectors.parquet", "summary.json", "summary.md")
FORMAT = 2  # 2: the manifest lists every file with its rows, bytes and sha256


def part_name(chunk: int) -> str:
    return f"part-{chunk:05d}.parquet"


def file_entry(path: Path, rows: int | None = None) -> dict:
    """What the manifest records of a file: its size, content hash and (parts) row count."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    entry = {"bytes": path.stat().st_size, "sha256": h.hexdigest()}
    if rows is not None:
        entry["rows"] = int(rows)
    return entry


def write_part(folder: Path, kind: str, chunk: int, table: pa.Table) -> tuple[str, dict]:
    """Write a part atomically; returns its manifest key and entry (hashed before the
    rename, so the entry describes exactly the bytes that were written)."""
    name = f"{kind}/{part_name(chunk)}"
    with atomic_path(folder / name) as tmp:
        pq.write_table(table, tmp, compression="zstd")
        entry = file_entry(tmp, table.num_rows)
    return name, entry


def clean_temporaries(folder: Path) -> None:
    """Remove what a killed writer left: temporary files never renamed into place."""
    for kind in (*PARTS, MISSION, "."):
        for p in (Path(folder) / kind).glob(".*.tmp"):
            p.unlink(missing_ok=True)


def done_chunks(manifest: dict) -> set[int]:
    """Chunks whose scenarios part the manifest lists."""
    found = (re.fullmatch(rf"{SCENARIOS}/part-(\d+)\.parquet", k) for k in manifest["files"])
    return {int(m.group(1)) for m in found if m}


def discard_unlisted(folder: Path, manifest: dict) -> list[str]:
    """Remove parts on disk that the manifest does not list (their chunk runs again)."""
    listed, gone = set(manifest.get("files", {})), []
    for kind in PARTS:
        for p in sorted((Path(folder) / kind).glob("part-*.parquet")):
            if f"{kind}/{p.name}" not in listed:
                p.unlink()
                gone.append(f"{kind}/{p.name}")
    return gone


def read_manifest(folder: Path) -> dict | None:
    """The manifest as a dict, None if there is none; refuses one that is not a JSON object."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    try:
        m = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        why = f"is not JSON ({e.__class__.__name__}): damaged"
        raise InputError(path, "manifest", why) from None
    if not isinstance(m, dict):
        raise InputError(path, "manifest", "is not a JSON object: damaged")
    return m


# (path in the manifest, type) of every field a reader relies on
_FIELDS = (
    (("format",), int),
    (("status",), str),
    (("seed",), int),
    (("campaign",), dict),
    (("campaign", "path"), str),
    (("campaign", "scenarios"), int),
    (("campaign", "seed"), int),
    (("campaign", "chunk_size"), int),
    (("campaign", "horizon_s"), (int, float)),
    (("campaign", "dt_s"), (int, float)),
    (("campaign", "sha256"), str),
    (("mission",), dict),
    (("mission", "sites"), list),
    (("mission", "sha256"), str),
    (("chunks",), dict),
    (("chunks", "total"), int),
    (("files",), dict),
    (("outcomes",), list),
)


def _field(manifest: dict, path: tuple):
    v = manifest
    for k in path:
        if not isinstance(v, dict) or k not in v:
            return KeyError
        v = v[k]
    return v


def check_manifest(folder: Path) -> dict:
    """The manifest, with every field readers use present and of the right type."""
    folder = Path(folder)
    where = folder / MANIFEST
    m = read_manifest(folder)
    if m is None:
        raise InputError(folder, MANIFEST, "not a results folder (no manifest.json)")
    fmt = m.get("format")
    if isinstance(fmt, int) and not isinstance(fmt, bool) and fmt != FORMAT:
        raise InputError(
            where, "format", f"is {fmt}; this sailverify reads format {FORMAT}: run it again"
        )
    for path, kind in _FIELDS:
        v = _field(m, path)
        name = ".".join(path)
        if v is KeyError:
            raise InputError(where, name, "is missing (damaged or edited)")
        bad_bool = isinstance(v, bool) and kind is not bool
        if bad_bool or not isinstance(v, kind):
            raise InputError(where, name, f"has the wrong type ({type(v).__name__}): damaged")
    if m["seed"] != m["campaign"]["seed"] or m["campaign"]["scenarios"] <= 0:
        raise InputError(where, "seed", "disagrees with campaign.seed (damaged or edited)")
    for name, e in m["files"].items():
        ok = (
            isinstance(e, dict)
            and isinstance(e.get("sha256"), str)
            and isinstance(e.get("bytes"), int)
            and not Path(name).is_absolute()
            and (".." not in Path(name).parts)
        )
        if not ok:
            raise InputError(where, f"files.{name}", "is not a valid file entry: damaged")
    return m


def check_folder(folder, complete: bool = True, hashes: bool = True) -> dict:
    """Check a results folder before anything reads it; returns its manifest.

    Refuses (`InputError`) a damaged manifest, a listed file that is missing or whose
    size, sha256 or row count differ, a part the manifest does not list and, with
    ``complete``, a run that has not finished.
    """
    folder = Path(folder)
    m = check_manifest(folder)
    for name, e in m["files"].items():
        verify_file(folder, name, e, hashes)
    listed = set(m["files"])
    for kind in PARTS:
        for p in sorted((folder / kind).glob("part-*.parquet")):
            if f"{kind}/{p.name}" not in listed:
                raise InputError(p, "part", "is not listed in the manifest (foreign or left over)")
    if complete:
        if m["status"] != "complete":
            raise InputError(
                folder,
                "status",
                f"the campaign is not finished ({m['status']}); finish it with --resume",
            )
        rows = sum(e.get("rows", 0) for k, e in m["files"].items() if k.startswith(SCENARIOS))
        if rows != m["campaign"]["scenarios"]:
            raise InputError(
                folder / SCENARIOS,
                "rows",
                f"{rows} scenario rows listed for {m['campaign']['scenarios']} scenarios: "
                "incomplete",
            )
    return m


def verify_file(folder: Path, name: str, entry: dict, hashes: bool = True) -> None:
    """One listed file against its entry: present, same size, same sha256, same rows."""
    path = Path(folder) / name
    if not path.is_file():
        raise InputError(path, "file", "is listed in the manifest but missing")
    if path.stat().st_size != entry["bytes"]:
        raise InputError(
            path,
            "bytes",
            f"{path.stat().st_size} bytes, the manifest says {entry['bytes']} "
            "(truncated or edited)",
        )
    if hashes and file_entry(path)["sha256"] != entry["sha256"]:
        raise InputError(path, "sha256", "hash does not match the manifest (damaged or edited)")
    if "rows" in entry:
        try:
            rows = pq.ParquetFile(path).metadata.num_rows
        except Exception as e:  # noqa: BLE001  any unreadable part is damage, said in one line
            raise InputError(path, "parquet", f"cannot be read ({e.__class__.__name__})") from None
        if rows != entry["rows"]:
            raise InputError(path, "rows", f"{rows} rows, the manifest says {entry['rows']}")


def record_aggregates(folder: Path) -> None:
    """List the aggregates written after the run (sites, summary) in the manifest."""
    folder = Path(folder)
    m = read_manifest(folder)
    m["aggregates"] = {n: file_entry(folder / n) for n in AGGREGATES if (folder / n).is_file()}
    write_manifest(folder, m)


def check_aggregates(folder: Path, manifest: dict) -> list[str]:
    """The listed aggregates that no longer match (they are rewritten by `report`)."""
    bad = []
    for name, e in (manifest.get("aggregates") or {}).items():
        try:
            verify_file(folder, name, e)
        except InputError as err:
            bad.append(err.line().removeprefix("sailverify: error: "))
    return bad


@contextlib.contextmanager
def hold_lock(folder: Path, log=print):
    """Hold ``folder/.lock`` (pid, host) while writing; a stale lock of a dead process on
    this host is taken over with a warning; a live one is refused."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK
    me = {"pid": os.getpid(), "host": socket.gethostname()}
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                holder = json.loads(path.read_text())
                pid, host = int(holder["pid"]), str(holder["host"])
            except (OSError, ValueError, KeyError, TypeError):
                pid, host = None, me["host"]
            if host == me["host"] and pid is not None and _alive(pid):
                raise InputError(
                    path, "lock", f"a run (pid {pid} on {host}) is writing this folder; wait for it"
                ) from None
            if host != me["host"]:
                raise InputError(
                    path,
                    "lock",
                    f"held by pid {pid} on host {host}; if that run is dead, remove the lock",
                ) from None
            log(f"warning: {path}: taking over a stale lock (pid {pid} is not running)")
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        break
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def write_manifest(folder: Path, manifest: dict) -> None:
    with atomic_path(Path(folder) / MANIFEST) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=False))


def versions() -> dict:
    import jax
    import numpy
    import pandas
    import pyarrow
    import scipy
    import shapely

    from verify import __version__

    return {
        "sailverify": __version__,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "shapely": shapely.__version__,
        "pandas": pandas.__version__,
        "pyarrow": pyarrow.__version__,
        "devices": [str(d) for d in jax.devices()],
    }


def read_scenarios(folder, columns=None):
    """Scenario rows of a results folder as one pandas DataFrame, by scenario id.

    ``columns`` limits what is read (a million-row campaign need not be loaded whole).
    """
    import pandas as pd
    import pyarrow.parquet as pq

    parts = sorted((Path(folder) / SCENARIOS).glob("part-*.parquet"))
    if not parts:
        return pd.DataFrame()
    cols = None if columns is None else ["scenario_id", *[c for c in columns if c != "scenario_id"]]
    # one dataset read, then one conversion: a part at a time costs twice as much at 1,000
    # parts (a million scenarios)
    table = pq.ParquetDataset([str(p) for p in parts]).read(columns=cols)
    df = table.to_pandas(split_blocks=True, self_destruct=True)  # no second copy
    del table
    if df["scenario_id"].is_monotonic_increasing:  # the parts in order: no sorted copy
        return df
    return df.sort_values("scenario_id", ignore_index=True)


def scenario_parts(folder, columns):
    """The scenario rows of a results folder a part (a chunk) at a time, as pandas
    DataFrames of ``columns``: what a pass over every row needs without holding them all
    (the run's own summary of a million scenarios: 0.5 GB more as one table)."""
    import pyarrow.parquet as pq

    for part in sorted((Path(folder) / SCENARIOS).glob("part-*.parquet")):
        yield pq.read_table(part, columns=list(columns)).to_pandas()


def outcome_counts(folder) -> Counter:
    """{outcome: count} of a results folder's scenarios, a part at a time."""
    counts = Counter()
    for part in scenario_parts(folder, ["outcome"]):
        counts.update(part["outcome"].tolist())
    return counts


def read_tracks(folder, scenario_ids=None, columns=None):
    """Track samples of a results folder (of ``scenario_ids`` only, and only ``columns``,
    when given) as one pandas DataFrame."""
    import pandas as pd

    parts = sorted((Path(folder) / TRACKS).glob("part-*.parquet"))
    if not parts:
        return pd.DataFrame()
    filters = [("scenario_id", "in", list(scenario_ids))] if scenario_ids is not None else None
    return pd.concat(
        [pd.read_parquet(p, columns=columns, filters=filters) for p in parts], ignore_index=True
    )
