"""Run the `sailverify` command in-process and capture what it prints."""

import pytest

from verify.cli import main


def run_cli(args, capsys):
    """(exit code, stdout, stderr) of ``sailverify ARGS``."""
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return e.value.code, out.out, out.err
