"""The gate: a sound mission passes; seeded defects and regressions fail; exit codes."""

import json

import pytest
from campaign_files import NORTH_SHORE, purpose_built, tiny_campaign, unfinished_copy
from clirun import run_cli

from verify.engine.campaign import load_campaign
from verify.engine.runner import run_campaign


def _sound(folder, n=400):
    """A beam reach straight to a target 1 km away, in open water: every boat arrives."""
    return purpose_built(
        folder,
        "sound",
        start=(1000, 1500),
        target=(2000, 1500),
        headings=(90, 150),
        wind_from=0,
        n=n,
        horizon=900.0,
    )


def _run(campaign, out):
    run_campaign(load_campaign(campaign), out, quiet=True)
    return out


@pytest.fixture(scope="module")
def sound(tmp_path_factory):
    d = tmp_path_factory.mktemp("sound")
    return _run(_sound(d), d / "out")


def test_sound_mission_passes(sound, capsys):
    code, out, err = run_cli(["gate", sound], capsys)
    assert code == 0, out + err
    assert out.count("PASS") == 4 and "gate: pass" in out
    summary = json.loads((sound / "summary.json").read_text())
    assert summary["gate"]["pass"] is True
    assert "| gate check | result |" in (sound / "summary.md").read_text()


AUTO = '"auto"'  # a fair horizon (2 ideal times): a timeout then says something
SEEDED = {
    # the site's two headings are 10 degrees apart and the wind blows from between them
    "narrow headings": dict(
        start=(1000, 1500), target=(1000, 2500), headings=(0, 10), wind_from=5, horizon=AUTO
    ),
    # a heading straight at the shore from the cell beside it
    "heading at the shore": dict(
        start=(500, 1000),
        target=(3800, 1000),
        headings=(90, 60),
        wind_from=270,
        land=NORTH_SHORE,
        horizon=1800.0,
        area="0.0, 0.0, 4000.0, 3000.0",
        extra_sites=[("at the shore", (2500, 1000), (0, 30))],
    ),
    # two sites that send the boat back and forth
    "back and forth": dict(
        start=(500, 1000),
        target=(1000, 2800),
        headings=(90, 100),
        wind_from=0,
        horizon=AUTO,
        extra_sites=[("back", (1500, 1000), (270, 260))],
    ),
}


@pytest.mark.parametrize("defect", list(SEEDED))
def test_seeded_defects_fail_the_gate(defect, sound, tmp_path, capsys):
    out = _run(purpose_built(tmp_path, defect, n=64, **SEEDED[defect]), tmp_path / "out")
    code, text, err = run_cli(["gate", out, "--baseline", sound], capsys)
    assert code == 1, text + err
    assert "FAIL success" in text and "FAIL no regression" in text
    if defect == "heading at the shore":
        assert "FAIL collision" in text and "newly unsafe: at the shore" in text


def test_thresholds_from_the_gate_table_and_the_command_line(tmp_path, capsys):
    lenient = (
        "[compass]",
        "[gate]\nmin_success = 0.0\nmax_collision = 1.0\n"
        "min_clearance_m = -1e9\nallow_unsafe_sites = true\n\n[compass]",
    )
    short = 'horizon_s = "auto"\nhorizon_factor = 1.5'  # the shortest fair horizon
    c = tiny_campaign(tmp_path / "c", [("horizon_s = 900.0", short), lenient])
    out = _run(load_campaign(c, scenarios=64, chunk_size=64).path, tmp_path / "out")
    code, text, _ = run_cli(["gate", out], capsys)
    assert code == 0, text
    code, text, _ = run_cli(["gate", out, "--min-success", "0.99"], capsys)
    assert code == 1 and "FAIL success" in text and "needs >= 99.00 %" in text


def test_gate_refuses_an_unfinished_campaign(sound, tmp_path, capsys):
    copy = unfinished_copy(sound, tmp_path / "copy")
    code, _, err = run_cli(["gate", copy], capsys)
    assert code == 2 and "not finished" in err
    code, _, err = run_cli(["gate", sound, "--baseline", tmp_path / "nothing"], capsys)
    assert code == 2 and "--baseline" in err
