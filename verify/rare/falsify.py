"""Search a campaign's scenario space for failures (falsification).

The cross-entropy method (Rubinstein 1999; as falsification tools such as S-TaLiRo and
Breach use it) on the campaign's cube (`verify.rare.space`): each round draws scenarios
from a product-Beta distribution (the first round: the campaign's own, uniform), runs
them through the engine (fresh ids, so fresh noise), and refits the distribution to the
elite: the scenarios of lowest robustness (`verify.engine.robustness`). The noise is
searched as well, as "go with the winners" and splitting do: most of each round
branches the nearest misses, the same run up to a little before its closest moment and
fresh noise after it (noise splices, `verify.engine.campaign.SPLICE_S`). A failure is
counted once per lineage (the id its noise begins with). The search stops at its budget
of simulated scenarios.

What it writes (DIR): ``failures.parquet`` (each failure's explicit parameters and id),
``campaign.toml`` (an explicit-scenario campaign of exactly those: `sailverify run` and
`sailverify replay` reproduce them), ``results/`` (that campaign run, a results folder
whose every scenario must fail again: the command checks it), ``falsify.json`` (the
search's rounds) and ``failures.md`` (ranked by robustness, grouped by site).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from verify.engine.campaign import SPLICE_ID, SPLICE_S, splice_pairs
from verify.errors import COMMAND_LINE, InputError
from verify.rare.space import ProductBeta, Space

ID_BASE = 1_000_000_000  # search scenarios' ids (their noise), clear of campaigns' own
ROUND = 64  # scenarios per round: small rounds adapt sooner (64: the engine's lane multiple)
ELITE = 0.1
NEAR = 8  # nearest misses kept (distinct lineages)
RETRIES = 0.75  # share of a round that goes to the nearest misses, from the second on
CHILDREN = 8  # at most this many per nearest miss and round
LEADS_S = (10.0, 30.0, 60.0, 120.0)  # a branch's fresh noise begins this long before its
# parent's closest moment (s): late enough to keep the approach, early enough to change it
STEP = 0.03  # how far a near miss's parameters move when it cannot branch (unit cube)
SPLICES = 8  # noise splices a branch may have (a branch of a branch of ...)
PROPERTIES = ("any", "collision")


def score(table: pd.DataFrame, prop: str, hull_margin_m: float) -> np.ndarray:
    """The robustness searched downhill: the engine's (any failure), or only its
    clearance part (collisions)."""
    if prop == "collision":
        return table["min_clearance_m"].to_numpy() - hull_margin_m
    return table["robustness_m"].to_numpy()


class Search:
    """The engine on explicit scenarios of one campaign, batch by batch; each scenario
    drawn gets a fresh noise id from ``first_id`` on (ids nobody else uses)."""

    def __init__(self, campaign, batch: int, first_id: int):
        from verify.engine.runner import ChunkEngine
        from verify.missions.mission import compile_mission

        self.campaign = campaign
        self.cm = compile_mission(campaign.mission)
        self.space = Space.of(campaign)
        self.engine = ChunkEngine(campaign, self.cm, batch)
        self.batch = batch
        self.simulated = 0
        self.next_id = first_id

    def fresh_ids(self, n: int) -> np.ndarray:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids

    def run(self, u, ids, splices=None) -> tuple[pd.DataFrame, pd.DataFrame]:
        """The scenarios and tracks tables of the scenarios at points ``u`` with noise
        ``ids`` (and noise splices: columns, see `verify.engine.campaign.SPLICE_S`)."""
        cols = {**self.space.columns(u, ids), **(splices or {})}
        table, tracks, _ = self.engine.run(np.arange(len(ids)), cols=cols)
        self.simulated += len(ids)
        return table.to_pandas(), tracks.to_pandas()

    def scored(self, u, ids, prop: str, splices=None):
        """The scenarios at points ``u`` of the cube with noise ``ids``: their rows, the
        robustness searched downhill (negative: a failure) and their tracks."""
        table, tracks = self.run(u, ids, splices)
        return table, score(table, prop, self.campaign.mission.hull_margin_m), tracks


def closest_times(table: pd.DataFrame, tracks: pd.DataFrame, mission) -> np.ndarray:
    """When each scenario came nearest to failing (s): the track sample nearest its
    closest point to land, or, where arriving late was nearer a failure, to the target
    (0 for a run with no sample)."""
    land = table["min_clearance_m"] - mission.hull_margin_m <= table["robustness_m"] + 1e-9
    near = pd.DataFrame(
        {
            "scenario_id": table["scenario_id"],
            "nx": np.where(land, table["min_clearance_x_m"], mission.target[0]),
            "ny": np.where(land, table["min_clearance_y_m"], mission.target[1]),
        }
    )
    t = tracks.merge(near, on="scenario_id")
    t["d"] = np.hypot(t["x_m"] - t["nx"], t["y_m"] - t["ny"])
    closest = t.loc[t.groupby("scenario_id")["d"].idxmin()].set_index("scenario_id")["t_s"]
    return closest.reindex(table["scenario_id"]).fillna(0.0).to_numpy()


@dataclass
class Candidate:
    """A scenario the search ran: its point of the cube, its noise (``chain``: from
    each time on (s), the id its noise comes from; the first entry at 0), its
    robustness and when it came nearest to failing."""

    u: np.ndarray
    chain: tuple[tuple[float, int], ...]
    rho: float
    closest_s: float

    @property
    def lineage(self) -> int:
        """The id its noise begins with: branches of one run share it."""
        return self.chain[0][1]

    def branch(self, at_s: float, new_id: int) -> tuple[tuple[float, int], ...]:
        """The noise of a branch: this one's until ``at_s``, fresh (``new_id``) after."""
        return tuple(c for c in self.chain if c[0] < at_s) + ((at_s, new_id),)


def splice_columns(chains, ids, width: int) -> dict[str, np.ndarray]:
    """The splice columns of scenarios with these noise chains and ids: a chain that is
    just the scenario's own id needs none (-1), ``width`` splices each."""
    n = len(ids)
    cols = {}
    for k in range(width):
        cols[f"{SPLICE_S}{k + 1}"] = np.zeros(n)
        cols[f"{SPLICE_ID}{k + 1}"] = np.full(n, -1, dtype=np.int64)
    for j, (chain, i) in enumerate(zip(chains, ids, strict=True)):
        if chain == ((0.0, int(i)),):
            continue
        for k, (t, src) in enumerate(chain):
            cols[f"{SPLICE_S}{k + 1}"][j] = t
            cols[f"{SPLICE_ID}{k + 1}"][j] = src
    return cols


def falsify(campaign, out, budget: int, seed: int = 0, prop: str = "any", quiet=False, log=print):
    """Cross-entropy search for failures, with branches of the nearest misses; writes
    DIR as described above and returns the search's record."""
    out = Path(out)
    if budget < 1:
        raise InputError(COMMAND_LINE, "--budget", f"must be >= 1, got {budget}")
    if prop not in PROPERTIES:
        raise InputError(COMMAND_LINE, "--property", f"one of {', '.join(PROPERTIES)}")
    batch = min(campaign.chunk_size, ROUND, budget)
    search = Search(campaign, batch, ID_BASE + seed * 10_000_000)
    if search.space.size == 0:
        raise InputError(
            campaign.path, "campaign", "nothing is varied: there is no space to search"
        )
    block_s = campaign.block_steps * campaign.dt_s
    rng = np.random.default_rng(seed)
    dist = ProductBeta.uniform(search.space.size)
    found, rounds, t0 = {}, [], time.perf_counter()
    failing = 0  # failing scenarios, branches of one run included
    near = {}  # the nearest misses: lineage -> its lowest-robustness Candidate
    while search.simulated < budget:
        n = min(batch, budget - search.simulated)
        # most of the round goes to the nearest misses: each continued from a little
        # before its closest moment with fresh noise (a branch); one that came nearest at
        # its start, or has branched SPLICES times, keeps its noise and has its parameters
        # moved a little (common random numbers make robustness nearly continuous in them)
        k = int(min(n * RETRIES, len(near) * CHILDREN))
        order = sorted(near.values(), key=lambda c: c.rho)
        parents = [order[j % len(order)] for j in range(k)]
        ids = search.fresh_ids(n)
        u = np.concatenate(
            [
                np.array([p.u for p in parents]).reshape(k, search.space.size),
                dist.sample(rng, n - k),
            ]
        )
        chains = [((0.0, int(i)),) for i in ids]
        for j, p in enumerate(parents):
            lead = rng.choice(LEADS_S)
            at = np.floor((p.closest_s - lead) / block_s) * block_s
            if at >= block_s and len(p.chain) < SPLICES:
                chains[j] = p.branch(float(at), int(ids[j]))
            else:
                chains[j] = p.chain
                u[j] = np.clip(u[j] + rng.normal(0.0, STEP, u[j].shape), 0.0, 1.0)
        table, rho, tracks = search.scored(u, ids, prop, splice_columns(chains, ids, SPLICES))
        closest = closest_times(table, tracks, campaign.mission)
        for j in range(n):
            cand = Candidate(u[j], chains[j], float(rho[j]), float(closest[j]))
            line = cand.lineage
            if rho[j] < 0:
                failing += 1
                if line not in found or rho[j] < found[line]["search_score_m"]:
                    row = table.iloc[j].to_dict()
                    first = (
                        found[line]["found_after"]
                        if line in found
                        else search.simulated - n + 1 + j
                    )
                    row.update(search_score_m=float(rho[j]), found_after=int(first))
                    found[line] = row  # one failure per lineage: its lowest robustness
            elif line not in found and (line not in near or rho[j] < near[line].rho):
                near[line] = cand
        keep = sorted((i for i in near if i not in found), key=lambda i: near[i].rho)[:NEAR]
        near = {i: near[i] for i in keep}
        fresh_rho = rho[k:]
        elite = fresh_rho <= np.quantile(fresh_rho, ELITE) if len(fresh_rho) else None
        if elite is not None and elite.sum() > 1:
            dist = dist.fitted(u[k:][elite], np.ones(int(elite.sum())))
        rounds.append(
            {
                "simulated": search.simulated,
                "failures": int((rho < 0).sum()),
                "failures_so_far": len(found),
                "failing_scenarios_so_far": failing,
                "best_score_m": float(rho.min()),
                "elite_score_m": float(np.quantile(rho, ELITE)),
            }
        )
        if not quiet:
            log(
                f"falsify: {search.simulated}/{budget} scenarios, {len(found)} failures, "
                f"lowest robustness {rho.min():.1f} m, {time.perf_counter() - t0:.0f} s"
            )
    found = list(found.values())
    failures = pd.DataFrame(found)
    record = {
        "campaign": str(campaign.path),
        "property": prop,
        "budget": budget,
        "seed": seed,
        "dimensions": list(search.space.dims),
        "simulated": search.simulated,
        "failures": len(failures),
        "failing_scenarios": failing,
        "first_failure_after": int(failures["found_after"].min()) if len(failures) else None,
        "tenth_failure_after": (
            int(np.sort(failures["found_after"])[9]) if len(failures) >= 10 else None
        ),
        "rounds": rounds,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    _write(out, campaign, search, failures, record, quiet, log)
    return record


def _write(out: Path, campaign, search: Search, failures, record, quiet, log) -> None:
    from verify.atomic import atomic_path
    from verify.engine.campaign import load_campaign, rewrite_campaign
    from verify.engine.runner import run_campaign

    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "falsify.json") as tmp:
        tmp.write_text(json.dumps(record, indent=2))
    if failures.empty:
        with atomic_path(out / "failures.md") as tmp:
            tmp.write_text(f"# No failure found in {record['simulated']} scenarios\n")
        return
    failures = failures.sort_values("search_score_m").reset_index(drop=True)
    names = [s.name for s in campaign.mission.sites]
    failures["end_site_name"] = [names[i] if names else "" for i in failures["end_site"]]
    keep = [c for c in search.space.columns(np.zeros((1, search.space.size)), [0])]
    keep += [c for c in failures.columns if c.startswith((SPLICE_S, SPLICE_ID))]
    with atomic_path(out / "failures.parquet") as tmp:
        failures[keep].to_parquet(tmp, index=False)
    mission = os.path.relpath(campaign.mission.path, out.resolve())
    rewrite_campaign(
        campaign.path, out / "campaign.toml", mission, "failures.parquet", record["campaign"]
    )
    rerun = load_campaign(out / "campaign.toml")
    run_campaign(rerun, out / "results", force=True, quiet=True, log=log)
    again = pd.read_parquet(out / "results" / "scenarios").set_index("scenario_id")
    again = again.loc[failures["scenario_id"]].reset_index()
    score_again = score(again, record["property"], campaign.mission.hull_margin_m)
    same = np.allclose(score_again, failures["search_score_m"].to_numpy(), atol=1e-6)
    record["reproduced"] = bool(same and (again["outcome"] == failures["outcome"]).all())
    with atomic_path(out / "falsify.json") as tmp:
        tmp.write_text(json.dumps(record, indent=2))
    with atomic_path(out / "failures.md") as tmp:
        tmp.write_text(_markdown(failures, record))
    if not record["reproduced"]:
        raise RuntimeError(f"{out}/results: the failures found did not all fail again")


def _markdown(failures: pd.DataFrame, record: dict) -> str:
    lines = [
        f"# {record['failures']} failures in {record['simulated']} simulated scenarios",
        "",
        f"First after {record['first_failure_after']} scenarios"
        + (
            f", the tenth after {record['tenth_failure_after']}"
            if record["tenth_failure_after"]
            else ""
        )
        + f". Reproduced by `sailverify run campaign.toml`: {record['reproduced']}.",
        "",
    ]
    for site, group in failures.groupby("end_site_name", sort=False):
        lines += [f"## {site or 'no site'}: {len(group)}", ""]
        lines += [
            "| scenario | outcome | robustness (m) | wind from | speed (m/s) | noise | replay |"
        ]
        lines += ["|---|---|---|---|---|---|---|"]
        for r in group.head(20).to_dict("records"):
            lines.append(
                f"| {r['scenario_id']} | {r['outcome']} | {r['search_score_m']:.1f} | "
                f"{r['wind_from_deg']:.0f} | {r['wind_speed_mps']:.2f} | {_noise(r)} | "
                f"`sailverify replay results --scenario {r['scenario_id']}` |"
            )
        lines.append("")
    return "\n".join(lines)


def _noise(row: dict) -> str:
    """Where a failure's noise comes from, in words (its splices)."""
    chain = [(row[t], int(row[i])) for t, i in splice_pairs(row) if row[i] >= 0]
    if not chain:
        return "its own"
    return ", then ".join(f"from {t:.0f} s id {i}" for t, i in chain)
