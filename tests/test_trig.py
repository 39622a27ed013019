"""The float32 sine and cosine of `model.trig` against numpy's float64 ones and the C
library's float32 ones (what `jnp.sin` compiles to on the CPU)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model import trig

# every angle a step meets lies well inside this; the reduction is exact far beyond it
ANGLES = np.concatenate(
    [
        np.linspace(-20.0, 20.0, 400_001),
        np.random.default_rng(0).uniform(-1000.0, 1000.0, 100_000),
        np.arange(-64, 65) * (np.pi / 2),  # the quadrants' edges, where a sign flips
    ]
).astype(np.float32)


@pytest.mark.parametrize(
    "ours, exact, library", [(trig.sin, np.sin, jnp.sin), (trig.cos, np.cos, jnp.cos)]
)
def test_float32_polynomials_are_within_a_float32_rounding_of_the_exact(ours, exact, library):
    x = jnp.asarray(ANGLES)
    got = np.asarray(jax.jit(ours)(x), np.float64)
    want = exact(ANGLES.astype(np.float64))
    lib = np.asarray(jax.jit(library)(x), np.float64)
    # float32's spacing at 1 is 1.2e-7; the C library's sinf and cosf err by up to 3.3e-8
    assert np.abs(got - want).max() < 1.0e-7
    # the sign decides the sail's side (boat.sail) and the quadrants' selects: never flipped
    assert np.array_equal(np.sign(got), np.sign(lib))


def test_the_sail_side_at_an_exact_multiple_of_pi_is_the_c_librarys():
    # float32(pi) lies above pi: sin of it is -8.7e-8 for the C library, and for ours
    for k in (-3, -1, 1, 2, 5):
        x = jnp.float32(k * np.pi)
        assert np.sign(float(trig.sin(x))) == np.sign(float(jnp.sin(x)))


def test_other_dtypes_get_jnps_own_functions():
    x = jnp.linspace(-10.0, 10.0, 1001, dtype=jnp.float64)
    assert np.array_equal(np.asarray(trig.sin(x)), np.asarray(jnp.sin(x)))
    assert np.array_equal(np.asarray(trig.cos(x)), np.asarray(jnp.cos(x)))
    assert trig.sin(0.5) == jnp.sin(0.5)
