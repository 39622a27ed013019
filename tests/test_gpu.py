"""The engine on a GPU (the `gpu` extra): one small campaign gives the CPU's outcomes.

Skipped, saying why, where JAX finds no CUDA device (this project's CI machines have
none; the device tool's lent H100s do)."""

import os
import subprocess
import sys

import pytest
from campaign_files import tiny_campaign

from verify.engine.results import read_scenarios


def _gpus() -> int:
    env = {k: v for k, v in os.environ.items() if k != "JAX_PLATFORMS"}
    r = subprocess.run(
        [sys.executable, "-c", "import jax; print(len(jax.devices('gpu')))"],
        capture_output=True,
        text=True,
        env=env,
    )
    return int(r.stdout.strip() or 0) if r.returncode == 0 else 0


GPUS = _gpus()


@pytest.mark.skipif(GPUS == 0, reason="no GPU: JAX finds no CUDA device (pip install -e '.[gpu]')")
def test_a_campaign_on_the_gpu_gives_the_cpus_outcomes(tmp_path):
    c = tiny_campaign(tmp_path / "c")
    tables = {}
    for platform in ("cpu", "cuda"):
        out = tmp_path / platform
        cmd = [sys.executable, "-m", "verify.cli", "run", str(c), "--out", str(out)]
        cmd += ["--scenarios", "64", "--quiet"]
        r = subprocess.run(
            cmd, capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS=platform)
        )
        assert r.returncode == 0, r.stderr
        tables[platform] = read_scenarios(out)
    cpu, gpu = tables["cpu"], tables["cuda"]
    assert (cpu["outcome"] == gpu["outcome"]).all()
    assert (cpu["end_site"] == gpu["end_site"]).all()
