"""The exported C controller against the JAX controller, tick by tick, on random traces.

Tolerance: site, heading index and search phase must be equal at every tick; rudder and
sheet commands within 1e-5 rad (float32 arithmetic in both; the tables are shared bit
for bit, the C is compiled without FMA contraction).
"""

import ctypes
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_missions import ROOT

from model.controller import controller_init, controller_step, make_lookup
from model.sensors import Readings
from model.step import cast_floats
from verify.export_c import export_c
from verify.missions.mission import compile_mission, load_mission

GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is not installed")
BREST = ROOT / "campaigns" / "brest_gulf_paper" / "mission.toml"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
TOL = 1e-5
N_TRACES, N_TICKS, DT = 1000, 3000, 0.125  # a binary dt: timers land exactly on thresholds

HARNESS = r"""
#include "sailverify_controller.h"
void sv_run(int n, const float *gx, const float *gy, const int *gok, const float *compass,
            const int *cok, float dt, int32_t *site, int32_t *hidx, int32_t *phase,
            float *rudder, float *sheet)
{
    sv_state s;
    sv_sensors in;
    sv_commands out;
    sv_init(&s);
    for (int k = 0; k < n; ++k) {
        in.gps_x = gx[k]; in.gps_y = gy[k]; in.gps_ok = gok[k];
        in.compass = compass[k]; in.compass_ok = cok[k];
        sv_step(&s, &in, dt, &out);
        site[k] = s.site; hidx[k] = s.heading_idx; phase[k] = s.phase;
        rudder[k] = out.rudder; sheet[k] = out.sheet;
    }
}
"""


# Controller settings the equality is proven for: the defaults, and one with every
# getting-out-of-trouble mechanism busy (no hysteresis, so sites change often; a stall
# threshold that the traces' slow boats trip, which also feeds the wind's estimate; an
# early unpinning; the integral rudder; the sweep's early end; the slow check, and the
# heading resumed on a return to the site just left; stalls bracketing the wind).
SETTINGS = {
    "defaults": {},
    "active": dict(
        site_margin=0.0,
        stall_speed=3.0,
        unpin_after=10.0,
        sail_keep=0.6,
        rudder_ki=0.4,
        sweep_stop=0.5,
        irons_memory=600.0,
        irons_spread=0.5,
        check_slow=0.5,
        fast_memory=300.0,
        resume=1.0,
    ),
    # an estimate of the wind that never sends a turn the long way round
    "active, always tacking": dict(
        site_margin=0.0, stall_speed=3.0, irons_memory=600.0, irons_tack=2.0
    ),
    # sites with a hysteresis of their own, the others the controller's (none at all)
    "own margins": dict(site_margin=0.0),
    # every heading with its shore guard (`verify.design.guard`), an estimate of the wind,
    # the position carried on through GPS outages
    "shore guards, dead reckoning": dict(irons_memory=600.0, dead_reckon=1.0),
}


@pytest.fixture(scope="module", params=list(SETTINGS))
def brest(request):
    import dataclasses

    cm = compile_mission(load_mission(BREST))
    m = cm.mission
    m = dataclasses.replace(m, controller=m.controller._replace(**SETTINGS[request.param]))
    if request.param == "own margins":
        own = [None if i % 2 else 30.0 + 60.0 * i for i in range(len(m.sites))]
        sites = tuple(dataclasses.replace(s, margin_m=v) for s, v in zip(m.sites, own, strict=True))
        m = dataclasses.replace(m, sites=sites)
    if request.param == "shore guards, dead reckoning":
        from verify.design.guard import mission_guards

        dd, cc = mission_guards(cm)
        sites = tuple(
            dataclasses.replace(s, guard_deg=tuple(d), guard_m=tuple(c))
            for s, d, c in zip(m.sites, dd, cc, strict=True)
        )
        m = dataclasses.replace(m, sites=sites)
    return dataclasses.replace(cm, mission=m)


@pytest.fixture(scope="module")
def library(brest, tmp_path_factory):
    d = tmp_path_factory.mktemp("c")
    export_c(brest, d)
    (d / "harness.c").write_text(HARNESS)
    lib = d / "libsv.so"
    subprocess.run(
        [
            GCC,
            *STRICT,
            "-O2",
            "-ffp-contract=off",
            "-fPIC",
            "-shared",
            str(d / "harness.c"),
            str(d / "sailverify_controller.c"),
            "-o",
            str(lib),
            "-lm",
        ],
        check=True,
        cwd=d,
    )
    return ctypes.CDLL(str(lib)), d


def test_export_compiles_cleanly_and_names_its_mission(library, brest):
    _, d = library
    subprocess.run([GCC, *STRICT, "-c", "sailverify_controller.c", "-o", "sv.o"], check=True, cwd=d)
    header = (d / "sailverify_controller.h").read_text()
    assert brest.mission.sha256 in header and '"Brest Gulf"' in header
    source = (d / "sailverify_controller.c").read_text()
    assert "#include <math.h>" in source and "malloc" not in source
    for banned in ("<stdio.h>", "<stdlib.h>"):
        assert banned not in source


def _traces(brest, rng):
    """Sensor readings of boats wandering across all the cells: turns, speed changes, GPS
    and compass outages (two-state chains), noise. Arrays [N_TRACES, N_TICKS]."""
    minx, miny, maxx, maxy = brest.mission.area.bounds
    n, t = N_TRACES, N_TICKS
    x0 = rng.uniform(minx, maxx, n)
    y0 = rng.uniform(miny, maxy, n)
    turn = np.cumsum(rng.normal(0, 0.02, (n, t)), axis=1) + rng.uniform(-np.pi, np.pi, (n, 1))
    # now and then a sharp turn, so that course checks fail
    turn += np.pi / 2 * np.cumsum(rng.uniform(size=(n, t)) < 0.002, axis=1)
    speed = rng.uniform(0.5, 25.0, (n, 1)) * (1 + 0.3 * np.sin(np.arange(t) / 300.0))
    x = x0[:, None] + np.cumsum(speed * np.cos(turn) * DT, axis=1)
    y = y0[:, None] + np.cumsum(speed * np.sin(turn) * DT, axis=1)

    def chain(p_fail, p_back):
        up = np.ones((n, t), bool)
        u = rng.uniform(size=(n, t))
        for k in range(1, t):
            up[:, k] = np.where(up[:, k - 1], u[:, k] >= p_fail, u[:, k] < p_back)
        return up

    gps_ok = chain(0.004, 0.05)
    compass_ok = chain(0.004, 0.1)
    heading = turn + rng.normal(0, 0.05, (n, t)) + rng.uniform(-0.3, 0.3, (n, 1))
    compass = (heading + np.pi) % (2 * np.pi) - np.pi
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    return (
        f32(x + rng.normal(0, 2, (n, t))),
        f32(y + rng.normal(0, 2, (n, t))),
        gps_ok,
        f32(compass),
        compass_ok,
    )


def _jax_run(brest, gx, gy, gok, compass, cok, guards=True):
    lookup = make_lookup(
        brest.points,
        brest.headings,
        brest.counts,
        jnp.float32,
        margins=brest.margins,
        guard=brest.guards if guards else None,
    )
    cp = cast_floats(brest.mission.controller, jnp.float32)
    dt = jnp.float32(DT)

    def one(gx, gy, gok, compass, cok):
        def tick(s, r):
            s, o = controller_step(s, Readings(*r), lookup, cp, dt)
            return s, (o.site, o.heading_idx, o.phase, o.commands.rudder, o.commands.sheet)

        s0 = controller_init(jnp.float32(0.0), cp)
        return jax.lax.scan(tick, s0, (gx, gy, gok, compass, cok))[1]

    out = jax.jit(jax.vmap(one))(gx, gy, gok, compass, cok)
    return [np.asarray(a) for a in out]


def test_c_controller_equals_jax_controller(library, brest):
    lib, _ = library
    rng = np.random.default_rng(7)
    gx, gy, gok, compass, cok = _traces(brest, rng)
    want = _jax_run(brest, gx, gy, gok, compass, cok)
    I32, F32 = np.ctypeslib.ndpointer(np.int32), np.ctypeslib.ndpointer(np.float32)
    lib.sv_run.argtypes = [
        ctypes.c_int,
        F32,
        F32,
        I32,
        F32,
        I32,
        ctypes.c_float,
        I32,
        I32,
        I32,
        F32,
        F32,
    ]
    names = ("site", "heading_idx", "phase", "rudder", "sheet")
    stats = {"site changes": 0, "heading switches": 0, "gps outages": int((~gok).sum())}
    for i in range(N_TRACES):
        got = [np.zeros(N_TICKS, np.int32) for _ in range(3)]
        got += [np.zeros(N_TICKS, np.float32) for _ in range(2)]
        lib.sv_run(
            N_TICKS,
            gx[i],
            gy[i],
            gok[i].astype(np.int32),
            compass[i],
            cok[i].astype(np.int32),
            DT,
            *got,
        )
        for name, g, w in zip(names, got, (a[i] for a in want), strict=True):
            bad = (g != w) if g.dtype == np.int32 else (np.abs(g - w) > TOL)
            if bad.any():
                k = int(np.argmax(bad))
                pytest.fail(
                    f"trace {i}: {name} differs first at tick {k}: C {g[k]} JAX {w[k]}"
                    f" (site C {got[0][k]} JAX {want[0][i][k]})"
                )
        stats["site changes"] += int(np.sum(np.diff(got[0]) != 0))
        stats["heading switches"] += int(np.sum((np.diff(got[1]) != 0) & (np.diff(got[0]) == 0)))
    # the traces exercised what they should
    assert stats["site changes"] > N_TRACES // 2 and stats["heading switches"] > N_TRACES // 2
    assert stats["gps outages"] > 0.01 * N_TRACES * N_TICKS
    assert (~cok).sum() > 0.01 * N_TRACES * N_TICKS
    if brest.guards is not None:
        # the guards changed the headings the traces' boats were given
        without = _jax_run(brest, gx, gy, gok, compass, cok, guards=False)
        assert (without[1] != want[1]).mean() > 0.01
