"""The one module that converts angles: conventions pinned by known values and properties."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from model.angles import (
    bearing_offset,
    bearing_to_math,
    deg_to_rad,
    math_to_bearing,
    psi_to_wind_from,
    rad_to_deg,
    true_wind_angle,
    wind_from_to_psi,
    wrap_pi,
)

finite_deg = st.floats(-1e4, 1e4, allow_nan=False)
finite_rad = st.floats(-100.0, 100.0, allow_nan=False)


def ang_close(a, b, tol=1e-9):
    return abs(wrap_pi(a - b)) <= tol


@pytest.mark.parametrize(
    "bearing, theta",
    [(0, math.pi / 2), (90, 0.0), (180, -math.pi / 2), (270, -math.pi), (45, math.pi / 4)],
)
def test_bearing_known_values(bearing, theta):
    assert ang_close(bearing_to_math(bearing), theta)


@pytest.mark.parametrize(
    "wind_from, psi",
    # from the west blows toward the east (psi = 0); from the north blows toward the south
    [(270, 0.0), (0, -math.pi / 2), (90, math.pi), (180, math.pi / 2)],
)
def test_wind_from_known_values(wind_from, psi):
    assert ang_close(wind_from_to_psi(wind_from), psi)


def test_drift_pushes_away_from_where_the_wind_comes_from():
    # Wind from 225 (south-west): the drift (cos psi, sin psi) points north-east.
    psi = wind_from_to_psi(225.0)
    assert math.cos(psi) > 0.6 and math.sin(psi) > 0.6


@given(finite_deg)
def test_bearing_round_trip(b):
    back = math_to_bearing(bearing_to_math(b))
    assert 0.0 <= back < 360.0
    assert abs(((back - b) + 180.0) % 360.0 - 180.0) < 1e-7


@given(finite_rad)
def test_math_round_trip(theta):
    assert ang_close(bearing_to_math(math_to_bearing(theta)), theta, 1e-9)


@given(finite_deg)
def test_wind_round_trip(w):
    back = psi_to_wind_from(wind_from_to_psi(w))
    assert abs(((back - w) + 180.0) % 360.0 - 180.0) < 1e-7


@given(finite_rad)
def test_wrap_range_and_identity(a):
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert abs(math.sin(w) - math.sin(a)) < 1e-9 and abs(math.cos(w) - math.cos(a)) < 1e-9


@given(finite_rad, finite_rad)
def test_true_wind_angle(theta, psi):
    twa = true_wind_angle(theta, psi)
    assert 0.0 <= twa <= math.pi
    # 0 when the bow points where the wind comes from, pi when it points where it blows
    assert math.isclose(true_wind_angle(psi + math.pi, psi), 0.0, abs_tol=1e-9)
    assert math.isclose(true_wind_angle(psi, psi), math.pi, abs_tol=1e-9)
    # the same on both tacks: mirror the heading about the wind axis
    mirrored = 2 * (psi + math.pi) - theta
    assert math.isclose(true_wind_angle(mirrored, psi), twa, abs_tol=1e-7)


@given(finite_deg)
def test_deg_rad(d):
    assert math.isclose(rad_to_deg(deg_to_rad(d)), d, rel_tol=1e-12, abs_tol=1e-9)


def test_same_results_on_floats_numpy_and_jax():
    b = np.array([0.0, 10.0, 359.0, -30.0, 725.0])
    expect = [bearing_to_math(float(x)) for x in b]
    assert np.allclose(bearing_to_math(b), expect)
    assert np.allclose(np.asarray(bearing_to_math(jnp.asarray(b))), expect)
    assert np.allclose(np.asarray(wind_from_to_psi(jnp.asarray(b))), wind_from_to_psi(b))


@pytest.mark.parametrize("a, b, off", [(10, 350, 20), (350, 10, -20), (90, 270, -180), (0, 0, 0)])
def test_bearing_offset_known_values(a, b, off):
    assert bearing_offset(a, b) == pytest.approx(off)


@given(finite_deg, finite_deg)
def test_bearing_offset_is_the_shortest_turn(a, b):
    off = bearing_offset(a, b)
    assert -180.0 <= off < 180.0
    # independent: the angle of the unit vector of a seen from b's
    turn = math.degrees(math.atan2(math.sin(math.radians(a - b)), math.cos(math.radians(a - b))))
    assert abs(abs(off) - abs(turn)) < 1e-6
