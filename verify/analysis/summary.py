"""Short text summaries of a results folder for the terminal."""

from __future__ import annotations

from verify.engine.results import outcome_counts


def outcome_lines(folder, manifest) -> list[str]:
    """Outcomes with counts and rates, and the engine's throughput."""
    counts = outcome_counts(folder)
    n = counts.total()
    lines = [f"{manifest['campaign']['name']}: {n} scenarios in {folder}"]
    for outcome in manifest["outcomes"]:
        k = int(counts.get(outcome, 0))
        lines.append(f"  {outcome:<10} {k:>7}  {100.0 * k / max(n, 1):6.2f} %")
    t = manifest["timings"]
    if t.get("engine_s"):
        rate = t["boat_steps"] / t["engine_s"] / 1e6
        lines.append(
            f"  engine {t['engine_s']:.1f} s (compile {t.get('compile_s', 0):.1f} s), "
            f"{t['boat_steps'] / 1e6:.1f} M boat-steps, {rate:.2f} M/s"
        )
    return lines
