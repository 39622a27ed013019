"""Small campaigns and missions written into a test's folder."""

from __future__ import annotations

import json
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


WRONG_D22 = 'name = "D22"\npoint = [870.0, 660.0]\nheadings_deg = [40.0, 330.0, 0.0]'


def one_heading_wrong(folder: Path) -> Path:
    """The tiny campaign on the designed tiny bay (tests/fixtures/tiny_designed) with site
    D22's first heading 80 deg wrong (120 for 40): it collides in a few runs in a hundred
    (plain 7.6 % [6.5, 8.9] of 2048). Returns the campaign file."""
    shutil.copytree(ROOT / "tests" / "fixtures" / "tiny_designed", folder)
    mission = folder / "mission.toml"
    text = mission.read_text()
    assert WRONG_D22 in text
    mission.write_text(text.replace(WRONG_D22, WRONG_D22.replace("[40.0,", "[120.0,")))
    shutil.copy(TINY / "campaign.toml", folder)
    return folder / "campaign.toml"


MISSION = """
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
{sites}
[boat]
{boat}
"""

SITE = """
[[sites]]
name = "{name}"
point = [{x}, {y}]
headings_deg = [{headings}]
"""

# A shore along the north of a 4 km x 3 km area, from y = 2500 m.
NORTH_SHORE = {
    "type": "Polygon",
    "coordinates": [[[0, 2500], [4000, 2500], [4000, 3000], [0, 3000], [0, 2500]]],
}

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


def write_mission(
    folder: Path,
    name,
    *,
    start,
    target,
    sites,
    start_heading,
    area="0.0, 0.0, 3000.0, 3000.0",
    radius=80.0,
    land=None,
    boat="",
) -> Path:
    """A local mission; ``sites`` are (name, (x, y), headings), ``land`` a GeoJSON dict."""
    folder.mkdir(parents=True, exist_ok=True)
    land_line = ""
    if land is not None:
        (folder / "land.geojson").write_text(json.dumps(land))
        land_line = 'land = "land.geojson"'
    blocks = "".join(
        SITE.format(name=n, x=p[0], y=p[1], headings=", ".join(f"{float(h):.1f}" for h in hs))
        for n, p, hs in sites
    )
    path = folder / "mission.toml"
    path.write_text(
        MISSION.format(
            name=name,
            land=land_line,
            area=area,
            start=f"{start[0]}, {start[1]}",
            start_heading=float(start_heading),
            target=f"{target[0]}, {target[1]}",
            radius=radius,
            sites=blocks,
            boat=boat,
        )
    )
    return path


def purpose_built(
    folder: Path,
    name,
    *,
    start,
    target,
    headings,
    wind_from,
    horizon=600.0,
    n=8,
    site_name="only",
    extra_sites=(),
    **mission,
):
    """A mission whose first site sits at the start, and a campaign with a fixed wind:
    one outcome by construction. ``extra_sites`` are more (name, (x, y), headings)."""
    write_mission(
        folder,
        name,
        start=start,
        target=target,
        start_heading=headings[0],
        sites=[(site_name, start, headings), *extra_sites],
        **mission,
    )
    (folder / "campaign.toml").write_text(
        CAMPAIGN.format(name=name, n=n, horizon=horizon, wind_from=wind_from)
    )
    return folder / "campaign.toml"


def unfinished_copy(folder: Path, dest: Path) -> Path:
    """A copy of a finished results folder whose manifest says it is still running."""
    from verify.engine.results import read_manifest, write_manifest

    shutil.copytree(folder, dest)
    m = read_manifest(dest)
    m["status"] = "running"
    write_manifest(dest, m)
    return dest


# the shortest fair horizon (1.5 ideal times): the gate judges such a folder
FAIR_SHORT = 'horizon_s = "auto"\nhorizon_factor = 1.5\nhorizon_max_s = 6000.0'


def finished_tiny(folder: Path, scenarios: int = 64, chunk_size: int = 32, horizon=FAIR_SHORT):
    """(campaign file, results folder) of a finished short tiny-bay campaign in ``folder``."""
    from verify.engine.campaign import load_campaign
    from verify.engine.runner import run_campaign

    c = tiny_campaign(folder / "c", [("horizon_s = 900.0", horizon)])
    out = folder / "out"
    run_campaign(load_campaign(c, scenarios=scenarios, chunk_size=chunk_size), out, quiet=True)
    return c, out


def preset_run(
    folder: Path,
    preset: str,
    start_heading=None,
    extra_campaign="",
    sites=None,
    controller="",
    **kw,
) -> Path:
    """Run a `purpose_built` campaign (kw) with the controller ``preset`` (and the
    ``[controller]`` lines ``controller``), no waves, and the boat put in the water on
    ``start_heading`` (default: the site's first heading); ``sites`` replaces the
    mission's sites (none at the start then). Returns the results folder."""
    from verify.engine.campaign import load_campaign
    from verify.engine.runner import run_campaign

    kw.setdefault("area", "0.0, 0.0, 3000.0, 3000.0")
    c = purpose_built(folder, f"preset {preset}", **kw)
    if sites is not None:
        write_mission(
            folder,
            f"preset {preset}",
            start=kw["start"],
            target=kw["target"],
            sites=sites,
            start_heading=kw["headings"][0],
            area=kw["area"],
        )
    m = folder / "mission.toml"
    text = m.read_text()
    if start_heading is not None:
        first = f"heading_deg = {float(kw['headings'][0])}"
        text = text.replace(first, f"heading_deg = {float(start_heading)}")
    m.write_text(text + f'\n[controller]\npreset = "{preset}"\n{controller}\n')
    c.write_text(c.read_text() + "\n[waves]\np11 = 0.0\n" + extra_campaign)
    run_campaign(load_campaign(c), folder / "out", quiet=True)
    return folder / "out"


def start_run(campaign: Path, out: Path, scenarios: int, chunk_size: int, wait_for_part: int):
    """`sailverify run` in a subprocess on one device; returns the process once the
    scenarios part ``wait_for_part`` exists (or it ended: the caller asserts)."""
    import os
    import subprocess
    import sys
    import time

    cmd = [sys.executable, "-m", "verify.cli", "run", str(campaign), "--out", str(out)]
    cmd += ["--scenarios", str(scenarios), "--chunk-size", str(chunk_size), "--quiet"]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    part = out / "scenarios" / f"part-{wait_for_part:05d}.parquet"
    deadline = time.time() + 240
    while not part.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert part.exists(), proc.stderr.read().decode() if proc.poll() is not None else "timeout"
    return proc
