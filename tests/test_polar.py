"""The polar: real equilibria of the model, the fastest sheet, analytic limits, the command."""

import math

import pandas as pd
import pytest
from scipy.optimize import fsolve

from model import reference
from model.boat import BoatParams
from model.controller import ControllerParams
from model.polar import no_go_angle, polar_table, steady_state
from verify.cli import main

P = BoatParams()
DEG = math.pi / 180


def _ref_derivatives(twa, v, u1, u2, a, p=P):
    """dv/dt and domega/dt from the independent scalar model, wind toward psi = 0."""
    s = {"x": 0.0, "y": 0.0, "theta": math.pi - twa, "v": v, "omega": 0.0}
    d = reference.boat_derivatives(s, u1, u2, a, 0.0, 0.0, p._asdict())
    return d["v"], d["omega"]


@pytest.fixture(scope="module")
def table():
    return pd.DataFrame(polar_table(1.0))


def test_every_point_is_an_equilibrium_of_the_model(table):
    sailable = table.dropna(subset=["speed_mps"])
    assert len(sailable) >= 30
    for row in sailable.itertuples():
        dv, dw = _ref_derivatives(
            row.twa_deg * DEG, row.speed_mps, row.rudder_rad, row.sheet_rad, 1.0
        )
        assert abs(dv) < 1e-9 and abs(dw) < 1e-9, row
        assert abs(row.rudder_rad) <= math.pi / 4 + 1e-12
        assert 0.0 <= row.sheet_rad <= math.pi / 3 + 1e-12


def test_the_chosen_sheet_is_the_fastest(table):
    # An independent solve (scipy fsolve on the scalar model) at neighbouring sheets never
    # finds a faster straight-line equilibrium.
    for twa_deg in (45, 90, 135):
        row = table.set_index("twa_deg").loc[twa_deg]
        for du in (-2 * DEG, -0.5 * DEG, 0.5 * DEG, 2 * DEG):
            u2 = row.sheet_rad + du
            if not 0.0 <= u2 <= math.pi / 3:
                continue
            sol, info, ok, _ = fsolve(
                lambda z: _ref_derivatives(twa_deg * DEG, z[0], z[1], u2, 1.0),  # noqa: B023
                [row.speed_mps, row.rudder_rad],
                full_output=True,
            )
            if ok == 1 and abs(sol[1]) <= math.pi / 4:
                assert sol[0] <= row.speed_mps * (1 + 1e-5)  # a flat maximum, 0.05 deg grid


def test_speed_scales_with_wind_and_trim_does_not():
    for twa in (40 * DEG, 100 * DEG, 170 * DEG):
        s1, s3 = steady_state(twa, 1.0), steady_state(twa, 3.0)
        assert s3.speed == pytest.approx(3 * s1.speed, rel=1e-9)
        assert s3.sheet == pytest.approx(s1.sheet) and s3.rudder == pytest.approx(s1.rudder)


def test_without_sail_torque_the_polar_is_analytic():
    # p6 = p7 = 0: the sail makes no yaw torque, the rudder stays at 0, and the best sheet
    # is half the wind angle: v = (p4/p2) a sin^2(twa/2), within the sheet's range
    # (clipped: v = (p4/p2) a sin(twa - u2) sin(u2)).
    p = P._replace(p6=0.0, p7=0.0)
    cp = ControllerParams()
    smin, smax = cp.sheet_min, cp.sheet_max
    for twa_deg in (20, 30, 60, 100, 150, 180):
        twa = twa_deg * DEG
        s = steady_state(twa, 2.0, p)
        u2 = min(max(twa / 2, smin), smax)
        expect = p.p4 / p.p2 * 2.0 * math.sin(twa - u2) * math.sin(u2)
        assert s.rudder == pytest.approx(0.0, abs=1e-12)
        assert s.speed == pytest.approx(expect, rel=1e-5)
        assert s.sheet == pytest.approx(u2, abs=0.06 * DEG)
    # and the sail fills as soon as the wind angle exceeds the smallest sheet
    assert no_go_angle(1.0, p) == pytest.approx(smin, abs=0.1 * DEG)


def test_no_go_half_angle_is_the_edge_of_the_steady_states():
    nogo = no_go_angle(1.0)
    assert 15 * DEG < nogo < 35 * DEG  # the paper: "less than 60 degrees" for the full cone
    assert math.isfinite(steady_state(nogo + 0.1 * DEG).speed)
    assert math.isnan(steady_state(nogo - 0.1 * DEG).speed)


def test_polar_command_writes_csv_and_plot(tmp_path, capsys):
    out, plot = tmp_path / "p" / "polar.csv", tmp_path / "p" / "polar.png"
    with pytest.raises(SystemExit) as e:
        main(["polar", "--wind-speed", "1", "--out", str(out), "--plot", str(plot)])
    assert e.value.code == 0
    text = capsys.readouterr().out
    t = pd.read_csv(out)
    assert {"twa_deg", "speed_mps", "sheet_rad", "rudder_rad"} <= set(t.columns)
    assert list(t["twa_deg"]) == list(range(0, 181, 5))
    assert t.loc[t.twa_deg <= 20, "speed_mps"].isna().all()  # empty where no steady state
    assert t.loc[t.twa_deg >= 25, "speed_mps"].gt(0).all()
    nogo = math.degrees(no_go_angle(1.0))
    assert f"no-go half-angle: {nogo:.1f} deg" in text
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 20_000
    assert sorted(p.name for p in out.parent.iterdir()) == [
        "polar.csv",
        "polar.png",
    ]  # no temp files
