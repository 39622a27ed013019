"""The `sailverify` command: a thin click layer over the library.

Imports are lazy (inside each command) so that `sailverify --version` and `--help`
answer without loading JAX. Exit codes: 0 success, 1 a verdict failed, 2 bad input
(one line ``sailverify: error: <file>: <field>: <what is wrong>``, no traceback).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from verify import __version__
from verify.errors import COMMAND_LINE, EXIT_BAD_INPUT, InputError, Stopped

FIGURE_FORMATS = ("png", "svg", "pdf")
CORNERED_SHOWN = 10  # cornered sites `mission guards` names, the largest share first


class PositiveNumber(click.ParamType):
    """A finite float > 0 (click's FloatRange lets NaN through)."""

    name = "number"

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x) or x <= 0.0:
            self.fail(f"must be a finite number > 0, got {value}", param, ctx)
        return x


def _write_figure(fig, path: Path) -> None:
    """Save a matplotlib figure atomically (format from the suffix) and say so."""
    from reports.figures import save_figure
    from verify.atomic import atomic_path

    with atomic_path(path) as tmp:
        save_figure(fig, path, tmp)
    click.echo(f"wrote {path}")


def _figure_path(path: Path | None, option: str) -> Path | None:
    if path is not None and path.suffix.lower().lstrip(".") not in FIGURE_FORMATS:
        raise InputError(COMMAND_LINE, option, f"{path}: use one of .{', .'.join(FIGURE_FORMATS)}")
    return path


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="sailverify")
def cli():
    """Monte Carlo verification of wind-independent Voronoi sailboat controllers."""


@cli.command()
@click.option(
    "--wind-speed", "-a", type=PositiveNumber(), required=True, help="Wind speed a (m/s)."
)
@click.option(
    "--out", type=click.Path(dir_okay=False, path_type=Path), help="Write the table as CSV."
)
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Draw the polar (.png, .svg or .pdf).",
)
def polar(wind_speed: float, out: Path | None, plot: Path | None):
    """Steady speed of the paper's boat at each true wind angle, 0 to 180 degrees.

    Every point is an equilibrium of the model (dv/dt = domega/dt = 0, straight course)
    with the fastest mainsheet and the rudder that holds the heading; angles where no
    equilibrium exists form the no-go zone.
    """
    plot = _figure_path(plot, "--plot")
    import pandas as pd

    from model.angles import rad_to_deg
    from model.polar import no_go_angle, polar_table
    from verify.atomic import atomic_path

    table = pd.DataFrame(polar_table(wind_speed))
    no_go = rad_to_deg(no_go_angle(wind_speed))
    _print_polar(table, no_go, wind_speed)
    if out is not None:
        with atomic_path(out) as tmp:
            table.to_csv(tmp, index=False, na_rep="", float_format="%.10g")
        click.echo(f"wrote {out}")
    if plot is not None:
        from reports.figures import polar_figure

        _write_figure(polar_figure(table, no_go, wind_speed), plot)
    return 0


@cli.group()
def mission():
    """Check and draw mission files (sites, headings, land, area)."""


MISSION_ARG = click.argument("mission_file", metavar="MISSION", type=click.Path(path_type=Path))


def _compiled(mission_file: Path):
    from verify.missions.mission import compile_mission, load_mission

    return compile_mission(load_mission(mission_file))


@mission.command("check")
@MISSION_ARG
def mission_check(mission_file: Path):
    """Validate a mission and print a short static summary."""
    from verify.missions.mission_summary import summary_lines

    cm = _compiled(mission_file)
    for line in summary_lines(cm):
        click.echo(line)
    return 0


def _out_file(help_text: str):
    """The --out option of a command that writes one file."""
    return click.option(
        "--out", type=click.Path(dir_okay=False, path_type=Path), required=True, help=help_text
    )


@mission.command("margins")
@MISSION_ARG
@_out_file("Mission file to write: MISSION with each site's margin_m set.")
@click.option(
    "--cap",
    type=click.FloatRange(min=0.0),
    default=400.0,
    show_default=True,
    help="Widest margin to give (m).",
)
def mission_margins(mission_file: Path, out: Path, cap: float):
    """Give every site its own margin: the widest (of 15, 40, 80, 150, 250, 400 m) with
    which no heading of its list, sailed within 12 degrees from anywhere a boat holding
    the site can be, comes near land or the area's edge outside its cell (a wide margin
    spaces a beat's tacks in open water), and never narrower than the mission's own
    site_margin_m. Writes a copy of MISSION with margin_m set."""
    from verify.design import layout as L
    from verify.design.mission_file import write_with_margins

    cm = _compiled(mission_file)
    lists = [s.headings_deg for s in cm.mission.sites]
    floor = cm.mission.controller.site_margin  # never narrower than the one they replace
    margins = L.site_margins(cm, cm.points, lists, L.clearance(cm), cap, floor)
    write_with_margins(cm.mission, margins, out)
    widths = ", ".join(f"{int((margins == v).sum())} at {v:g} m" for v in sorted(set(margins)))
    click.echo(f"wrote {out}: {len(margins)} sites, {widths}")
    return 0


@mission.command("guards")
@MISSION_ARG
@_out_file("Mission file to write: MISSION with each site's guard_deg and guard_m set.")
@click.option(
    "--buffer-m",
    type=click.FloatRange(min=0.0, min_open=True),
    default=None,
    help="How far ahead of the boat the land must be for a heading to be given up (m; "
    "default: the mission's [guards] buffer_m, else 60). Written to [guards] buffer_m, "
    "with which design and repair compute the guards of the lists they try.",
)
def mission_guards(mission_file: Path, out: Path, buffer_m: float | None):
    """Give every heading that can reach land its shore guard: a half-plane past which
    the boat gives the heading up for the next one of its list (the fix more than
    guard_m metres from the reference point toward guard_deg). It holds every raster
    node from which the heading, sailed within 12 degrees, comes near land or the area's
    edge within --buffer-m while the boat holds the site, and as few others as a
    direction allows. Writes a copy of MISSION with guard_deg and guard_m set."""
    import numpy as np

    from verify.analysis.audit import no_go_deg
    from verify.design.guard import buffer_of, cornered, guard_keys
    from verify.design.mission_file import write_with_site_keys

    cm = _compiled(mission_file)
    if buffer_m is None:
        buffer_m = buffer_of(cm.mission)
    keys = guard_keys(cm, buffer_m)
    write_with_site_keys(cm.mission, keys, out, {("guards", "buffer_m"): float(buffer_m)})
    guarded = sum(int(np.isfinite(c).sum()) for c in keys["guard_m"] if c is not None)
    total = sum(len(s.headings_deg) for s in cm.mission.sites)
    sites = sum(c is not None for c in keys["guard_m"])
    click.echo(f"wrote {out}: {guarded} of {total} headings guarded, in {sites} sites")
    corner = cornered(cm, keys["guard_deg"], keys["guard_m"], no_go_deg(cm))
    if corner:
        click.echo(
            f"cornered: {len(corner)} sites have water where, in some wind, no heading is both "
            "sailable and within its guard (a boat there holds one onto the land or lies in "
            "irons by it); the most:"
        )
        for name, (winds, share) in list(corner.items())[:CORNERED_SHOWN]:
            ranges = ", ".join(f"{a:g}-{b:g}" for a, b in winds)
            click.echo(f"  {name}: {100 * share:.0f} % of its water, winds from {ranges}")
    return 0


@mission.command("show")
@MISSION_ARG
@_out_file("Picture to write (.png, .svg or .pdf).")
def mission_show(mission_file: Path, out: Path):
    """Draw the mission: shore, area, cells, reference points, numbered headings; and
    write the table of its sites beside the picture (OUT's name with -sites.csv)."""
    out = _figure_path(out, "--out")
    import tempfile

    from reports.figures import mission_map
    from verify.atomic import atomic_path
    from verify.missions.mission import write_geometry

    cm = _compiled(mission_file)
    with tempfile.TemporaryDirectory() as tmp:
        write_geometry(cm, tmp)
        fig = mission_map(tmp)
    _write_figure(fig, out)
    table = out.with_name(f"{out.stem}-sites.csv")
    rows = ["site,name,x_m,y_m,given_x,given_y,headings_deg,margin_m"]
    for i, site in enumerate(cm.mission.sites):
        heads = " ".join(f"{h:g}" for h in site.headings_deg)
        name = site.name.replace('"', '""')
        rows.append(
            f'{i + 1},"{name}",{site.point[0]:.1f},{site.point[1]:.1f},'
            f"{site.given[0]:.6f},{site.given[1]:.6f},{heads},"
            + ("" if site.margin_m is None else f"{site.margin_m:g}")
        )
    with atomic_path(table) as tmp_path:
        tmp_path.write_text("\n".join(rows) + "\n")
    click.echo(f"wrote {table}")
    return 0


@cli.command("audit")
@MISSION_ARG
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder for audit.json and the figures (default: audit.json here).",
)
@click.option(
    "--wind-step",
    type=click.FloatRange(1.0, 90.0),
    default=5.0,
    show_default=True,
    help="Wind direction grid (deg).",
)
@click.option("--no-sweep", is_flag=True, help="Static checks only (no engine runs).")
@click.option(
    "--campaign",
    "campaign_file",
    type=click.Path(path_type=Path),
    help="Take the sweep's wind speeds from this campaign.",
)
def audit_command(mission_file, out, wind_step, no_sweep, campaign_file):
    """Check a mission's heading assignment before deployment (exit 1 if anything fails)."""
    import json

    from verify.analysis.audit import audit, sweep_speeds
    from verify.atomic import atomic_path

    if not no_sweep:
        _use_all_cores()
    campaign = None
    if campaign_file is not None:
        from verify.engine.campaign import load_campaign

        campaign = load_campaign(campaign_file)
    cm = _compiled(mission_file)
    speeds, source = sweep_speeds(campaign)
    if not no_sweep:
        click.echo(f"wind sweep speeds: {', '.join(f'{v:g}' for v in speeds)} m/s ({source})")
    result = audit(cm, wind_step, speeds=speeds, sweep=not no_sweep)
    click.echo(
        f"audit of {cm.mission.name!r}: no-go half-angle "
        f"{result['no_go_half_angle_deg']:.1f} deg, start in {result['start_site']!r},"
        f" target in {result['target_site']!r}"
    )
    click.echo(
        f"  {'site':<22} {'geometry':<9} {'sailable':<9} {'obstacles':<10} {'progress':<9} verdict"
    )
    for s in result["sites"]:
        c = s["checks"]
        mark = lambda ok: "ok" if ok else "FAIL"  # noqa: E731
        click.echo(
            f"  {s['name']:<22} {mark(c['geometry']):<9} {mark(c['sailability']):<9} "
            f"{mark(c['obstacles']):<10} {mark(c['progress']):<9} {s['verdict']}"
            + ("" if s["on_route"] else " (not on any route)")
        )
        for r in s["unsailable_winds_deg"]:
            click.echo(f"      no sailable heading for winds from {r[0]:g} to {r[1]:g} deg")
        for a in s["aground"]:
            click.echo(
                f"      heading {a['heading_deg']:g} reaches land at {a['land_at_m']:.0f} m,"
                f" before the boat leaves the site (at {a['cell_exit_at_m']:.0f} m: its cell"
                " widened by its margin)"
            )
        for f in s["progress_failures"][:4]:
            winds = ", ".join(f"{a:g}-{b:g}" for a, b in f["winds_deg"])
            click.echo(f"      {f['reason']} for winds from {winds} deg")
    if result.get("cornered"):
        worst = ", ".join(
            f"{c['site']} ({100 * c['share']:.0f} %)" for c in result["cornered"][:CORNERED_SHOWN]
        )
        click.echo(
            f"cornered by their guards (not a verdict: where to look, `mission guards`): "
            f"{len(result['cornered'])} sites, the most: {worst}"
        )
    if "sweep" in result:
        sw = result["sweep_summary"]
        click.echo(
            f"wind sweep: {sw['reached']} of {sw['runs']} deterministic runs reach the target"
            f" (from start headings {', '.join(f'{h:g}' for h in sw['start_headings_deg'])};"
            f" {sw['excused_in_irons_at_start']} that start head to wind stay in irons, as any"
            " boat without waves would, and are not held against the mission)"
        )
        if sw["failed_winds_deg"]:
            click.echo(
                "  failing for winds from: "
                + ", ".join(f"{w:g}" for w in sw["failed_winds_deg"])
                + " deg"
            )
        if sw["causes"]:
            click.echo(
                "  causes: " + ", ".join(f"{c} {k}" for c, k in sorted(sw["causes"].items()))
            )
    path = (out or Path(".")) / "audit.json"
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(result, indent=2))
    click.echo(f"wrote {path}")
    if out is not None:
        import tempfile

        from reports.figures import mission_map, wind_rose
        from verify.missions.mission import write_geometry

        failing = [s["name"] for s in result["sites"] if s["verdict"] == "fail"]
        with tempfile.TemporaryDirectory() as tmp:
            write_geometry(cm, tmp)
            fig = mission_map(
                tmp,
                highlight=failing,
                title=f"Audit of {cm.mission.name}: failing sites outlined red",
            )
        _write_figure(fig, out / "audit_map.png")
        if "sweep" in result:
            _write_figure(wind_rose(result["sweep"]), out / "audit_wind_rose.png")
    click.echo(f"audit: {result['verdict'].upper()}")
    return 0 if result["verdict"] == "pass" else 1


@cli.command("gate")
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--baseline",
    type=click.Path(file_okay=False, path_type=Path),
    help="Results folder to compare against.",
)
@click.option(
    "--min-success",
    type=click.FloatRange(0.0, 1.0),
    help="Lowest acceptable lower bound of the arrival rate.",
)
@click.option(
    "--max-collision",
    type=click.FloatRange(0.0, 1.0),
    help="Highest acceptable upper bound of the collision rate.",
)
@click.option(
    "--clearance-quantile",
    type=click.FloatRange(0.0, 1.0),
    help="Quantile of the minimum clearance that is checked.",
)
@click.option("--min-clearance", type=float, help="Lowest acceptable clearance quantile (m).")
@click.option(
    "--allow-unsafe-sites", is_flag=True, default=None, help="Do not fail on unsafe sites."
)
def gate_command(
    folder,
    baseline,
    min_success,
    max_collision,
    clearance_quantile,
    min_clearance,
    allow_unsafe_sites,
):
    """Pass (exit 0) or fail (exit 1) a finished campaign, alone or against a baseline."""
    from verify.analysis.gate import gate

    result = gate(
        folder,
        baseline,
        {
            "min_success": min_success,
            "max_collision": max_collision,
            "clearance_quantile": clearance_quantile,
            "min_clearance_m": min_clearance,
            "allow_unsafe_sites": allow_unsafe_sites,
        },
    )
    for c in result["checks"]:
        click.echo(f"{'PASS' if c['pass'] else 'FAIL'} {c['check']}: {c['detail']}")
    click.echo(f"gate: {'pass' if result['pass'] else 'FAIL'} (summary in {folder}/summary.md)")
    return 0 if result["pass"] else 1


@cli.command("compare")
@click.argument("dir_a", type=click.Path(file_okay=False, path_type=Path))
@click.argument("dir_b", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder for compare.json, summary.md and rose.png (default: DIR_B/compare).",
)
@click.option(
    "--unpaired",
    is_flag=True,
    help="Folders of different campaigns or seeds: a two-sample test instead of pairs.",
)
@click.option(
    "--sector-deg",
    type=click.FloatRange(1.0, 180.0),
    default=45.0,
    show_default=True,
    help="Width of the wind sectors.",
)
def compare_command(dir_a: Path, dir_b: Path, out: Path | None, unpaired: bool, sector_deg):
    """Compare two results folders of the same campaign and seed, scenario by scenario.

    Arrival and collision: McNemar's exact test on the pairs where only one of the two
    succeeds, the difference of rates with its interval, by wind sector and by vane
    fault. Writes compare.json, summary.md (for CI) and rose.png.
    """
    from verify.analysis.compare import compare, markdown

    out = out if out is not None else dir_b / "compare"
    result = compare(dir_a, dir_b, out, unpaired=unpaired, sector_deg=sector_deg)
    click.echo(markdown(result), nl=False)
    click.echo(f"wrote {out}/compare.json, summary.md, rose.png")
    return 0


@cli.command("falsify")
@click.argument("campaign_file", metavar="CAMPAIGN", type=click.Path(path_type=Path))
@click.option(
    "--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Folder."
)
@click.option(
    "--budget",
    type=int,
    default=4096,
    show_default=True,
    help="Scenarios to simulate in the search, counted in boat-steps (a scenario's worth: "
    "the mean run of the campaign); a branch continued from its parent counts what it adds.",
)
@click.option("--seed", type=click.IntRange(min=0, max=100), default=0, show_default=True)
@click.option(
    "--property",
    "prop",
    type=click.Choice(["any", "collision"]),
    default="any",
    show_default=True,
    help="Search for any failure, or for collisions only.",
)
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
def falsify_command(campaign_file: Path, out: Path, budget: int, seed: int, prop: str, quiet):
    """Search the campaign's scenario space for failing scenarios (cross-entropy method).

    Writes the failures with their explicit parameters (failures.parquet), a campaign of
    exactly those (campaign.toml) and its run (results/, for `sailverify replay`), ranked
    by robustness and grouped by site (failures.md). Exit 1 when it finds any.
    """
    _use_all_cores()
    from verify.engine.campaign import load_campaign
    from verify.rare.falsify import falsify

    campaign = load_campaign(campaign_file)
    record = falsify(
        campaign, out, budget, seed, prop, quiet, log=lambda m: click.echo(m, err=True)
    )
    click.echo(
        f"falsify: {record['failures']} failures in {record['simulated']:.0f} scenarios' worth"
        + (f", the first after {record['first_failure_after']}" if record["failures"] else "")
        + f"; see {out}/failures.md"
    )
    return 1 if record["failures"] else 0


@cli.command("estimate")
@click.argument("campaign_file", metavar="CAMPAIGN", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for estimate.json and estimate.md (a results folder of the campaign: "
    "its report then shows both figures).",
)
@click.option(
    "--method",
    type=click.Choice(["is", "splitting"]),
    default="is",
    show_default=True,
    help="is: importance sampling with a cross-entropy proposal (steers the parameters); "
    "splitting: adaptive multilevel splitting on the clearance to land (steers the noise "
    "as well; collisions only).",
)
@click.option(
    "--budget",
    type=int,
    default=None,
    help="is: scenarios in all [default: 8192]; splitting: runs at the first level, over "
    "8 independent estimates [default: 4096] (the runs continued after it are counted in "
    "the result, in scenario equivalents).",
)
@click.option("--seed", type=click.IntRange(min=0, max=100), default=0, show_default=True)
@click.option(
    "--property",
    "prop",
    type=click.Choice(["any", "collision"]),
    default=None,
    help="The failure whose probability is estimated [default: any for is, collision for "
    "splitting, which estimates collisions only].",
)
def estimate_command(campaign_file: Path, out: Path, method, budget, seed, prop):
    """Estimate a small failure probability (importance sampling or splitting): the
    estimate, its interval, and its cost beside plain Monte Carlo's for the same error."""
    _use_all_cores()
    from verify.engine.campaign import load_campaign
    from verify.rare import splitting
    from verify.rare.estimate import estimate, markdown

    if method == "splitting" and prop == "any":
        raise InputError(
            COMMAND_LINE,
            "--property",
            "splitting estimates collisions only (--property collision): it needs a score "
            "that grows along a run toward the failure, and a timeout has none",
        )
    campaign = load_campaign(campaign_file)
    log = lambda m: click.echo(m, err=True)  # noqa: E731
    if budget is None:  # each method's own default (a budget of 0 is refused, not replaced)
        budget = 4096 if method == "splitting" else 8192
    if method == "splitting":
        result = splitting.estimate(campaign, out, budget, seed, log=log)
    else:
        result = estimate(campaign, out, budget, seed, prop or "any", log=log)
    click.echo(markdown(result), nl=False)
    return 0


@cli.command("export-c")
@MISSION_ARG
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for the C files.",
)
def export_c(mission_file: Path, out: Path):
    """Write the mission's on-board controller as C99 for the microcontroller."""
    from verify.export_c import export_c as write

    cm = _compiled(mission_file)
    if cm.mission.kind != "voronoi":
        raise InputError(
            mission_file,
            "controller.kind",
            f"export-c writes the Voronoi controller only; this mission flies {cm.mission.kind!r}",
        )
    for path in write(cm, out):
        click.echo(f"wrote {path}")
    return 0


@cli.group("map")
def map_group():
    """Real shorelines (GSHHG)."""


@map_group.command("extract")
@click.option("--bbox", required=True, help="Box W,S,E,N in degrees (lon, lat).")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="GeoJSON to write.",
)
def map_extract(bbox: str, out: Path):
    """Write the land polygons inside a box from the GSHHG full-resolution shorelines."""
    from verify.atomic import atomic_path
    from verify.missions.geography import extract_land, parse_bbox, write_geojson

    box = parse_bbox(bbox)
    land = extract_land(box)
    with atomic_path(out) as tmp:
        n = write_geojson(land, out, {"source": "GSHHG 2.3 full resolution, level 1 (land)"}, tmp)
    click.echo(f"wrote {out}: {n} land polygons inside {bbox}")
    return 0


@cli.command()
@click.argument("campaign_file", metavar="CAMPAIGN", type=click.Path(path_type=Path))
@click.option(
    "--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Results folder."
)
@click.option("--scenarios", type=click.IntRange(min=1), help="Override the number of scenarios.")
@click.option("--seed", type=click.IntRange(min=0, max=2**31 - 1), help="Override the seed.")
@click.option("--chunk-size", type=click.IntRange(min=1), help="Scenarios per chunk (memory).")
@click.option("--resume", is_flag=True, help="Finish an interrupted campaign in OUT.")
@click.option("--force", is_flag=True, help="Discard what OUT holds and start over.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option(
    "--until-decided",
    is_flag=True,
    help="Stop after the chunk that decides the gate's arrival and collision checks "
    "(anytime-valid bounds).",
)
@click.option(
    "--max-scenarios",
    type=click.IntRange(min=1),
    help="With --until-decided: the most scenarios to run (default: the campaign's).",
)
@click.option(
    "--cluster",
    metavar="ADDRESS",
    help="Run the chunks on Ray: 'local' (start one here), 'auto' or HOST:PORT (connect).",
)
def run(
    campaign_file,
    out,
    scenarios,
    seed,
    chunk_size,
    resume,
    force,
    quiet,
    until_decided,
    max_scenarios,
    cluster,
):
    """Run a Monte Carlo campaign into a results folder (Parquet + manifest)."""
    if cluster is not None and until_decided:
        raise InputError(
            COMMAND_LINE,
            "--cluster",
            "not with --until-decided (the stopping rule needs the chunks in order)",
        )
    if cluster is None:
        _use_all_cores()
    else:
        from verify.engine.cluster import require_ray

        require_ray()
    from verify.analysis.summary import outcome_lines
    from verify.engine.campaign import load_campaign
    from verify.engine.runner import run_campaign

    if max_scenarios is not None:
        if not until_decided:
            raise InputError(COMMAND_LINE, "--max-scenarios", "only with --until-decided")
        if scenarios is not None:
            raise InputError(COMMAND_LINE, "--max-scenarios", "give --scenarios or this, not both")
        scenarios = max_scenarios
    campaign = load_campaign(campaign_file, scenarios, seed, chunk_size)
    _stop_on_signals()
    manifest = run_campaign(
        campaign,
        out,
        resume=resume,
        force=force,
        quiet=quiet,
        log=lambda m: click.echo(m, err=True),
        until_decided=until_decided,
        cluster=cluster,
    )
    for line in outcome_lines(out, manifest):
        click.echo(line)
    return 0


def _design_options(f):
    f = click.option(
        "--cluster",
        metavar="ADDRESS",
        help="Evaluate the candidates on Ray: 'local', 'auto' or HOST:PORT (see run).",
    )(f)
    f = click.option("--force", is_flag=True, help="Replace what OUT holds.")(f)
    f = click.option("--quiet", is_flag=True, help="No progress on stderr.")(f)
    f = click.option(
        "--seed",
        type=click.IntRange(min=0, max=2**31 - 1),
        help="Seed of the training scenarios (default: the campaign's + 1; the campaign's "
        "own seed is kept for the validation).",
    )(f)
    f = click.option(
        "--budget-minutes",
        type=float,
        default=15.0,
        show_default=True,
        help="Time for the search (the validation run comes after it).",
    )(f)
    f = click.option(
        "--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Folder."
    )(f)
    return click.argument("campaign_file", metavar="CAMPAIGN", type=click.Path(path_type=Path))(f)


def _design_run(what, campaign_file, out, budget_minutes, seed, quiet, force, cluster):
    if cluster is None:
        _use_all_cores()
    else:
        from verify.engine.cluster import require_ray

        require_ray()
    from verify.design import command

    _stop_on_signals()
    code, result = getattr(command, what)(
        campaign_file,
        out,
        budget_minutes,
        seed,
        quiet,
        force,
        log=lambda m: click.echo(m, err=True),
        cluster=cluster,
    )
    v = result["validation"]
    r, c = v["reached"], v["collision"]
    click.echo(
        f"{what}: {result['sites']} sites, search {result['search_s'] / 60:.1f} min; validation "
        f"(seed {result['validation_seed']}, {v['scenarios']} scenarios): reached "
        f"{100 * r['rate']:.2f} % [{100 * r['lower']:.2f}, {100 * r['upper']:.2f}], collision "
        f"{100 * c['rate']:.2f} % [{100 * c['lower']:.2f}, {100 * c['upper']:.2f}]"
    )
    for check in v["gate"]["checks"]:
        click.echo(f"  {'pass' if check['pass'] else 'FAIL'} {check['check']}: {check['detail']}")
    click.echo(f"gate: {'PASS' if code == 0 else 'FAIL'}; wrote {out}")
    return code


@cli.command("design")
@_design_options
def design_command(campaign_file, out, budget_minutes, seed, quiet, force, cluster):
    """Design a mission's sites and headings with the engine in the loop."""
    return _design_run("design", campaign_file, out, budget_minutes, seed, quiet, force, cluster)


@cli.command("repair")
@_design_options
def repair_command(campaign_file, out, budget_minutes, seed, quiet, force, cluster):
    """Repair a mission's unsafe sites (headings first, then splits), before and after."""
    return _design_run("repair", campaign_file, out, budget_minutes, seed, quiet, force, cluster)


@cli.command()
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@click.option("--threshold", type=click.FloatRange(0.0, 1.0), help="Failure-rate threshold.")
@click.option(
    "--sector", "sector_deg", type=click.FloatRange(1.0, 180.0), help="Wind sector width (deg)."
)
def report(folder, threshold, sector_deg):
    """Statistics, figures and an HTML report of a finished results folder."""
    from reports.report import write_report

    overrides = {
        k: v for k, v in (("threshold", threshold), ("sector_deg", sector_deg)) if v is not None
    }
    summary, index = write_report(folder, overrides)
    click.echo(
        f"verdict: {summary['verdict']}"
        + (f" (unsafe: {', '.join(summary['unsafe_sites'])})" if summary["unsafe_sites"] else "")
    )
    for o, r in summary["outcomes"].items():
        click.echo(
            f"  {o:<10} {100 * r['rate']:6.2f} % [{100 * r['lower']:.2f}, {100 * r['upper']:.2f}]"
        )
    click.echo(f"wrote {index}")
    return 0


@cli.command()
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenario", type=click.IntRange(min=0), required=True, help="Scenario id.")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write the per-step trace (Parquet).",
)
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Draw the track on the mission map (.png, .svg or .pdf).",
)
def replay(folder, scenario, out, plot):
    """Re-simulate one scenario of a campaign alone, at full rate."""
    plot = _figure_path(plot, "--plot")
    from verify.atomic import atomic_path
    from verify.engine.runner import replay_scenario

    row, replayed, trace, campaign, cm = replay_scenario(folder, scenario)
    click.echo(
        f"scenario {scenario}: wind from {row['wind_from_deg']:.1f} deg at "
        f"{row['wind_speed_mps']:.3f} m/s"
    )
    click.echo(
        f"  campaign: {row['outcome']} at {row['end_time_s']:.1f} s, "
        f"min clearance {row['min_clearance_m']:.1f} m"
    )
    click.echo(
        f"  replay:   {replayed['outcome']} at {replayed['end_time_s']:.1f} s, "
        f"min clearance {replayed['min_clearance_m']:.1f} m ({len(trace)} steps)"
    )
    if out is not None:
        with atomic_path(out) as tmp:
            trace.to_parquet(tmp, index=False)
        click.echo(f"wrote {out}")
    if plot is not None:
        from reports.figures import track_figure

        fig = track_figure(
            Path(folder) / "mission",
            trace,
            f"scenario {scenario}: "
            f"{replayed['outcome']} at {replayed['end_time_s']:.0f} s, wind from "
            f"{row['wind_from_deg']:.0f} deg",
        )
        _write_figure(fig, plot)
    same = (
        replayed["outcome"] == row["outcome"]
        and abs(replayed["end_time_s"] - row["end_time_s"]) < 1e-6
    )
    return 0 if same else 1


def _stop_on_signals() -> None:
    """SIGTERM and Ctrl-C stop a run between two parts, with a resume hint."""
    from verify.engine.runner import stop_on_signals

    stop_on_signals()


def _require_service():
    try:
        import fastapi  # noqa: F401
        import httpx  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as e:
        raise InputError(
            COMMAND_LINE,
            "serve",
            f"the service needs {e.name}: pip install -e '.[service]'",
        ) from None


@cli.command("serve")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option("--port", type=click.IntRange(0, 65535), default=8000, show_default=True)
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("sailverify-data"),
    show_default=True,
    help="Job store (SQLite) and results folders.",
)
@click.option(
    "--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Jobs at once."
)
@click.option("--cluster", metavar="ADDRESS", help="Run the jobs' chunks on Ray (see run).")
@click.option(
    "--token-file",
    type=click.Path(dir_okay=False, path_type=Path),
    help="The write token (default: DATA/token, made and printed at first start).",
)
@click.option("--private", is_flag=True, help="Reads need the token too.")
@click.option(
    "--max-scenarios", type=click.IntRange(min=1), help="Most scenarios one job may ask for."
)
@click.option(
    "--max-upload-mb", type=click.FloatRange(min=0.001), help="Most megabytes of files per job."
)
def serve(host, port, data, workers, cluster, token_file, private, max_scenarios, max_upload_mb):
    """The verification service: submit campaigns over HTTP, watch them, read the reports."""
    _require_service()
    import dataclasses

    import uvicorn

    from verify.service.app import ServiceConfig, create_app, load_token
    from verify.service.uploads import Limits

    if cluster is not None:
        from verify.engine.cluster import require_ray

        require_ray()
    token, made = load_token(data, token_file)
    limits = Limits()
    if max_scenarios is not None:
        limits = dataclasses.replace(limits, scenarios=max_scenarios)
    if max_upload_mb is not None:
        b = int(max_upload_mb * 2**20)
        limits = dataclasses.replace(limits, job_bytes=b, file_bytes=min(b, limits.file_bytes))
    if made:
        click.echo(f"write token (kept in {data / 'token'}): {token}", err=True)
    config = ServiceConfig(data, token, private, workers, cluster, limits)
    click.echo(f"sailverify serve: http://{host}:{port}/ (data in {data})", err=True)
    uvicorn.run(create_app(config), host=host, port=port, log_level="warning")
    return 0


@cli.command("submit")
@click.argument(
    "campaign_file", metavar="CAMPAIGN", required=False, type=click.Path(path_type=Path)
)
@click.option("--server", required=True, help="The service's URL, e.g. http://127.0.0.1:8000.")
@click.option(
    "--shipped", metavar="NAME", help="Run a campaign folder shipped with the server instead."
)
@click.option(
    "--token-file",
    type=click.Path(dir_okay=False, path_type=Path),
    help="The server's token (default: $SAILVERIFY_TOKEN).",
)
@click.option("--scenarios", type=click.IntRange(min=1), help="Override the number of scenarios.")
@click.option("--seed", type=click.IntRange(min=0, max=2**31 - 1), help="Override the seed.")
@click.option("--wait", is_flag=True, help="Follow the job to its end (progress on stderr).")
@click.option("--gate", is_flag=True, help="Wait, then gate the job (exit codes as gate's).")
@click.option("--baseline", metavar="JOB", help="With --gate: a finished job to compare against.")
def submit_command(
    campaign_file, server, shipped, token_file, scenarios, seed, wait, gate, baseline
):
    """Send a campaign (with its mission and land files) to a `sailverify serve`."""
    _require_service()
    from verify.service.client import read_token, submit

    if (campaign_file is None) == (shipped is None):
        raise InputError(COMMAND_LINE, "CAMPAIGN", "give a campaign file or --shipped NAME")
    if baseline is not None and not gate:
        raise InputError(COMMAND_LINE, "--baseline", "only with --gate")
    return submit(
        server,
        read_token(token_file),
        campaign_file,
        shipped,
        scenarios,
        seed,
        wait=wait,
        gate=gate,
        baseline=baseline,
    )


@cli.command("verify-results")
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
def verify_results(folder):
    """Check a results folder against its manifest: every file's size, sha256 and rows.

    Prints one line per file; exit 0 when everything matches, 2 when anything is damaged,
    missing, unlisted or unfinished (aggregates that differ are reported, not fatal:
    `sailverify report` rewrites them).
    """
    from verify.engine import results as R

    m = R.check_manifest(folder)
    bad = []
    for name, entry in sorted(m["files"].items()):
        try:
            R.verify_file(folder, name, entry)
            click.echo(f"ok       {name}")
        except InputError as e:
            bad.append(e)
            click.echo(f"DAMAGED  {name}: {e.field}: {e.message}")
    for name, entry in sorted((m.get("aggregates") or {}).items()):
        try:
            R.verify_file(folder, name, entry)
            click.echo(f"ok       {name}")
        except InputError as e:
            click.echo(f"stale    {name}: {e.field}: {e.message} (sailverify report rewrites it)")
    if bad:
        raise bad[0]
    R.check_folder(folder, hashes=False)  # unlisted parts, unfinished runs
    click.echo(f"{folder}: {len(m['files'])} files match the manifest; the run is complete")
    return 0


def _use_all_cores() -> None:
    from verify.engine.cores import use_all_cores

    use_all_cores()


def _print_polar(table, no_go_deg: float, wind_speed: float) -> None:
    click.echo(f"Polar of the paper's boat, wind speed a = {wind_speed:g} m/s")
    click.echo(
        f"{'twa_deg':>8} {'speed_mps':>10} {'sheet_deg':>10} {'rudder_deg':>11} {'vmg_mps':>8}"
    )
    for row in table.itertuples():
        if math.isfinite(row.speed_mps):
            click.echo(
                f"{row.twa_deg:8.0f} {row.speed_mps:10.3f} {row.sheet_deg:10.2f}"
                f" {row.rudder_deg:11.2f} {row.vmg_mps:8.3f}"
            )
        else:
            click.echo(f"{row.twa_deg:8.0f} {'-':>10} {'-':>10} {'-':>11} {'-':>8}")
    best = table.loc[table["vmg_mps"].idxmax()]
    click.echo(f"no-go half-angle: {no_go_deg:.1f} deg (no steady state closer to the wind)")
    click.echo(f"best upwind VMG: {best.vmg_mps:.3f} m/s at {best.twa_deg:.0f} deg")


def _usage_line(e: click.UsageError) -> str:
    """One line for a click usage error: the offending option (or command) as the field."""
    param = getattr(e, "param", None)
    if param is not None and getattr(param, "opts", None):
        field = max(param.opts, key=len)
    elif getattr(e, "option_name", None):
        field = e.option_name
    else:
        field = e.ctx.command_path if e.ctx is not None else "sailverify"
    message = " ".join(e.format_message().split())
    return InputError(COMMAND_LINE, field, message).line()


def main(argv=None) -> None:
    """Entry point: run the command, turn bad input into one line and exit code 2."""
    try:
        rv = cli.main(args=argv, prog_name="sailverify", standalone_mode=False)
    except InputError as e:
        click.echo(e.line(), err=True)
        sys.exit(EXIT_BAD_INPUT)
    except click.exceptions.NoArgsIsHelpError as e:
        click.echo(e.ctx.get_help() if e.ctx is not None else e.format_message())
        sys.exit(0)
    except click.UsageError as e:
        click.echo(_usage_line(e), err=True)
        sys.exit(EXIT_BAD_INPUT)
    except click.ClickException as e:
        click.echo(f"sailverify: error: {e.format_message()}", err=True)
        sys.exit(e.exit_code)
    except click.Abort:
        click.echo("sailverify: interrupted", err=True)
        sys.exit(130)
    except Stopped as e:
        click.echo(f"sailverify: {e.message}", err=True)
        sys.exit(e.code)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":
    main()
