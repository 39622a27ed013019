"""The controller gets itself out of trouble, without waves: the pinned-downwind deadlock,
a stall inside the no-go zone, and GPS noise along a cell edge. Each case is run with the
paper's literal controller (`preset = "paper"`), which must show the trouble, and with the
defaults, which must get out of it; the tracks come from `replay` (every step)."""

import numpy as np
import pytest
from campaign_files import preset_run

from verify.engine.results import read_scenarios
from verify.engine.runner import replay_scenario

PRESETS = ["paper", "sailverify"]


def _run(folder, preset, **kw):
    """Rows and the replayed trace of scenario 0."""
    out = preset_run(folder, preset, **kw)
    rows = read_scenarios(out)
    _, _, trace, _, _ = replay_scenario(out, 0)
    return rows, trace


def _bearing_gap(h, target):
    return np.abs((np.asarray(h) - target + 180.0) % 360.0 - 180.0)


@pytest.mark.parametrize("preset", PRESETS)
def test_the_pinned_downwind_deadlock_recovers(preset, tmp_path):
    """Wind from 90 at 0.3 m/s, headings [70, 10], start heading 0 (the issue's case): the
    boat stalls toward 70, spins to 270 and, with the sheet tight, its sail holds it there
    against the rudder. The paper's controller stays pinned for the hour; ours steps the
    sheet until the rudder wins, then sails 10 (outside the no-go zone) and makes way."""
    rows, tr = _run(
        tmp_path,
        preset,
        start=(1500, 300),
        target=(2900, 2900),
        headings=(70, 10),
        wind_from=90,
        horizon=3000.0,
        n=2,
        start_heading=0.0,
    )
    on_10 = (_bearing_gap(tr["heading_deg"], 10.0) < 15.0) & (tr["speed_mps"] > 0.3)
    if preset == "paper":
        late = tr[tr["t_s"] > 1500]
        assert np.median(_bearing_gap(late["heading_deg"], 270.0)) < 20.0  # pinned downwind
        assert on_10.mean() < 0.05 and rows["heading_switches"].iloc[0] > 10
    else:
        # a long stretch on heading 10 at speed, carrying the boat north
        assert on_10.sum() * 0.1 > 600.0, on_10.sum()
        assert tr["y_m"].max() - tr["y_m"].iloc[0] > 1500.0
        assert rows["heading_switches"].iloc[0] <= 3


@pytest.mark.parametrize("preset", PRESETS)
def test_a_stall_inside_the_no_go_zone_is_given_up_quickly(preset, tmp_path):
    """Wind from 0, headings [10, 60], start heading 60: the boat gathers way, turns to
    its first heading, inside the no-go zone (22 deg), and stalls there. The stall check
    gives it up within 2 stall windows (60 s) of GPS time; the paper's course check only
    after the grace period and window (150 s)."""
    rows, tr = _run(
        tmp_path,
        preset,
        start=(1500, 300),
        target=(2900, 2900),
        headings=(10, 60),
        wind_from=0,
        horizon=900.0,
        n=2,
        start_heading=60.0,
    )
    first = tr["t_s"][tr["heading_idx"] == 1].min()
    if preset == "paper":
        assert first >= 150.0
    else:
        assert first <= 60.5, first
        # and the boat then makes way on the sailable heading
        after = tr[tr["t_s"] > first + 120]
        assert (after["speed_mps"] > 0.3).mean() > 0.5


@pytest.mark.parametrize("preset", PRESETS)
def test_a_boat_in_irons_bears_away_and_sails(preset, tmp_path):
    """Wind from 0, no waves, no wind shift, headings [10, 60], start heading 20: the boat
    luffs up onto 10, inside the no-go zone, and comes to rest 9 deg off the wind. There
    the model's sail is slack for every sheet of the search (it is slack within the
    sheet's angle of the wind) and the rudder has no water to bite on: the paper's
    controller lies in irons for the rest of the run. Ours (with irons_memory_s = 600, off
    by default) finds the boat with no way on,
    takes its compass as the wind's estimate, holds the sheet flat (the sail draws,
    and its torque bears the bow away) and sails away from where it lay (at 1547, 327).
    (On heading 60 with the search's tightest sheets, 15 to 20 deg, the sail's torque
    then beats the rudder and the boat loops for a while before the search eases the
    sheet: the sail search's own trouble, left for the mission's sheet_min to avoid.)"""
    rows, tr = _run(
        tmp_path,
        preset,
        start=(1500, 300),
        target=(2900, 2900),
        headings=(10, 60),
        wind_from=0,
        horizon=900.0,
        n=2,
        start_heading=20.0,
        controller="" if preset == "paper" else "irons_memory_s = 600.0",  # off by default
    )
    late = tr[tr["t_s"] > 400]
    if preset == "paper":
        in_irons = _bearing_gap(late["heading_deg"], late["wind_from_deg"]) < 12.0
        assert late["speed_mps"].max() < 0.05 and in_irons.all()
    else:
        assert (late["speed_mps"] > 0.3).mean() > 0.8
        assert np.hypot(late["x_m"].iloc[-1] - 1547.0, late["y_m"].iloc[-1] - 327.0) > 300.0


@pytest.mark.parametrize("irons_sheet", [5.0, None])
def test_a_boat_steered_exactly_head_to_wind_is_turned_off_it(irons_sheet, tmp_path):
    """Wind from 0, no waves, headings [0, 60], start heading 20: the rudder steers the
    boat onto 0, exactly head to wind, as it loses way, and it comes to rest there (the
    audit's calm sweep does this whenever a heading equals the wind's direction). With the
    sheet held at 5 deg after the stall (the default before) the sail stays slack within
    5 deg of the wind, the rudder has no water speed, and the boat lies there for good;
    hauled flat (the default now), the sail draws however near the wind the bow lies, its
    torque turns the bow off the wind and the boat sails its next heading."""
    lines = ["irons_memory_s = 600.0"]
    if irons_sheet is not None:
        lines.append(f"irons_sheet_deg = {irons_sheet}")
    rows, tr = _run(
        tmp_path,
        "sailverify",
        start=(1500, 300),
        target=(2900, 2900),
        headings=(0, 60),
        wind_from=0,
        horizon=900.0,
        n=2,
        start_heading=20.0,
        controller="\n".join(lines),
    )
    still = tr[(tr["t_s"] > 100) & (tr["speed_mps"] < 0.02)]
    assert not still.empty  # it did come to rest, head to wind
    assert _bearing_gap(still["heading_deg"].iloc[0], 0.0) < 3.0
    late = tr[tr["t_s"] > 600]
    gone = np.hypot(late["x_m"] - still["x_m"].iloc[0], late["y_m"] - still["y_m"].iloc[0])
    if irons_sheet:
        assert late["speed_mps"].max() < 0.05 and gone.max() < 30.0  # the wind's drift
        assert (_bearing_gap(late["heading_deg"], 0.0) < 5.0).all()
    else:
        assert (late["speed_mps"] > 0.3).mean() > 0.5 and gone.iloc[-1] > 150.0


@pytest.mark.parametrize("preset", PRESETS)
def test_a_close_hauled_sweep_stops_before_the_sheets_that_stop_the_boat(preset, tmp_path):
    """Wind from 0, heading 50 (close-hauled; under way from the start): the sweep goes
    from 15 to 60 deg of sheet, and at 50 and more the sail is slack this near the wind,
    so the paper's whole sweep brings the boat to a stop; ours (with sweep_stop = 0.5, off
    by default) ends the sweep at the first trial at half the best speed and climbs from
    the best, keeping way on."""
    rows, tr = _run(
        tmp_path,
        preset,
        start=(1500, 300),
        target=(2900, 2900),
        headings=(50, 120),
        wind_from=0,
        horizon=240.0,
        n=2,
        start_heading=50.0,
        controller="" if preset == "paper" else "sweep_stop = 0.5",  # off by default
    )
    sweep = tr[(tr["t_s"] > 20.0) & (tr["t_s"] < 200.0)]
    if preset == "paper":
        assert sweep["speed_mps"].min() < 0.1
    else:
        assert sweep["speed_mps"].min() > 0.25, sweep["speed_mps"].min()


@pytest.mark.parametrize("preset", PRESETS)
def test_gps_noise_along_a_cell_edge_does_not_flip_the_site(preset, tmp_path):
    """Two sites 200 m apart north-south, both steering east, the boat starting on the
    edge between them; 3 m of GPS noise. The paper's nearest-site rule flips at nearly
    GPS fix; with the 15 m margin the site changes a handful of times at most."""
    rows, _ = _run(
        tmp_path,
        preset,
        start=(300, 1600),
        target=(2900, 2900),
        headings=(90, 60),
        wind_from=0,
        horizon=900.0,
        n=4,
        sites=[("south", (300, 1500), (90, 60)), ("north", (300, 1700), (90, 120))],
        extra_campaign="\n[gps]\nsigma_m = 3.0\n",
    )
    changes = rows["site_changes"]
    if preset == "paper":
        assert changes.min() > 40
    else:
        assert changes.max() <= 5, list(changes)


def _benchmark(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("off_deg, sheet_deg", [(0.0, 60.0), (0.0, 45.0), (90.0, 60.0)])
def test_the_integral_rudder_removes_the_steady_heading_error(off_deg, sheet_deg):
    """With the sheet eased the sail's torque leaves a proportional rudder 2 to 8 deg off
    its target (benchmarks/rudder_integral.py prints the whole table); ki = 0.3 removes
    it, and with ki = 0 the rudder is exactly the paper's proportional one."""
    steady = _benchmark("rudder_integral").steady_error
    p = steady(off_deg, sheet_deg, 0.0, 0.3)
    i = steady(off_deg, sheet_deg, 0.3, 0.3)
    assert abs(p) > 2.0 and abs(i) < 0.2, (p, i)
