"""What the report needs from the tracks, counted chunk by chunk while they are whole.

A campaign keeps the tracks of only some scenarios (``[campaign] tracks``), so the figures
and statistics that need every boat's track are counted by the runner from each chunk's
full tracks before they are cut, and written as the chunk's part of
``OUT/aggregates/``: rows of (``what``, ``index``, ``value``), summed over the parts:

- ``coverage`` / ``coverage_failed``: boat-time (s) per cell of a fixed COVERAGE_BINS x
  COVERAGE_BINS grid over the operating area (padded by COVERAGE_PAD of its size), all
  scenarios / the failing ones; ``index`` = row * COVERAGE_BINS + column (row: y).
- ``switches``: heading switches per site (same site, new heading index between two
  track samples); ``index`` = the site.
- ``last_stretch_site``: for each timeout, the site it spent most of its last
  ``last_stretch_s`` in (the campaign's, recorded in the manifest's ``aggregates_grid``),
  where its failure is attributed; ``index`` = the scenario id, ``value`` = the site.

The report and `analyze` read these, not the tracks, so their cost does not grow with
what the tracks would have been. Sparse: only non-zero cells are written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

COVERAGE_BINS = 160
COVERAGE_PAD = 0.05


def coverage_grid(area_bounds, last_stretch_s: float) -> dict:
    """The coverage grid of a mission and the campaign's last stretch, as the manifest
    records them."""
    return {
        "bins": COVERAGE_BINS,
        "bounds": [float(v) for v in area_bounds],
        "last_stretch_s": float(last_stretch_s),
    }


def coverage_edges(grid: dict) -> tuple[np.ndarray, np.ndarray]:
    """(x edges, y edges) of a coverage grid (m, local frame): the area's bounds, padded."""
    w, s, e, n = grid["bounds"]
    bins = int(grid["bins"])
    px, py = COVERAGE_PAD * (e - w), COVERAGE_PAD * (n - s)
    return np.linspace(w - px, e + px, bins + 1), np.linspace(s - py, n + py, bins + 1)


def switches_by_site(scenario_id, t_s, site, heading_idx, n_sites: int) -> np.ndarray:
    """Heading switches seen in track samples (same site, new heading index), per site."""
    out = np.zeros(n_sites)
    if len(scenario_id) == 0:
        return out
    order = np.lexsort((np.asarray(t_s), np.asarray(scenario_id)))
    sid = np.asarray(scenario_id)[order]
    site = np.asarray(site)[order]
    hidx = np.asarray(heading_idx)[order]
    same = sid[1:] == sid[:-1]
    switch = same & (site[1:] == site[:-1]) & (hidx[1:] != hidx[:-1]) & (site[1:] >= 0)
    np.add.at(out, site[1:][switch], 1)
    return out


def last_stretch_sites(scenario_id, t_s, site, ids, ends, last_stretch_s: float) -> dict:
    """{id: the site scenario ``id`` (of ``ids``, ending at ``ends`` s) spent most samples
    in during its last ``last_stretch_s`` s (ties: the lowest site)}; an id with no sample
    in a site there is left out."""
    import pandas as pd

    ids, ends = np.asarray(ids, np.int64), np.asarray(ends, np.float64)
    if len(ids) == 0:
        return {}
    order = np.argsort(ids)
    ids, ends = ids[order], ends[order]
    sid, t, site = (np.asarray(a) for a in (scenario_id, t_s, site))
    pos = np.clip(np.searchsorted(ids, sid), 0, len(ids) - 1)
    mine = (ids[pos] == sid) & (site >= 0)
    last = mine & (t > ends[pos] - last_stretch_s)
    modal = (
        pd.DataFrame({"scenario_id": sid[last], "site": site[last]})
        .groupby(["scenario_id", "site"])
        .size()
        .reset_index(name="n")
        .sort_values(["scenario_id", "n", "site"], ascending=[True, False, True])
        .drop_duplicates("scenario_id")
    )
    return dict(zip(modal["scenario_id"].tolist(), modal["site"].tolist(), strict=True))


def chunk_aggregates(
    tracks: pa.Table,
    failed_ids,
    edges,
    n_sites: int,
    sample_s: float,
    timeouts,
    last_stretch_s: float,
) -> pa.Table:
    """The aggregate rows of one chunk from its full tracks (one sample = ``sample_s`` of
    boat-time), the ids of its failing scenarios and its timeouts' (ids, horizons in s)."""
    sid = tracks.column("scenario_id").to_numpy()
    x = tracks.column("x_m").to_numpy().astype(np.float64)
    y = tracks.column("y_m").to_numpy().astype(np.float64)
    failed = np.isin(sid, np.asarray(list(failed_ids), dtype=sid.dtype))
    what, index, value = [], [], []
    for name, sel in (("coverage", slice(None)), ("coverage_failed", failed)):
        h, _, _ = np.histogram2d(y[sel], x[sel], bins=[edges[1], edges[0]])
        cells = np.flatnonzero(h)
        what += [name] * len(cells)
        index.append(cells)
        value.append(h.ravel()[cells] * sample_s)
    sw = switches_by_site(
        sid,
        tracks.column("t_s").to_numpy(),
        tracks.column("site").to_numpy(),
        tracks.column("heading_idx").to_numpy(),
        n_sites,
    )
    sites = np.flatnonzero(sw)
    what += ["switches"] * len(sites)
    index.append(sites)
    value.append(sw[sites])
    owner = last_stretch_sites(
        sid,
        tracks.column("t_s").to_numpy(),
        tracks.column("site").to_numpy(),
        *timeouts,
        last_stretch_s,
    )
    what += ["last_stretch_site"] * len(owner)
    index.append(np.fromiter(owner.keys(), np.int64, len(owner)))
    value.append(np.fromiter(owner.values(), np.float64, len(owner)))
    return pa.table(
        {
            "what": pa.array(what, pa.string()),
            "index": pa.array(np.concatenate(index).astype(np.int64)),
            "value": pa.array(np.concatenate(value).astype(np.float64)),
        }
    )


def read_aggregates(folder, manifest: dict) -> dict | None:
    """The summed aggregates of a results folder, or None for a folder from before they
    existed (its tracks are all there). Keys: coverage, coverage_failed ([y, x] boat-time
    in s), edges ((x, y) in m), switches ([site]), last_stretch ({timeout id: site}, for
    the manifest's ``last_stretch_s``), last_stretch_s."""
    import pandas as pd

    from verify.engine.results import AGG

    grid = manifest.get("aggregates_grid")
    parts = sorted((Path(folder) / AGG).glob("part-*.parquet"))
    if grid is None:
        return None
    df = (
        pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True)
        if parts
        else pd.DataFrame({"what": [], "index": [], "value": []})
    )
    sums = df.groupby(["what", "index"])["value"].sum()
    bins = int(grid["bins"])
    out = {"edges": coverage_edges(grid)}
    for name in ("coverage", "coverage_failed"):
        h = np.zeros(bins * bins)
        if name in sums.index.get_level_values(0):
            s = sums.loc[name]
            h[s.index.to_numpy(dtype=np.int64)] = s.to_numpy()
        out[name] = h.reshape(bins, bins)
    sw = np.zeros(len(manifest["mission"]["sites"]))
    if "switches" in sums.index.get_level_values(0):
        s = sums.loc["switches"]
        sw[s.index.to_numpy(dtype=np.int64)] = s.to_numpy()
    out["switches"] = sw
    names = sums.index.get_level_values(0)
    last = sums.loc["last_stretch_site"] if "last_stretch_site" in names else pd.Series(dtype=float)
    out["last_stretch"] = {int(k): int(v) for k, v in last.items()}
    out["last_stretch_s"] = grid.get("last_stretch_s")
    return out
