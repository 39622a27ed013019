"""The results folder: the contract between the engine, the reports and the gate.

```
OUT/manifest.json             resolved campaign and mission (hashes), seed, versions,
                              chunk status, timings
OUT/scenarios/part-NNNNN.parquet  one row per scenario of chunk NNNNN
OUT/tracks/part-NNNNN.parquet     track samples of chunk NNNNN
OUT/mission/                  the compiled mission as the engine used it
```

Every file is written atomically (temporary name, then rename). A chunk is done when its
scenarios part exists: the tracks part is written first, so an interrupted chunk leaves
at most a tracks part that the resumed run overwrites. The manifest is rewritten after
each chunk; its ``chunks.done`` list is a record, the part files are the truth.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from verify.atomic import atomic_path

MANIFEST = "manifest.json"
SCENARIOS, TRACKS, MISSION = "scenarios", "tracks", "mission"
FORMAT = 1


def part_name(chunk: int) -> str:
    return f"part-{chunk:05d}.parquet"


def write_part(folder: Path, kind: str, chunk: int, table: pa.Table) -> None:
    path = folder / kind / part_name(chunk)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def clean_temporaries(folder: Path) -> None:
    """Remove what a killed writer left: temporary files never renamed into place."""
    for kind in (SCENARIOS, TRACKS, MISSION, "."):
        for p in (Path(folder) / kind).glob(".*.tmp"):
            p.unlink(missing_ok=True)


def done_chunks(folder: Path) -> set[int]:
    """Chunks whose scenarios part is on disk."""
    d = folder / SCENARIOS
    if not d.is_dir():
        return set()
    return {int(p.stem.split("-")[1]) for p in d.glob("part-*.parquet")}


def read_manifest(folder: Path) -> dict | None:
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    return json.loads(path.read_text())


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

    parts = sorted((Path(folder) / SCENARIOS).glob("part-*.parquet"))
    if not parts:
        return pd.DataFrame()
    cols = None if columns is None else ["scenario_id", *[c for c in columns if c != "scenario_id"]]
    df = pd.concat([pd.read_parquet(p, columns=cols) for p in parts], ignore_index=True)
    return df.sort_values("scenario_id", ignore_index=True)


def read_tracks(folder, scenario_ids=None):
    import pandas as pd

    parts = sorted((Path(folder) / TRACKS).glob("part-*.parquet"))
    if not parts:
        return pd.DataFrame()
    filters = [("scenario_id", "in", list(scenario_ids))] if scenario_ids is not None else None
    return pd.concat([pd.read_parquet(p, filters=filters) for p in parts], ignore_index=True)
