"""Small campaigns and missions written into a test's folder."""

from __future__ import annotations

import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "campaigns" / "tiny"


def tiny_campaign(folder: Path, edits=(), mission_edits=()) -> Path:
    """The tiny campaign and mission copied into ``folder``, with text replacements."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(TINY / "island.geojson", folder / "island.geojson")
    for name, changes in (("campaign.toml", edits), ("mission.toml", mission_edits)):
        text = (TINY / name).read_text()
        for old, new in changes:
            assert old in text, old
            text = text.replace(old, new)
        (folder / name).write_text(text)
    return folder / "campaign.toml"


OPEN_WATER_MISSION = """
[mission]
name = "{name}"
frame = "local"

[map]
{land}
resolution_m = 10.0
hull_margin_m = 3.0

[area]
bbox = [{area}]

[start]
point = [{start}]
heading_deg = {start_heading}

[target]
point = [{target}]
radius_m = {radius}

[[sites]]
name = "only"
point = [{start}]
headings_deg = [{headings}]

[boat]
{boat}
"""

CAMPAIGN = """
[campaign]
name = "{name}"
mission = "mission.toml"
scenarios = {n}
seed = 1
horizon_s = {horizon}
dt_s = 0.1
chunk_size = 64
record_every_s = 5.0

[wind]
from_deg = {wind_from}
speed_mps = 0.3
"""


def purpose_built(
    folder: Path,
    name,
    *,
    start,
    target,
    headings,
    wind_from,
    horizon=600.0,
    area="0.0, 0.0, 3000.0, 3000.0",
    radius=80.0,
    land=None,
    boat="",
    n=8,
):
    """A one-site mission and a campaign with a fixed wind: one outcome by construction."""
    folder.mkdir(parents=True, exist_ok=True)
    land_line = ""
    if land is not None:
        (folder / "land.geojson").write_text(land)
        land_line = 'land = "land.geojson"'
    h = ", ".join(f"{v:.1f}" for v in headings)
    (folder / "mission.toml").write_text(
        OPEN_WATER_MISSION.format(
            name=name,
            land=land_line,
            area=area,
            start=f"{start[0]}, {start[1]}",
            start_heading=headings[0],
            target=f"{target[0]}, {target[1]}",
            radius=radius,
            headings=h,
            boat=boat,
        )
    )
    (folder / "campaign.toml").write_text(
        CAMPAIGN.format(name=name, n=n, horizon=horizon, wind_from=wind_from)
    )
    return folder / "campaign.toml"


def unfinished_copy(folder: Path, dest: Path) -> Path:
    """A copy of a finished results folder whose manifest says it is still running."""
    from verify.results import read_manifest, write_manifest

    shutil.copytree(folder, dest)
    m = read_manifest(dest)
    m["status"] = "running"
    write_manifest(dest, m)
    return dest
