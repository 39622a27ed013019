"""Sine and cosine that XLA:CPU vectorizes, for the float32 engine.

XLA:CPU compiles ``jnp.sin`` and ``jnp.cos`` to calls of the C library's ``sinf`` and
``cosf``, one lane at a time inside otherwise vectorized loops (the step's object code
called them from 11 of its fused loops); measured on this project's machine, 2.6 ns an
element against 0.9 for the polynomials below (benchmarks/README.md). In float32 these
are the Cephes polynomials on [-pi/4, pi/4] after a three-part Cody-Waite reduction by
pi/2 (exact for the angles a step meets, |x| well under 1e4 rad): within 1e-7 of the
exact values (the C library's within 3.3e-8), with the same signs (tests/test_trig.py).
Any other dtype (the float64 tests, the polar's float64 solve) gets jnp's own functions.
"""

from __future__ import annotations

import jax.numpy as jnp

# pi/2 as three float32 parts whose products with a small integer are exact
_PIO2 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_TWO_OVER_PI = 0.636619772367581343


def _fast(x) -> bool:
    return getattr(x, "dtype", None) == jnp.float32


def _reduced(x):
    """(sin r, cos r, quadrant) with x = r + q pi/2, |r| <= pi/4."""
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _PIO2[0]) - k * _PIO2[1]) - k * _PIO2[2]
    z = r * r
    s = r + r * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4))
    c4 = 4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5)
    c = 1.0 - 0.5 * z + z * z * c4
    return s, c, k.astype(jnp.int32)


def sin(x):
    """sin(x), x in radians."""
    if not _fast(x):
        return jnp.sin(x)
    s, c, q = _reduced(x)
    v = jnp.where((q & 1) == 1, c, s)
    return jnp.where((q & 2) == 2, -v, v)


def cos(x):
    """cos(x), x in radians."""
    if not _fast(x):
        return jnp.cos(x)
    s, c, q = _reduced(x)
    v = jnp.where((q & 1) == 1, s, c)
    return jnp.where(((q + 1) & 2) == 2, -v, v)
