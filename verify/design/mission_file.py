"""A designed mission: in memory (for the engine) and as an ordinary mission file.

The file keeps every table of the input mission as it was written (map, area, start,
target, boat), replaces the sites, writes the controller settings the search chose, and
says in a comment above each site why it is there and what its headings are for.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np

from verify.design.evaluate import heading_table
from verify.missions.mission import Site, voronoi_cells
from verify.missions.site_grid import site_grid
from verify.missions.tomlread import load_toml


@dataclasses.dataclass
class DesignedSite:
    name: str
    point: tuple[float, float]  # local metric frame (m)
    headings_deg: list[float]  # compass bearings, in order
    why: str  # one line for the file
    margin_m: float | None = None  # its own site hysteresis (m); None: the controller's
    # its shore guards, one per heading (compass deg; m, inf: none); None: none
    guard_deg: tuple | None = None
    guard_m: tuple | None = None


def compiled(cm, sites: list[DesignedSite], controller=None):
    """The compiled mission ``cm`` with these sites (and controller settings), reusing its
    rasters (they do not depend on the sites)."""
    m = cm.mission
    proj = _projection(m)
    new_sites = tuple(
        Site(
            s.name,
            tuple(s.point),
            tuple(s.headings_deg),
            _given(proj, s.point),
            s.margin_m,
            s.guard_deg,
            s.guard_m,
        )
        for s in sites
    )
    mission = dataclasses.replace(
        m,
        sites=new_sites,
        controller=m.controller._replace(**(controller or {})),
    )
    points = np.array([s.point for s in sites], float)
    headings, counts = heading_table([s.headings_deg for s in sites])
    return dataclasses.replace(
        cm,
        mission=mission,
        points=points,
        headings=headings,
        counts=counts,
        cells=tuple(voronoi_cells(points, m.area)),
        site_grid=site_grid(points, m.area.bounds),
    )


def _projection(m):
    if m.frame != "lonlat":
        return None
    from verify.missions.geography import Projection

    return Projection(*m.origin)


def _given(proj, p):
    if proj is None:
        return (float(p[0]), float(p[1]))
    lon, lat = proj.to_geo(p[0], p[1])
    return (float(lon), float(lat))


def controller_keys(over: dict) -> dict:
    """Mission-file [controller] keys for ControllerParams overrides (model units)."""
    from model.angles import rad_to_deg
    from verify.missions.mission import CONTROLLER_KEYS

    out = {}
    for key, (param, _, _) in CONTROLLER_KEYS.items():
        if param in over:
            v = over[param]
            # rounded: degrees back from radians would read 29.999999999999996
            out[key] = round(float(rad_to_deg(v)) if key.endswith("_deg") else float(v), 9)
    return out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            repr(v)
            if math.isfinite(v)
            else ("nan" if math.isnan(v) else "inf" if v > 0 else "-inf")
        )
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table(name: str, data: dict) -> list[str]:
    return [f"[{name}]", *(f"{k} = {_toml_value(v)}" for k, v in data.items()), ""]


def write_mission(
    path: Path, source: Path, cm, sites, controller: dict, header: list[str], guard_buffer_m=None
):
    """Write the designed mission to ``path`` (atomically), copying the land file that the
    ``source`` mission names beside it; ``controller`` holds the mission file's
    [controller] keys to set; ``header`` the opening comment lines; ``guard_buffer_m``:
    the buffer (m) the sites' guards were computed with ([guards] buffer_m), if any."""
    from verify.atomic import atomic_path

    doc = load_toml(source)
    land = doc.get("map", {}).get("land")
    if land is not None:  # copied beside the new mission file, by its bare name
        doc["map"] = {**doc["map"], "land": Path(land).name}
    proj = _projection(cm.mission)
    digits = 6 if proj is not None else 1
    lines = [f"# {h}" if h else "#" for h in header] + [""]
    for name in ("mission", "map", "area", "start", "target", "boat"):
        if name in doc:
            lines += _table(name, doc[name])
    ctrl = dict(doc.get("controller", {}))
    ctrl.update(controller)
    if ctrl:
        lines += _table("controller", ctrl)
    if guard_buffer_m is not None:
        lines += _table("guards", {"buffer_m": float(guard_buffer_m)})
    for s in sites:
        given = _given(proj, s.point)
        lines += [
            f"# {s.why}",
            "[[sites]]",
            f"name = {_toml_value(s.name)}",
            f"point = [{given[0]:.{digits}f}, {given[1]:.{digits}f}]",
            f"headings_deg = {_toml_value([float(round(h, 1)) for h in s.headings_deg])}",
        ]
        if s.margin_m is not None:
            lines.append(f"margin_m = {_toml_value(float(s.margin_m))}")
        if s.guard_m is not None:
            lines.append(f"guard_deg = {_toml_value([float(d) for d in s.guard_deg])}")
            lines.append(f"guard_m = {_toml_value([float(c) for c in s.guard_m])}")
        lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    if land is not None:
        _copy_land(source.parent / land, path.parent)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines))


KEPT = "kept from the input mission"


def kept_reasons(path: Path, names: list[str]) -> list[str]:
    """Why each of a mission file's sites (by name, in ``names``' order) is in a design
    that keeps it: "kept from the input mission", with the comment written just above
    its ``[[sites]]`` table in the file (the reason a design gave it), when it has one."""
    import re

    above, pending, comments = [], None, {}
    for line in path.read_text().splitlines():
        t = line.strip()
        if t == "[[sites]]":
            pending, above = " ".join(above), []
        elif pending is not None and (m := re.match(r'name\s*=\s*"([^"]*)"', t)):
            comments[m.group(1)], pending = pending, None
        elif t.startswith("#"):
            above.append(t.lstrip("#").strip())
        else:
            above = []
    why = [comments.get(n, "") for n in names]
    return [w if w.startswith(KEPT) else f"{KEPT}: {w}" if w else KEPT for w in why]


def _copy_land(land: Path, folder: Path) -> None:
    """Copy the land file ``land`` into ``folder`` (atomically) by its bare name, unless it
    is already there."""
    from verify.atomic import atomic_path

    src, dst = land.resolve(), folder / land.name
    if src != dst.resolve():
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(dst) as tmp:
            shutil.copyfile(src, tmp)


def write_with_margins(mission, margins, out: Path) -> None:
    """Write ``mission``'s file to ``out`` (atomically) with each site's ``margin_m`` set
    to ``margins`` (m, in the sites' order), everything else as written (comments too);
    a land file is copied beside ``out`` (and named by its bare name) when ``out`` is in
    another folder."""
    write_with_site_keys(mission, {"margin_m": [float(m) for m in margins]}, out)


def write_with_site_keys(mission, values: dict, out: Path, head_keys=None) -> None:
    """Write ``mission``'s file to ``out`` (atomically) with each site's keys set to its
    entries of ``values`` ({key: [value per site, in the sites' order; None: the key left
    out]}), on the lines after its headings, and the keys of ``head_keys`` ({(table,
    key): value}) set in the tables before the sites; everything else as written
    (comments too), a land file copied beside ``out`` when ``out`` is in another folder."""
    import re

    from verify.atomic import atomic_path

    text = mission.path.read_text()
    head, *blocks = text.split("[[sites]]")
    for (table, key), value in (head_keys or {}).items():
        head = _with_head_key(head, table, key, value)
    if any(len(blocks) != len(v) for v in values.values()):
        raise ValueError(f"one value of each of {', '.join(values)} per [[sites]] table")
    heads = re.compile(r"(headings_deg\s*=\s*\[[^\]]*\][^\n]*\n?)")
    done = []
    for i, block in enumerate(blocks):
        lines = ""
        for key, v in values.items():
            block = re.sub(rf"(?m)^[ \t]*{key}\s*=.*\n?", "", block)
            lines += "" if v[i] is None else f"{key} = {_toml_value(v[i])}\n"
        if lines:
            block = heads.sub(lambda h, t=lines: f"{h.group(1).rstrip()}\n{t}", block, 1)
        done.append(block)
    new = "[[sites]]".join([head, *done])
    out = Path(out)
    land = load_toml(mission.path).get("map", {}).get("land")
    if land is not None and out.parent.resolve() != mission.path.parent.resolve():
        new = re.sub(r'(?m)^(land\s*=\s*)"[^"]*"', rf'\g<1>"{Path(land).name}"', new, count=1)
        _copy_land(mission.path.parent / land, out.parent)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(new)


def _with_head_key(head: str, table: str, key: str, value) -> str:
    """The part of a mission file before its sites (``head``) with ``key = value`` in its
    ``[table]``: replaced where the table has it, else added to the table, else a new
    table at the end."""
    import re

    line = f"{key} = {_toml_value(value)}"
    found = re.search(rf"(?m)^\[{re.escape(table)}\][^\n]*\n", head)
    if found is None:  # before the comment lines that belong to the first site
        lines = head.split("\n")
        at = max(
            (k for k, t in enumerate(lines) if t.strip() and not t.lstrip().startswith("#")),
            default=-1,
        )
        return "\n".join([*lines[: at + 1], "", f"[{table}]", line, *lines[at + 1 :]])
    start = found.end()
    nxt = re.search(r"(?m)^\[", head[start:])
    end = start + (nxt.start() if nxt else len(head[start:]))
    body = head[start:end]
    own = re.compile(rf"(?m)^[ \t]*{re.escape(key)}\s*=.*$")
    body = own.sub(line, body, 1) if own.search(body) else f"{line}\n{body}"
    return head[:start] + body + head[end:]
