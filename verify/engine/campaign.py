"""Campaigns: the TOML file, its distributions, and reproducible per-scenario sampling.

A campaign names a mission and says how many scenarios to run and how each varied
quantity is distributed. See ``docs/campaigns.md`` for the format. A distribution is
written as a number (fixed), ``[lo, hi]`` (uniform) or ``{ choice = [a, b, ...] }``.

Randomness (DESIGN.md): one root key per campaign from its seed; scenario ``i`` draws
everything from ``fold_in(root, i)``, split into named streams, so a scenario's
parameters and noise do not depend on the chunk size, the device count or the order in
which chunks run, and any scenario can be replayed alone.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from model.angles import bearing_to_math, deg_to_rad, rad_to_deg, wind_from_to_psi
from verify.errors import InputError
from verify.missions.mission import (
    CONTROLLER_KEYS,
    LEVELS,
    Mission,
    levels_text,
    load_mission,
    nearest_site,
)
from verify.missions.tomlread import Table, load_toml

HORIZON_MARGIN = 1.5  # a fair horizon is at least this many ideal times

# Named random streams of a scenario (fold_in indices under the scenario's key).
STREAMS = {"params": 0, "start": 1, "wind": 2, "waves": 3, "gps": 4, "compass": 5, "vane": 6}
# Noise splices of an explicit scenario (falsification's branches): from time
# noise_splice_s_k on (s, a multiple of the noise block, increasing in k) its waves, wind
# and sensor noise come from the id noise_splice_id_k instead (-1: no k-th splice)
SPLICE_S, SPLICE_ID = "noise_splice_s_", "noise_splice_id_"


def splice_pairs(columns) -> list[tuple[str, str]]:
    """The (time, id) column names of the splices in ``columns``, in order: k = 1, 2, ...
    while either of the k-th pair is there."""
    pairs = []
    while any(f"{c}{len(pairs) + 1}" in columns for c in (SPLICE_S, SPLICE_ID)):
        k = len(pairs) + 1
        pairs.append((f"{SPLICE_S}{k}", f"{SPLICE_ID}{k}"))
    return pairs


@dataclass(frozen=True)
class Dist:
    """A distribution over one quantity: fixed, uniform on [lo, hi], or a uniform choice."""

    kind: str  # "fixed" | "uniform" | "choice"
    values: tuple[float, ...]

    def describe(self):
        if self.kind == "fixed":
            return self.values[0]
        if self.kind == "uniform":
            return list(self.values)
        return {"choice": list(self.values)}


# Varied quantities: (table, key in the file) -> (column in the results, bounds).
# Units are in the names; the conversion to the model happens in `scenario_params`.
QUANTITIES = {
    ("wind", "from_deg"): ("wind_from_deg", {}),
    ("wind", "speed_mps"): ("wind_speed_mps", dict(min=0.0)),
    ("wind", "shift_sigma_deg"): ("wind_shift_sigma_deg", dict(min=0.0, max=90.0)),
    ("wind", "shift_tau_s"): ("wind_shift_tau_s", dict(min=0.0, min_open=True)),
    ("wind", "gust_sigma_mps"): ("wind_gust_sigma_mps", dict(min=0.0)),
    ("wind", "gust_tau_s"): ("wind_gust_tau_s", dict(min=0.0, min_open=True)),
    ("waves", "p11"): ("wave_p11", dict(min=0.0)),
    ("gps", "sigma_m"): ("gps_sigma_m", dict(min=0.0)),
    ("gps", "dropout_rate_hz"): ("gps_dropout_rate_hz", dict(min=0.0)),
    ("gps", "outage_mean_s"): ("gps_outage_mean_s", dict(min=0.0, min_open=True)),
    ("compass", "sigma_deg"): ("compass_sigma_deg", dict(min=0.0)),
    ("compass", "bias_deg"): ("compass_bias_deg", dict(min=-180.0, max=180.0)),
    ("compass", "dropout_rate_hz"): ("compass_dropout_rate_hz", dict(min=0.0)),
    ("compass", "outage_mean_s"): ("compass_outage_mean_s", dict(min=0.0, min_open=True)),
    ("start", "offset_m"): ("start_offset_m", dict(min=0.0)),
    ("start", "heading_deg"): ("start_heading_deg", {}),
}
# The wind vane (read by the line follower only; sampled after the controller keys, so
# that adding it left every earlier draw unchanged). The time the vane sticks is drawn
# from the "vane" stream: an exponential time with the sampled rate (inf: never).
VANE_QUANTITIES = {
    ("vane", "sigma_deg"): ("vane_sigma_deg", dict(min=0.0)),
    ("vane", "bias_deg"): ("vane_bias_deg", dict(min=-180.0, max=180.0)),
    ("vane", "dropout_rate_hz"): ("vane_dropout_rate_hz", dict(min=0.0)),
    ("vane", "outage_mean_s"): ("vane_outage_mean_s", dict(min=0.0, min_open=True)),
    ("vane", "stuck_rate_per_h"): ("vane_stuck_rate_per_h", dict(min=0.0)),
}
DEFAULTS = {
    "wind_from_deg": Dist("uniform", (0.0, 360.0)),
    "wind_speed_mps": Dist("fixed", (0.3,)),
    "wind_shift_sigma_deg": Dist("fixed", (0.0,)),
    "wind_shift_tau_s": Dist("fixed", (600.0,)),
    "wind_gust_sigma_mps": Dist("fixed", (0.0,)),
    "wind_gust_tau_s": Dist("fixed", (30.0,)),
    "gps_sigma_m": Dist("fixed", (0.0,)),
    "gps_dropout_rate_hz": Dist("fixed", (0.0,)),
    "gps_outage_mean_s": Dist("fixed", (10.0,)),
    "compass_sigma_deg": Dist("fixed", (0.0,)),
    "compass_bias_deg": Dist("fixed", (0.0,)),
    "compass_dropout_rate_hz": Dist("fixed", (0.0,)),
    "compass_outage_mean_s": Dist("fixed", (10.0,)),
    "vane_sigma_deg": Dist("fixed", (0.0,)),
    "vane_bias_deg": Dist("fixed", (0.0,)),
    "vane_dropout_rate_hz": Dist("fixed", (0.0,)),
    "vane_outage_mean_s": Dist("fixed", (10.0,)),
    "vane_stuck_rate_per_h": Dist("fixed", (0.0,)),
}


TRACK_CHOICES = ("failures", "all", "none")
TRACK_SAMPLE = 256  # "failures": about this many other scenarios keep their tracks too


def tracked(choice: str, scenario_ids, failed, scenarios: int) -> np.ndarray:
    """Which scenarios keep their tracks (bool per id): all, none, or every failing one
    and the ids on a stride that gives TRACK_SAMPLE of the campaign's ``scenarios``
    (a rule of the id alone, so the same whatever the chunks)."""
    ids = np.asarray(scenario_ids, dtype=np.int64)
    if choice == "all":
        return np.ones(ids.shape, bool)
    if choice == "none":
        return np.zeros(ids.shape, bool)
    stride = max(1, -(-int(scenarios) // TRACK_SAMPLE))
    return np.asarray(failed, bool) | (ids % stride == 0)


@dataclass(frozen=True)
class Campaign:
    name: str
    path: Path
    mission: Mission
    scenarios: int
    seed: int
    horizon_s: float
    dt_s: float
    chunk_size: int
    record_every_s: float  # track sample interval, also the noise block (s)
    dists: dict  # column -> Dist, every varied quantity
    sha256: str  # of the campaign file and of the mission's files
    report: dict = None  # [report] thresholds: threshold, confidence, sector_deg, last_stretch_s
    gate: dict = None  # [gate] thresholds (see verify.analysis.gate)
    # horizon_s = "auto": each scenario's horizon is this multiple of its ideal time,
    # capped at horizon_s (None: every scenario has horizon_s)
    horizon_factor: float | None = None
    # explicit scenarios ([campaign] scenarios_file): one row per scenario, its id (which
    # gives its noise) and every sampled column; None: drawn from the distributions
    explicit: object = None
    # which scenarios keep their tracks (TRACK_CHOICES): "failures" (every failing one and
    # a fixed sample of TRACK_SAMPLE others), "all" or "none"
    tracks: str = "failures"

    def positions(self, scenario_ids) -> np.ndarray:
        """Where scenarios of these ids are in the campaign's order (the runner's ids):
        the ids themselves, or the rows of the explicit file that hold them."""
        ids = np.asarray(scenario_ids, dtype=np.int64)
        if self.explicit is None:
            return ids
        index = {int(v): i for i, v in enumerate(self.explicit["scenario_id"])}
        return np.array([index[int(i)] for i in ids], dtype=np.int64)

    @property
    def horizon_steps(self) -> int:
        """Steps of the longest horizon (the cap when the horizon is "auto")."""
        return int(math.ceil(self.horizon_s / self.dt_s - 1e-9))

    def scenario_horizons(self, ideal_s) -> np.ndarray:
        """Each scenario's horizon (s) from its ideal time (s): the fixed horizon, or
        horizon_factor x ideal capped at horizon_s (an unreachable ideal gets the cap)."""
        ideal_s = np.asarray(ideal_s, float)
        if self.horizon_factor is None:
            return np.full(ideal_s.shape, self.horizon_s)
        return np.minimum(self.horizon_factor * ideal_s, self.horizon_s)

    @property
    def block_steps(self) -> int:
        return max(1, int(round(self.record_every_s / self.dt_s)))

    def resolved(self) -> dict:
        """Everything that determines the results, as plain JSON (for the manifest)."""
        return {
            "name": self.name,
            "path": str(self.path),
            "mission": str(self.mission.path),
            "scenarios": self.scenarios,
            "seed": self.seed,
            "horizon_s": self.horizon_s,
            "horizon_factor": self.horizon_factor,
            "dt_s": self.dt_s,
            "chunk_size": self.chunk_size,
            "record_every_s": self.record_every_s,
            "tracks": self.tracks,
            "distributions": {k: d.describe() for k, d in self.dists.items()},
            "report": dict(self.report or {}),
            "gate": dict(self.gate or {}),
            "controller": self.controller_settings(),
            "sha256": self.sha256,
        }

    def controller_settings(self) -> dict:
        """The controller flown, for the manifest: its kind and the line follower's
        settings (model units) when it is the one."""
        m = self.mission
        if m.kind != "line_following":
            return {"kind": m.kind}
        wp = m.waypoints if isinstance(m.waypoints, str) else [list(p) for p in m.waypoints]
        return {"kind": m.kind, "line_following": m.line._asdict(), "waypoints": wp}


def _dist(t: Table, key: str, bounds: dict) -> Dist | None:
    """Read a number, [lo, hi] or {choice = [...]}; every value within ``bounds``."""
    if not t.has(key):
        t.used.add(key)
        return None
    raw = t.data[key]
    t.used.add(key)
    if isinstance(raw, dict):
        sub = t.table(key)
        values = sub.numbers("choice", required=True, min_length=1)
        sub.done()
        kind = "choice"
    elif isinstance(raw, list):
        values = t.numbers(key, length=2)
        if values[0] > values[1]:
            raise t.error(key, f"a range [lo, hi] needs lo <= hi, got {values}")
        kind = "uniform"
    else:
        values = [t.number(key)]
        kind = "fixed"
    for v in values:
        t._check_number(key, v, bounds.get("min"), bounds.get("min_open", False), bounds.get("max"))
    return Dist(kind, tuple(values))


def load_campaign(
    path, scenarios=None, seed=None, chunk_size=None, allow_no_sites=False
) -> Campaign:
    """Read and validate a campaign file and its mission; overrides come from the CLI
    (``allow_no_sites``: for design, see `load_mission`)."""
    path = Path(path)
    doc = Table(load_toml(path), path)
    c = doc.table("campaign", required=True)
    name = c.string("name", required=True)
    mission_name = c.string("mission", required=True)
    n = c.integer("scenarios", 1000, min=1, max=10**9)
    explicit_name = c.string("scenarios_file")
    s = c.integer("seed", 0, min=0, max=2**31 - 1)
    horizon_factor = None
    if c.has("horizon_s") and isinstance(c.data["horizon_s"], str):
        c.string("horizon_s", choices=("auto",))
        horizon_factor = c.number("horizon_factor", 2.0, min=HORIZON_MARGIN, max=100.0)
        horizon = c.number("horizon_max_s", 86400.0, min=0.0, min_open=True)
    else:
        horizon = c.number("horizon_s", required=True, min=0.0, min_open=True)
        for key in ("horizon_factor", "horizon_max_s"):
            if c.has(key):
                raise c.error(key, 'only with horizon_s = "auto"')
    dt = c.number("dt_s", 0.1, min=0.0, min_open=True, max=1.0)
    chunk = c.integer("chunk_size", 1024, min=1, max=1 << 20)
    record = c.number("record_every_s", 10.0, min=0.0, min_open=True)
    tracks = c.string("tracks", "failures", choices=TRACK_CHOICES)
    c.done()
    if record < dt:
        raise c.error("record_every_s", f"must be at least dt_s ({dt:g})")
    mission = load_mission(path.parent / mission_name, allow_no_sites)

    dists = dict(DEFAULTS)
    dists["wave_p11"] = Dist("fixed", (mission.boat.p11,))
    dists["start_offset_m"] = Dist("fixed", (mission.start_jitter_m,))
    dists["start_heading_deg"] = Dist("fixed", (_default_start_heading(mission),))
    tables = {}
    for (table, key), (column, bounds) in (QUANTITIES | VANE_QUANTITIES).items():
        t = tables.setdefault(table, doc.table(table))
        d = _dist(t, key, bounds)
        if d is not None:
            dists[column] = d
    rep = doc.table("report")
    report = {
        "threshold": rep.number("failure_threshold", 0.01, min=0.0, max=1.0),
        "confidence": rep.number("confidence", 0.95, min=0.5, max=0.9999),
        "sector_deg": rep.number("sector_deg", 30.0, min=1.0, max=180.0),
        "last_stretch_s": rep.number("last_stretch_s", 600.0, min=0.0, min_open=True),
    }
    rep.done()
    gate_t = doc.table("gate")
    gate = {
        "min_success": gate_t.number("min_success", 0.95, min=0.0, max=1.0),
        "max_collision": gate_t.number("max_collision", 0.01, min=0.0, max=1.0),
        "clearance_quantile": gate_t.number("clearance_quantile", 0.01, min=0.0, max=1.0),
        "min_clearance_m": gate_t.number("min_clearance_m", mission.hull_margin_m),
        "allow_unsafe_sites": _boolean(gate_t, "allow_unsafe_sites", False),
        "alpha": gate_t.number("alpha", 0.05, min=0.0, min_open=True, max=0.5),
    }
    gate_t.done()
    ctrl = doc.table("controller")
    mission = _flown(mission, ctrl, doc.table("line_following"))
    for key, (_, _, bounds) in CONTROLLER_KEYS.items():
        d = _dist(ctrl, key, bounds if bounds is not None else dict(min=2))
        if d is not None:
            if key == "sweep_n" and any(v != int(v) for v in d.values):
                raise ctrl.error(key, "must be whole numbers")
            if key in LEVELS and (d.kind == "uniform" or set(d.values) - set(LEVELS[key])):
                raise ctrl.error(key, f"must be {levels_text(key)}, or a choice of them")
            dists[f"ctrl_{key}"] = d
    for t in (*tables.values(), ctrl):
        t.done()
    doc.done()
    lo = dists.get("ctrl_sheet_min_deg")
    hi = dists.get("ctrl_sheet_max_deg")
    lo_max = max(lo.values) if lo else rad_to_deg(mission.controller.sheet_min)
    hi_min = min(hi.values) if hi else rad_to_deg(mission.controller.sheet_max)
    if lo_max >= hi_min:
        key = "sheet_max_deg" if hi else "sheet_min_deg"
        raise ctrl.error(
            key,
            f"some scenarios would have sheet_max_deg <= sheet_min_deg ({hi_min:g} <= {lo_max:g})",
        )

    explicit = None
    if explicit_name is not None:
        if c.has("scenarios"):
            raise c.error(
                "scenarios", "not with scenarios_file (the file's rows are the scenarios)"
            )
        explicit = _explicit(path, c, explicit_name, dists, max(1, round(record / dt)) * dt)
        n = len(explicit)
    if scenarios is not None:
        n = min(scenarios, n) if explicit is not None else scenarios
    if seed is not None:
        s = seed
    if chunk_size is not None:
        chunk = chunk_size
    h = hashlib.sha256(path.read_bytes())
    h.update(mission.sha256.encode())
    if explicit_name is not None:
        h.update((path.parent / explicit_name).read_bytes())
    return Campaign(
        name,
        path,
        mission,
        n,
        s,
        horizon,
        dt,
        chunk,
        record,
        dists,
        h.hexdigest(),
        report,
        gate,
        horizon_factor,
        explicit,
        tracks,
    )


def _explicit(path: Path, c: Table, name: str, dists, block_s: float):
    """The scenarios file of an explicit campaign: Parquet, one row per scenario with
    ``scenario_id`` (unique, >= 0), every sampled column and the start position."""
    import pandas as pd

    file = path.parent / name
    try:
        df = pd.read_parquet(file)
    except (OSError, ValueError) as e:
        raise c.error("scenarios_file", f"cannot read {file} as Parquet ({e})") from None
    need = ["scenario_id", *dists, "start_x_m", "start_y_m", "vane_stuck_at_s"]
    missing = [col for col in need if col not in df.columns]
    if missing:
        raise InputError(file, missing[0], "missing: an explicit scenario needs every column")
    ids = df["scenario_id"]
    if len(df) == 0 or (ids < 0).any() or ids.duplicated().any():
        raise InputError(file, "scenario_id", "needs at least one row and unique ids >= 0")
    return df[need + _splices(file, df, block_s)].reset_index(drop=True)


def _splices(file: Path, df, block_s: float) -> list[str]:
    """The noise splice columns of an explicit scenarios file (SPLICE_S), checked."""
    names, last = [], np.full(len(df), -np.inf)
    for at, src in splice_pairs(df.columns):
        if at not in df.columns or src not in df.columns:
            raise InputError(
                file, at if at not in df.columns else src, "missing: splices come in pairs"
            )
        used = df[src].to_numpy() >= 0
        t = df[at].to_numpy(dtype=np.float64)
        blocks = t / block_s
        bad = used & ~((np.abs(blocks - np.round(blocks)) < 1e-6) & (t > last) & (t >= 0))
        if bad.any():
            raise InputError(
                file, at, f"a splice time must be a multiple of {block_s:g} s, after the one before"
            )
        last = np.where(used, t, np.inf)
        names += [at, src]
    return names


def _flown(mission: Mission, ctrl: Table, lf: Table) -> Mission:
    """The mission as this campaign flies it: ``[controller] kind`` and
    ``[line_following]`` override the mission's (waypoints as a mode, "sites" or
    "route"; a list of points belongs in the mission, in its frame)."""
    from verify.missions.mission import KINDS, line_settings

    kind = ctrl.string("kind", default=mission.kind, choices=KINDS)
    line, waypoints, clearance = line_settings(lf, mission.line)
    if lf.has("waypoints") and not isinstance(waypoints, str):
        raise lf.error("waypoints", "a list of points belongs in the mission's [line_following]")
    lf.done()
    return replace(
        mission,
        kind=kind,
        line=line,
        waypoints=waypoints if lf.has("waypoints") else mission.waypoints,
        route_clearance_m=mission.route_clearance_m if clearance is None else clearance,
    )


def rewrite_campaign(source, path, mission: str, scenarios_file=None, note=None) -> None:
    """A campaign file from another one, its text (and comments) kept: its mission key
    pointed at ``mission`` and, with ``scenarios_file``, its scenarios listed in that file
    instead of drawn (the ``scenarios`` key dropped). Written atomically."""
    import re

    from verify.atomic import atomic_path

    text = Path(source).read_text()
    line = f'scenarios_file = "{scenarios_file}"\n' if scenarios_file else ""
    text, n = re.subn(
        r'(?m)^(\s*mission\s*=\s*)"[^"]*"[^\n]*\n',
        lambda mo: f'{mo.group(1)}"{mission}"\n{line}',
        text,
    )
    if n != 1:
        raise ValueError(f"{source}: cannot find the campaign's mission key")
    if scenarios_file:
        text = re.sub(r"(?m)^\s*scenarios\s*=\s*\d+[^\n]*\n", "", text, count=1)
    with atomic_path(Path(path)) as tmp:
        tmp.write_text((f"# {note}\n" if note else "") + text)


def _boolean(t: Table, key: str, default: bool) -> bool:
    value, present = t._get(key, default, False)
    if present and not isinstance(value, bool):
        raise t.error(key, "expected true or false")
    return value


def _default_start_heading(m: Mission) -> float:
    """The mission's start heading, else the first heading of the start's site (without
    sites, for design: the bearing to the target)."""
    if m.start_heading_deg is not None:
        return m.start_heading_deg
    if not m.sites:
        dx, dy = m.target[0] - m.start[0], m.target[1] - m.start[1]
        return float(math.degrees(math.atan2(dx, dy)) % 360.0)
    site = nearest_site([s.point for s in m.sites], *m.start)
    return m.sites[int(site)].headings_deg[0]


# --- sampling ---------------------------------------------------------------------------


def scenario_keys(seed: int, ids):
    """Key of each scenario: fold_in(root, id), as a [n] key array."""
    import jax

    root = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jax.numpy.asarray(ids, jax.numpy.uint32))


def stream(keys, name: str):
    """A named stream of each scenario's key."""
    import jax

    return jax.vmap(lambda k: jax.random.fold_in(k, STREAMS[name]))(keys)


def sample_columns(campaign: Campaign, ids) -> dict[str, np.ndarray]:
    """Every sampled quantity of the scenarios ``ids``, in file units (float64 columns).

    Quantity q of scenario i comes from ``fold_in(params stream of i, q)``: adding a
    varied quantity, or reordering the file, leaves the others' draws unchanged only if
    their index is kept, so indices follow the fixed order of QUANTITIES then the
    controller keys.
    """
    import jax
    import jax.numpy as jnp

    if campaign.explicit is not None:  # the rows at these positions, as they were written
        rows = campaign.explicit.iloc[np.asarray(ids, dtype=np.int64)]
        return {
            k: rows[k].to_numpy(dtype=np.int64 if k == "scenario_id" else np.float64)
            for k in rows.columns
        }
    keys = stream(scenario_keys(campaign.seed, ids), "params")
    u = {}
    for q, column in enumerate(_order()):
        if column in campaign.dists:
            u[column] = np.asarray(
                jax.vmap(
                    lambda k, q=q: jax.random.uniform(jax.random.fold_in(k, q), dtype=jnp.float32)
                )(keys),
                dtype=np.float64,
            )
    vk = stream(scenario_keys(campaign.seed, ids), "vane")
    stuck = np.asarray(jax.vmap(lambda k: jax.random.uniform(k))(vk), np.float64)
    sk = stream(scenario_keys(campaign.seed, ids), "start")
    uv = np.asarray(
        jax.vmap(lambda k: jax.random.uniform(k, (2,), dtype=jnp.float32))(sk), dtype=np.float64
    )
    return columns_from_uniforms(campaign, ids, u, (uv[:, 0], uv[:, 1]), stuck)


def _order() -> list[str]:
    """The varied quantities in the fixed order of their draws."""
    order = [col for col, _ in QUANTITIES.values()] + [f"ctrl_{k}" for k in CONTROLLER_KEYS]
    return order + [col for col, _ in VANE_QUANTITIES.values()]


def columns_from_uniforms(campaign: Campaign, ids, u: dict, start_u, stuck_u) -> dict:
    """The scenario columns (file units) from numbers in [0, 1): ``u[column]`` for each
    varied quantity (a fixed one needs none), ``start_u`` = (radius, angle) numbers of
    the start and ``stuck_u`` the vane's. `sample_columns` draws them; the searches'
    cube (`verify.rare.space`) gives them, so both map them the same way."""
    n = len(ids)
    out = {"scenario_id": np.asarray(ids, dtype=np.int64)}
    for column in _order():
        if column not in campaign.dists:
            continue
        d = campaign.dists[column]
        if d.kind == "fixed":
            out[column] = np.full(n, d.values[0])
        elif d.kind == "uniform":
            out[column] = d.values[0] + (d.values[1] - d.values[0]) * u[column]
        else:
            idx = np.minimum((u[column] * len(d.values)).astype(int), len(d.values) - 1)
            out[column] = np.asarray(d.values)[idx]
    # the time the vane sticks: exponential at the scenario's rate, by inversion
    e = -np.log1p(-np.asarray(stuck_u, np.float64))
    rate = out["vane_stuck_rate_per_h"] / 3600.0
    with np.errstate(divide="ignore", invalid="ignore"):
        out["vane_stuck_at_s"] = np.where(rate > 0.0, e / np.where(rate > 0, rate, 1.0), np.inf)
    # the start: uniform in a disc of radius start_offset_m around the mission's start
    r = out["start_offset_m"] * np.sqrt(start_u[0])
    a = 2.0 * math.pi * np.asarray(start_u[1])
    sx, sy = campaign.mission.start
    out["start_x_m"] = sx + r * np.cos(a)
    out["start_y_m"] = sy + r * np.sin(a)
    return out


def scenario_params(campaign: Campaign, cols: dict[str, np.ndarray]):
    """Model pytrees for a batch, numpy [n]: ``(boat, wind, sensors, controller, start,
    vane)``; the controller's parameters are `LineParams` for the line follower (then
    ``vane`` its `VaneParams`), else `ControllerParams` (and ``vane`` None)."""
    from model.controller import ControllerParams
    from model.environment import WindParams
    from model.sensors import SensorParams

    m = campaign.mission
    n = len(cols["scenario_id"])
    full = lambda v: np.full(n, v, dtype=np.float64)  # noqa: E731
    boat = m.boat._replace(p11=cols["wave_p11"])
    boat = type(boat)(*(v if isinstance(v, np.ndarray) else full(v) for v in boat))
    wind = WindParams(
        a0=cols["wind_speed_mps"],
        psi0=wind_from_to_psi(cols["wind_from_deg"]),
        shift_sigma=deg_to_rad(cols["wind_shift_sigma_deg"]),
        shift_tau=cols["wind_shift_tau_s"],
        gust_sigma=cols["wind_gust_sigma_mps"],
        gust_tau=cols["wind_gust_tau_s"],
    )
    sensors = SensorParams(
        gps_sigma=cols["gps_sigma_m"],
        gps_dropout_rate=cols["gps_dropout_rate_hz"],
        gps_outage_mean=cols["gps_outage_mean_s"],
        compass_sigma=deg_to_rad(cols["compass_sigma_deg"]),
        compass_bias=deg_to_rad(cols["compass_bias_deg"]),
        compass_dropout_rate=cols["compass_dropout_rate_hz"],
        compass_outage_mean=cols["compass_outage_mean_s"],
    )
    start = _start(cols)
    if m.kind == "line_following":
        from model.sensors import VaneParams

        line = type(m.line)(*(full(v) for v in m.line))
        vane = VaneParams(
            sigma=deg_to_rad(cols["vane_sigma_deg"]),
            bias=deg_to_rad(cols["vane_bias_deg"]),
            dropout_rate=cols["vane_dropout_rate_hz"],
            outage_mean=cols["vane_outage_mean_s"],
            stuck_at=cols["vane_stuck_at_s"],
        )
        return boat, wind, sensors, line, start, vane
    values = {}
    for key, (param, conv, _) in CONTROLLER_KEYS.items():
        col = f"ctrl_{key}"
        base = getattr(m.controller, param)
        if col in cols:
            v = np.array([conv(x) for x in cols[col]])
        else:
            v = np.full(n, base)
        values[param] = v.astype(np.int32) if param == "sweep_n" else v.astype(np.float64)
    return boat, wind, sensors, ControllerParams(**values), start, None


def _start(cols):
    """The boats at rest where and as the scenarios put them."""
    from model.boat import BoatState

    zero = np.zeros(len(cols["start_x_m"]))
    theta = bearing_to_math(cols["start_heading_deg"])
    return BoatState(x=cols["start_x_m"], y=cols["start_y_m"], theta=theta, v=zero, omega=zero)
