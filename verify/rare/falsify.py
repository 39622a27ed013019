"""Search a campaign's scenario space for failures (falsification).

The cross-entropy method (Rubinstein 1999; as falsification tools such as S-TaLiRo and
Breach use it) on the campaign's cube (`verify.rare.space`): each round draws a
population of scenarios from a product-Beta distribution (the first round: the
campaign's own, uniform), runs them through the engine (fresh ids, so fresh noise), and
refits the distribution to the elite: the scenarios of lowest robustness
(`verify.engine.robustness`; the lowest 10 %, or every failure once there are more).
Every scenario with negative robustness is a failure found. The search stops at its
budget of simulated scenarios.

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
from pathlib import Path

import numpy as np
import pandas as pd

from verify.errors import COMMAND_LINE, InputError
from verify.rare.space import ProductBeta, Space

ID_BASE = 1_000_000_000  # search scenarios' ids (their noise), clear of campaigns' own
ELITE = 0.1
NEAR = 32  # nearest misses kept (distinct noise ids)
STEP = 0.03  # how far a near miss's parameters move (on the unit cube)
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

    def run(self, u, ids) -> pd.DataFrame:
        table, _, _ = self.engine.run(np.arange(len(ids)), cols=self.space.columns(u, ids))
        self.simulated += len(ids)
        return table.to_pandas()

    def scored(self, u, ids, prop: str) -> tuple[pd.DataFrame, np.ndarray]:
        """The scenarios at points ``u`` of the cube with noise ``ids``: their rows and
        the robustness searched downhill (negative: a failure)."""
        table = self.run(u, ids)
        return table, score(table, prop, self.campaign.mission.hull_margin_m)


def falsify(campaign, out, budget: int, seed: int = 0, prop: str = "any", quiet=False, log=print):
    """Cross-entropy search for failures; writes DIR as described above and returns the
    search's record."""
    out = Path(out)
    if budget < 1:
        raise InputError(COMMAND_LINE, "--budget", f"must be >= 1, got {budget}")
    if prop not in PROPERTIES:
        raise InputError(COMMAND_LINE, "--property", f"one of {', '.join(PROPERTIES)}")
    batch = min(campaign.chunk_size, 256, budget)
    search = Search(campaign, batch, ID_BASE + seed * 10_000_000)
    if search.space.size == 0:
        raise InputError(
            campaign.path, "campaign", "nothing is varied: there is no space to search"
        )
    rng = np.random.default_rng(seed)
    dist = ProductBeta.uniform(search.space.size)
    found, rounds, t0 = {}, [], time.perf_counter()
    near = {}  # the nearest misses: noise id -> (robustness, point of the cube)
    while search.simulated < budget:
        n = min(batch, budget - search.simulated)
        # half the round: the nearest misses again, each with its own noise and its
        # parameters moved a little (common random numbers make robustness nearly
        # continuous in them, so a near miss is often a step from a failure)
        k = min(n // 2, len(near))
        order = sorted(near, key=lambda i: near[i][0])
        pick = np.array([order[j % max(len(order), 1)] for j in range(k)], dtype=np.int64)
        moved = np.array([near[i][1] for i in pick]).reshape(k, search.space.size)
        moved = np.clip(moved + rng.normal(0.0, STEP, moved.shape), 0.0, 1.0)
        fresh = dist.sample(rng, n - k)
        u = np.concatenate([moved, fresh])
        ids = np.concatenate([pick, search.fresh_ids(n - k)])
        table, rho = search.scored(u, ids, prop)
        for j in range(n):
            i = int(ids[j])
            if rho[j] < 0 and (i not in found or rho[j] < found[i]["search_score_m"]):
                row = table.iloc[j].to_dict()
                first = found[i]["found_after"] if i in found else search.simulated - n + 1 + j
                row.update(search_score_m=float(rho[j]), found_after=int(first))
                found[i] = row  # one failure per noise id: its lowest robustness
            elif i not in found and (i not in near or rho[j] < near[i][0]):
                near[i] = (float(rho[j]), u[j])
        keep = sorted((i for i in near if i not in found), key=lambda i: near[i][0])[:NEAR]
        near = {i: near[i] for i in keep}
        fresh_rho = rho[k:]
        elite = fresh_rho <= np.quantile(fresh_rho, ELITE) if len(fresh_rho) else None
        if elite is not None and elite.sum() > 1:
            dist = dist.fitted(fresh[elite], np.ones(int(elite.sum())))
        rounds.append(
            {
                "simulated": search.simulated,
                "failures": int((rho < 0).sum()),
                "failures_so_far": len(found),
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
        lines += ["| scenario | outcome | robustness (m) | wind from | speed (m/s) | replay |"]
        lines += ["|---|---|---|---|---|---|"]
        for r in group.head(20).itertuples():
            lines.append(
                f"| {r.scenario_id} | {r.outcome} | {r.search_score_m:.1f} | "
                f"{r.wind_from_deg:.0f} | {r.wind_speed_mps:.2f} | "
                f"`sailverify replay results --scenario {r.scenario_id}` |"
            )
        lines.append("")
    return "\n".join(lines)
