"""A results folder that cannot lie: damage, locks, full disks, signals and changed
inputs are refused with exit 2 and one line, and nothing is written or passed."""

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest
from campaign_files import finished_tiny, start_run, tiny_campaign
from clirun import run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from verify.engine.campaign import load_campaign
from verify.engine.results import read_manifest, write_manifest
from verify.engine.runner import run_campaign
from verify.errors import InputError
from verify.missions.mission import load_mission

SHORT = [("horizon_s = 900.0", "horizon_s = 300.0")]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 64-scenario campaign of the tiny bay, in chunks of 32."""
    return finished_tiny(tmp_path_factory.mktemp("integrity"))


def _copy(finished, tmp_path):
    dest = tmp_path / "copy"
    shutil.copytree(finished[1], dest)
    return dest


def _truncate(p):
    p.write_bytes(p.read_bytes()[:100])


def _garbage(p):
    p.write_bytes(b"\x00garbage\xff")


def _flip_byte(p):
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x01
    p.write_bytes(bytes(b))


def _manifest_edit(key, value):
    def edit(folder):
        m = json.loads((folder / "manifest.json").read_text())
        m[key] = value
        (folder / "manifest.json").write_text(json.dumps(m))

    return edit


DAMAGE = {
    "truncated part": (lambda f: _truncate(f / "scenarios" / "part-00001.parquet"), "bytes"),
    "garbage part": (lambda f: _garbage(f / "scenarios" / "part-00000.parquet"), "bytes"),
    "edited part": (lambda f: _flip_byte(f / "scenarios" / "part-00000.parquet"), "sha256"),
    "deleted part": (lambda f: (f / "scenarios" / "part-00001.parquet").unlink(), "missing"),
    "deleted tracks": (lambda f: (f / "tracks" / "part-00000.parquet").unlink(), "missing"),
    "edited geometry": (lambda f: _flip_byte(f / "mission" / "land.geojson"), "sha256"),
    "foreign part": (
        lambda f: shutil.copy(
            f / "scenarios" / "part-00000.parquet", f / "scenarios" / "part-00009.parquet"
        ),
        "not listed",
    ),
    "manifest not JSON": (lambda f: (f / "manifest.json").write_text("{not json"), "not JSON"),
    "manifest a list": (lambda f: (f / "manifest.json").write_text("[1, 2]"), "JSON object"),
    "seed a string": (_manifest_edit("seed", "2011"), "seed"),
    "no files list": (_manifest_edit("files", None), "files"),
    "older format": (_manifest_edit("format", 1), "format"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
@pytest.mark.parametrize("verb", ["report", "gate", "replay", "verify-results"])
def test_damage_is_refused_with_one_line(damage, verb, finished, tmp_path, capsys):
    folder = _copy(finished, tmp_path)
    make, expected = DAMAGE[damage]
    make(folder)
    before = sorted(p.relative_to(folder) for p in folder.rglob("*"))
    args = {
        "report": ["report", folder],
        "gate": ["gate", folder],
        "replay": ["replay", folder, "--scenario", "3"],
        "verify-results": ["verify-results", folder],
    }[verb]
    code, out, err = run_cli(args, capsys)
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sailverify: error: "), err
    assert expected in lines[0], lines[0]
    assert "Traceback" not in out + err and "pass" not in out.lower()
    after = sorted(p.relative_to(folder) for p in folder.rglob("*"))
    assert after == before  # nothing written: no report, no summary


def test_a_sound_folder_verifies(finished, capsys):
    code, out, err = run_cli(["verify-results", finished[1]], capsys)
    assert code == 0, err
    assert "ok       scenarios/part-00001.parquet" in out and "complete" in out


def test_gate_refuses_a_damaged_baseline(finished, tmp_path, capsys):
    base = _copy(finished, tmp_path)
    _truncate(base / "scenarios" / "part-00000.parquet")
    code, out, err = run_cli(["gate", finished[1], "--baseline", base], capsys)
    assert code == 2 and "part-00000.parquet" in err and len(err.strip().splitlines()) == 1


def test_resume_refuses_damaged_parts_and_changed_inputs(finished, tmp_path, capsys):
    c, _ = finished
    folder = _copy(finished, tmp_path)
    m = read_manifest(folder)
    m["status"] = "running"
    write_manifest(folder, m)
    _flip_byte(folder / "scenarios" / "part-00000.parquet")
    args = ["run", c, "--out", folder, "--scenarios", 64, "--chunk-size", 32, "--resume", "--quiet"]
    code, _, err = run_cli(args, capsys)
    assert code == 2 and "hash does not match" in err

    # a changed mission, then a changed campaign, are named
    work = tmp_path / "changed"
    c2 = tiny_campaign(work, SHORT)
    out = tmp_path / "out2"
    run_campaign(load_campaign(c2, scenarios=64, chunk_size=32), out, quiet=True)
    m = read_manifest(out)
    m["status"] = "running"
    write_manifest(out, m)
    mission = work / "mission.toml"
    mission.write_text(mission.read_text() + "\n# edited\n")
    args = ["run", c2, "--out", out, "--scenarios", 64, "--chunk-size", 32, "--resume", "--quiet"]
    code, _, err = run_cli(args, capsys)
    assert code == 2 and "the mission" in err and "changed" in err
    mission.write_text(mission.read_text().replace("\n# edited\n", ""))
    c2.write_text(c2.read_text() + "\n# edited\n")
    code, _, err = run_cli(args, capsys)
    assert code == 2 and "the campaign file" in err and "changed" in err


def test_a_live_lock_is_refused_and_a_stale_one_taken_over(finished, tmp_path, capsys):
    c, _ = finished
    out = tmp_path / "out"
    out.mkdir()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / ".lock").write_text(json.dumps({"pid": sleeper.pid, "host": os.uname().nodename}))
        args = ["run", c, "--out", out, "--scenarios", 64, "--chunk-size", 32, "--quiet"]
        code, _, err = run_cli(args, capsys)
        assert code == 2 and f"pid {sleeper.pid}" in err and len(err.strip().splitlines()) == 1
        assert not (out / "manifest.json").exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    code, _, err = run_cli(args, capsys)  # the holder is dead now
    assert code == 0 and "stale lock" in err
    assert not (out / ".lock").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_an_unwritable_folder_is_one_line(finished, tmp_path, capsys):
    c, _ = finished
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        args = ["run", c, "--out", out, "--scenarios", 64, "--chunk-size", 32, "--quiet"]
        code, _, err = run_cli(args, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1
    finally:
        out.chmod(0o700)


def test_a_full_disk_mid_run_is_one_line_and_resume_completes(finished, tmp_path, capsys):
    """The second part's write fails with ENOSPC (as a full filesystem does); the run
    stops with one line, keeps the first part, and --resume completes it."""
    import errno

    import verify.engine.results as R

    c, ref = finished
    out = tmp_path / "out"
    real = R.pq.write_table
    calls = {"n": 0}

    def full(table, where, **kw):
        calls["n"] += 1
        if calls["n"] == 4:  # aggregates 0, tracks 0, scenarios 0, then aggregates 1
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(table, where, **kw)

    R.pq.write_table = full
    try:
        args = ["run", c, "--out", out, "--scenarios", 64, "--chunk-size", 32, "--quiet"]
        code, _, err = run_cli(args, capsys)
    finally:
        R.pq.write_table = real
    assert code == 2 and "No space left on device" in err and "--resume" in err
    assert len(err.strip().splitlines()) == 1
    assert [p.name for p in (out / "scenarios").iterdir()] == ["part-00000.parquet"]
    assert not [p for p in out.rglob(".*.tmp")]
    code, _, err = run_cli(args + ["--resume"], capsys)
    assert code == 0, err
    import pandas as pd

    from verify.engine.results import read_scenarios

    pd.testing.assert_frame_equal(read_scenarios(ref), read_scenarios(out))


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_between_parts_and_says_how_to_resume(sig, code, finished, tmp_path):
    c, _ = finished
    out = tmp_path / "out"
    proc = start_run(c, out, scenarios=640, chunk_size=64, wait_for_part=0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    err = err.decode()
    assert proc.returncode == code, err
    assert "--resume" in err and "Traceback" not in err, err
    m = read_manifest(out)
    assert m["status"] == "running" and not (out / ".lock").exists()
    assert not [p for p in out.rglob(".*.tmp")]
    listed = {k for k in m["files"] if k.startswith("scenarios/")}
    assert listed == {f"scenarios/{p.name}" for p in (out / "scenarios").iterdir()}


# --- property tests: arbitrary TOML documents end in success or one line -------------

_scalars = st.one_of(
    st.integers(-5, 5000),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.booleans(),
    st.lists(st.floats(-400, 400), max_size=3),
)
_KEYS = {
    "mission": ["name", "frame", "nme"],
    "map": ["land", "resolution_m", "hull_margin_m"],
    "area": ["bbox"],
    "start": ["point", "heading_deg"],
    "target": ["point", "radius_m"],
    "campaign": ["mission", "scenarios", "seed", "horizon_s", "dt_s", "chunk_size"],
    "wind": ["from_deg", "speed_mps"],
    "controller": ["rudder_gain", "check_tol_deg"],
}


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(str(v), repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


@st.composite
def _edits(draw):
    table = draw(st.sampled_from(sorted(_KEYS)))
    key = draw(st.sampled_from(_KEYS[table]))
    return table, key, draw(_scalars)


def _apply(text, table, key, value):
    line = f"{key} = {_toml_value(value)}"
    lines, out, inside, done = text.splitlines(), [], False, False
    for ln in lines:
        s = ln.strip()
        if s.startswith("["):
            if inside and not done:
                out.append(line)
                done = True
            inside = s == f"[{table}]"
        if inside and s.split("=")[0].strip() == key:
            continue
        out.append(ln)
    if not done:
        out += ([] if inside else [f"[{table}]"]) + [line]
    return "\n".join(out) + "\n"


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(edits=st.lists(_edits(), min_size=1, max_size=3), garbage=st.booleans())
def test_arbitrary_mission_and_campaign_files_never_traceback(edits, garbage, tmp_path):
    work = tmp_path / f"w{abs(hash((str(edits), garbage))) % 10**9}"
    c = tiny_campaign(work)
    for table, key, value in edits:
        target = c if table in ("campaign", "wind") else work / "mission.toml"
        target.write_text(_apply(target.read_text(), table, key, value))
    if garbage:
        c.write_text(c.read_text() + "\n= ][ \x01\n")
    try:
        load_campaign(c)
        load_mission(work / "mission.toml")
    except InputError as e:
        assert "\n" not in e.line() and e.line().startswith("sailverify: error: ")
