"""One XLA host device per core, set before JAX is first imported."""

from __future__ import annotations

import os
import sys


def use_all_cores() -> None:
    """One XLA host device per core, so that a chunk is sharded over all of them.

    Must run before JAX is first imported (a no-op after); the persistent cache avoids
    recompiling the chunk function in every run, and the small programs of the eager
    steps round it too (JAX caches only compiles over a second by default: a tiny
    campaign in a new process recompiled about a hundred of them, a third of its time).
    """
    if "jax" in sys.modules:
        return
    n = os.cpu_count() or 1
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    cache = os.path.join(os.path.expanduser("~"), ".cache", "sailverify", "jax")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
