"""The step under JAX transformations: jit equals eager, vmap equals a loop, no retracing."""

import jax
import numpy as np
from randomized import random_batch, random_lookup

from model.controller import make_lookup
from model.step import SimParams, step

N = 16


def _batch(seed, dtype=np.float32):
    rng = np.random.default_rng(seed)
    lookup = random_lookup(rng)
    state, noise, params, dt = random_batch(rng, N, lookup, dtype)
    lk = make_lookup(lookup.points, lookup.headings, lookup.counts, dtype, margins=lookup.margins)
    return state, noise, params._replace(lookup=lk), dt


def _one(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def _assert_trees_equal(a, b, rtol=0.0):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype
        if rtol:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol)
        else:
            np.testing.assert_array_equal(x, y)


IN_AXES = (0, 0, SimParams(0, 0, 0, 0, None), 0)


def test_jit_equals_eager():
    state, noise, params, dt = _batch(1)
    for i in range(4):
        args = (
            _one(state, i),
            _one(noise, i),
            params._replace(
                **{
                    f: _one(getattr(params, f), i)
                    for f in ("boat", "wind", "sensors", "controller")
                }
            ),
            dt[i],
        )
        eager = step(*args)
        jitted = jax.jit(step)(*args)
        # XLA may fuse float operations differently from op-by-op dispatch: a few ulp
        _assert_trees_equal(eager, jitted, rtol=1e-5)


def test_vmap_equals_python_loop():
    state, noise, params, dt = _batch(2)
    batched = jax.jit(jax.vmap(step, in_axes=IN_AXES))(state, noise, params, dt)
    single = jax.jit(step)
    for i in range(N):
        p_i = params._replace(
            **{f: _one(getattr(params, f), i) for f in ("boat", "wind", "sensors", "controller")}
        )
        one = single(_one(state, i), _one(noise, i), p_i, dt[i])
        _assert_trees_equal(_one(batched, i), one, rtol=1e-5)


def test_new_values_same_shapes_do_not_retrace():
    traces = []

    def counted(*args):
        traces.append(1)  # runs only while tracing
        return step(*args)

    f = jax.jit(jax.vmap(counted, in_axes=IN_AXES))
    out1 = f(*_batch(3))
    out2 = f(*_batch(4))  # new states, parameters, lookup values and dt; same shapes
    jax.block_until_ready((out1, out2))
    assert len(traces) == 1
    assert not np.array_equal(np.asarray(out1[0].boat.x), np.asarray(out2[0].boat.x))
