"""Search a campaign's scenario space for failures (falsification).

The cross-entropy method (Rubinstein 1999; as falsification tools such as S-TaLiRo and
Breach use it) on the campaign's cube (`verify.rare.space`): each round draws scenarios
from a product-Beta distribution (the first round: the campaign's own, uniform), runs
them through the engine (fresh ids, so fresh noise), and refits the distribution to the
elite: the scenarios of lowest robustness (`verify.engine.robustness`). The noise is
searched as well, as "go with the winners" and splitting do: most of each round
branches the nearest misses, the same run up to a little before its closest moment and
fresh noise after it (noise splices, `verify.engine.campaign.SPLICE_S`), continued from
the parent's saved state there rather than simulated again from the start, and stopped
soon after the moment the parent came nearest to land (`verify.rare.branches`). A
failure is counted once per lineage (the id its noise begins with). The search stops at
its budget of simulated scenarios, counted in scenarios' worth of boat-steps (a branch
costs what it adds).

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from verify.engine.campaign import SPLICE_ID, SPLICE_S, splice_pairs
from verify.errors import COMMAND_LINE, InputError
from verify.rare.branches import Resume
from verify.rare.space import ProductBeta, Space

ID_BASE = 1_000_000_000  # search scenarios' ids (their noise), clear of campaigns' own
ROUND = 64  # scenarios per round: small rounds adapt sooner (64: the engine's lane multiple)
ELITE = 0.1
NEAR = 8  # nearest misses kept (distinct lineages)
RETRIES = 0.75  # share of a round that goes to the nearest misses, from the second on
CHILDREN = 8  # at most this many per nearest miss and round
LEADS_S = (10.0, 30.0, 60.0, 120.0)  # a branch's fresh noise begins this long before its
# parent's closest moment (s): late enough to keep the approach, early enough to change it
AFTER_S = 120.0  # a branch of a run that came near land stops this long after that moment
# (s), unless it ended sooner: past the approach it was branched for, it costs and tells little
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
    """The engine on explicit scenarios of one campaign, batch by batch, each lane from
    its start or continued from a saved state (`verify.rare.branches`); each scenario
    drawn gets a fresh noise id from ``first_id`` on (ids nobody else uses).

    Its cost, ``simulated``, is in scenarios' worth: boat-steps simulated over the mean
    length of a run of the campaign's own distribution (the first batch's, all drawn
    from it), so that a branch that continues its parent costs only what it adds."""

    def __init__(self, campaign, batch: int, first_id: int, branches: bool = True):
        from verify.engine.runner import ChunkEngine
        from verify.missions.mission import compile_mission
        from verify.rare.branches import BlockRuns

        self.campaign = campaign
        self.cm = compile_mission(campaign.mission)
        self.space = Space.of(campaign)
        # without branches, the campaign's own engine: no states kept, every run whole
        self.runs = BlockRuns(campaign, self.cm, batch) if branches else None
        self.engine = None if branches else ChunkEngine(campaign, self.cm, batch)
        self.steps = 0
        self.unit = None  # boat-steps of a mean run of the campaign's distribution
        self.started = 0  # runs begun (fresh or continued)
        self.next_id = first_id

    @property
    def simulated(self) -> float:
        return self.steps / self.unit if self.unit else 0.0

    def fresh_ids(self, n: int) -> np.ndarray:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids

    def scored(self, u, ids, prop: str, splices=None, resume=None):
        """The scenarios at points ``u`` of the cube with noise ``ids`` (and noise
        splices: columns, see `verify.engine.campaign.SPLICE_S`; ``resume``: where each
        begins, `verify.rare.branches.Resume` or None): their rows, the robustness
        searched downhill (negative: a failure; a run stopped early is judged on its
        clearance alone), the `Blocks` they passed through and each one's cost
        (scenarios' worth)."""
        cols = {**self.space.columns(u, ids), **(splices or {})}
        if self.runs is not None:
            table, blocks, steps, cut = self.runs.run(cols, resume or [None] * len(ids))
        else:
            table, _, _ = self.engine.run(np.arange(len(ids)), cols=cols)
            table, blocks = table.to_pandas(), None
            steps, cut = table["boat_steps"].to_numpy(), np.zeros(len(ids), bool)
        self.steps += int(steps.sum())
        if self.unit is None:
            self.unit = max(float(steps.mean()), 1.0)
        self.started += len(ids)
        rho = score(table, prop, self.campaign.mission.hull_margin_m)
        clearance = score(table, "collision", self.campaign.mission.hull_margin_m)
        return table, np.where(cut, clearance, rho), blocks, steps / self.unit


@dataclass
class Candidate:
    """A scenario the search ran: its point of the cube, its noise (``chain``: from
    each time on (s), the id its noise comes from; the first entry at 0), its
    robustness, when it came nearest to failing (s) and whether to land (else to the
    target: a late arrival), and its saved states (block -> the state at its start) at
    the times its branches may begin."""

    u: np.ndarray
    chain: tuple[tuple[float, int], ...]
    rho: float
    closest_s: float
    to_land: bool = True
    states: dict = field(default_factory=dict)

    def branch(self, at_s: float, new_id: int) -> tuple[tuple[float, int], ...]:
        """The noise of a branch: this one's until ``at_s``, fresh (``new_id``) after."""
        return tuple(c for c in self.chain if c[0] < at_s) + ((at_s, new_id),)


def branch_block(closest_s: float, lead_s: float, block_s: float) -> int:
    """The block at whose start a branch's fresh noise begins: the last one at least
    ``lead_s`` before the closest moment."""
    return int(np.floor((closest_s - lead_s) / block_s + 1e-9))


def _candidate(u, chain, rho, to_land, blocks, lane, parent, block_s) -> Candidate:
    """Lane ``lane`` of a round as a near miss, with the states its branches may begin
    from: its own, and before the block it was continued from, its ``parent``'s (the
    same run up to there; None: it ran from its start)."""
    b = blocks.closest_block(lane, to_land)
    if b is not None:
        closest_s = (b + 1) * block_s
    else:  # nearest where it began: at its start, or in the stretch its parent ran
        closest_s = parent.closest_s if parent is not None else 0.0
    first = int(blocks.first[lane])
    states = {} if parent is None else {a: x for a, x in parent.states.items() if a <= first}
    for lead in LEADS_S:
        at = branch_block(closest_s, lead, block_s)
        if at >= 1 and at not in states:
            state = blocks.state(lane, at - 1)
            if state is not None:
                states[at] = state
    return Candidate(u, chain, rho, closest_s, to_land, states)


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
        n = int(min(batch, max(1, np.ceil(budget - search.simulated))))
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
        resume = [None] * n
        for j, p in enumerate(parents):
            at = branch_block(p.closest_s, rng.choice(LEADS_S), block_s)
            if at >= 1 and len(p.chain) < SPLICES:
                chains[j] = p.branch(at * block_s, int(ids[j]))
                if at in p.states:  # continued from the parent's state, not from 0
                    # a branch after a close approach to land is over soon after it
                    stop = int(np.ceil((p.closest_s + AFTER_S) / block_s))
                    resume[j] = Resume(p.states[at], at, stop if p.to_land else None)
            else:
                chains[j] = p.chain
                u[j] = np.clip(u[j] + rng.normal(0.0, STEP, u[j].shape), 0.0, 1.0)
        before = search.simulated
        table, rho, blocks, cost = search.scored(
            u, ids, prop, splice_columns(chains, ids, SPLICES), resume
        )
        clearance = score(table, "collision", campaign.mission.hull_margin_m)
        land = (prop == "collision") | (clearance <= rho + 1e-9)
        for j in range(n):
            line = chains[j][0][1]  # the lineage: the id its noise begins with
            if rho[j] < 0:
                failing += 1
                if line not in found or rho[j] < found[line]["search_score_m"]:
                    row = table.iloc[j].to_dict()
                    spent = before + cost[: j + 1].sum()  # scenarios' worth, this one's in
                    first = (
                        (found[line]["found_after"], found[line]["found_after_steps"])
                        if line in found
                        else (int(np.ceil(spent - 1e-9)), int(round(spent * search.unit)))
                    )
                    row.update(
                        search_score_m=float(rho[j]),
                        found_after=first[0],
                        found_after_steps=first[1],
                    )
                    found[line] = row  # one failure per lineage: its lowest robustness
            elif line not in found and (line not in near or rho[j] < near[line].rho):
                parent = parents[j] if j < k and resume[j] is not None else None
                near[line] = _candidate(
                    u[j], chains[j], float(rho[j]), bool(land[j]), blocks, j, parent, block_s
                )
        keep = sorted((i for i in near if i not in found), key=lambda i: near[i].rho)[:NEAR]
        near = {i: near[i] for i in keep}
        fresh_rho = rho[k:]
        elite = fresh_rho <= np.quantile(fresh_rho, ELITE) if len(fresh_rho) else None
        if elite is not None and elite.sum() > 1:
            dist = dist.fitted(u[k:][elite], np.ones(int(elite.sum())))
        rounds.append(
            {
                "simulated": round(search.simulated, 1),
                "runs": search.started,
                "failures": int((rho < 0).sum()),
                "failures_so_far": len(found),
                "failing_scenarios_so_far": failing,
                "best_score_m": float(rho.min()),
                "elite_score_m": float(np.quantile(rho, ELITE)),
            }
        )
        if not quiet:
            log(
                f"falsify: {search.simulated:.0f}/{budget} scenarios' worth ({search.started} "
                f"runs), {len(found)} failures, "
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
        "simulated": round(search.simulated, 1),
        "runs": search.started,
        "boat_steps": search.steps,
        "plain_run_steps": search.unit,
        "failures": len(failures),
        "failing_scenarios": failing,
        "first_failure_after": int(failures["found_after"].min()) if len(failures) else None,
        "tenth_failure_after": (
            int(np.sort(failures["found_after"])[9]) if len(failures) >= 10 else None
        ),
        # the same in boat-steps (a benchmark divides them by its own plain runs' mean)
        "first_failure_after_steps": (
            int(failures["found_after_steps"].min()) if len(failures) else None
        ),
        "tenth_failure_after_steps": (
            int(np.sort(failures["found_after_steps"])[9]) if len(failures) >= 10 else None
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
            tmp.write_text(f"# No failure found in {record['simulated']:.0f} scenarios' worth\n")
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
        f"# {record['failures']} failures in {record['simulated']:.0f} scenarios' worth "
        f"simulated ({record['runs']} runs)",
        "",
        f"First after {record['first_failure_after']} scenarios' worth"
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
