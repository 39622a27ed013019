"""The command line: fast --version, one-line errors with exit code 2, nothing half-written."""

import subprocess
import sys

import pytest
from clirun import run_cli as run

from verify import __version__


def test_version_does_not_load_jax():
    code = "import sys, verify.cli; verify_ok = 'jax' not in sys.modules; print(verify_ok)"
    assert (
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.strip()
        == "True"
    )
    out = subprocess.run(
        [sys.executable, "-m", "verify.cli", "--version"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert __version__ in out


def test_help_lists_the_polar_command(capsys):
    code, out, _ = run(["--help"], capsys)
    assert code == 0 and "polar" in out
    code, out, _ = run([], capsys)
    assert code == 0 and "polar" in out


@pytest.mark.parametrize(
    "args, field",
    [
        (["polar", "--wind-speed", "-1"], "--wind-speed"),
        (["polar", "--wind-speed", "0"], "--wind-speed"),
        (["polar", "--wind-speed", "nan"], "--wind-speed"),
        (["polar", "--wind-speed", "inf"], "--wind-speed"),
        (["polar", "--wind-speed", "fast"], "--wind-speed"),
        (["polar"], "--wind-speed"),
        (
            ["polar", "--wind-speed", "1", "--plot", "{tmp}/polar.jpg", "--out", "{tmp}/p.csv"],
            "--plot",
        ),
        (["polar", "--wind-sped", "1"], "--wind-sped"),
        (["sail"], "sailverify"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(args, field, tmp_path, capsys):
    args = [a.format(tmp=tmp_path) for a in args]
    code, out, err = run(args, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"sailverify: error: command line: {field}: "), lines[0]
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written, not even the CSV
