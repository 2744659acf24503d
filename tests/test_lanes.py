"""The SIMD-lane physics step: its sin/cos, and lanes equal to the one-lane (scalar) path."""

import math

import numpy as np
import pytest
from numba import njit

from quadlab import Vehicle
from quadlab._engine import lanes
from quadlab._engine.lanes import (
    N_ROWS,
    NL,
    R_CTH,
    R_F,
    R_P,
    R_U,
    physics_step,
    sincos,
    work_arrays,
)
from quadlab._engine.loop import integrate_step
from quadlab.model import dynamics_newton_euler, vehicle_params

V = Vehicle.preset("benigno2015").replace(Ixx=7.5e-3, Iyy=8.6e-3, Izz=1.3e-2, Jr=6e-5)


@njit
def _sincos_many(xs, out):
    for i in range(xs.size):
        out[0, i], out[1, i] = sincos(xs[i])


def test_sincos_matches_libm_to_two_ulp_of_one():
    rng = np.random.default_rng(0)
    xs = np.concatenate([
        rng.uniform(-4.0, 4.0, 200_000),
        rng.uniform(-1e4, 1e4, 200_000),
        # next to the zeros and the quadrant boundaries, where the reduction matters most
        np.arange(-200, 201) * (np.pi / 2) + rng.uniform(-1e-9, 1e-9, 401),
        np.arange(-200, 201) * (np.pi / 4),
        rng.uniform(-1e-3, 1e-3, 10_000),
    ])
    out = np.empty((2, xs.size))
    _sincos_many(xs, out)
    assert np.max(np.abs(out[0] - np.sin(xs))) <= 2.3e-16
    assert np.max(np.abs(out[1] - np.cos(xs))) <= 2.3e-16
    # and relative accuracy where the value itself is small (no cancellation in the reduction)
    small = np.abs(np.sin(xs)) > 1e-12
    rel = np.abs(out[0][small] - np.sin(xs[small])) / np.abs(np.sin(xs[small]))
    assert rel.max() < 1e-9


def test_sincos_special_values():
    out = np.empty((2, 5))
    _sincos_many(np.array([0.0, -0.0, 1e-300, np.nan, np.inf]), out)
    assert tuple(out[:, 0]) == (0.0, 1.0)
    assert out[0, 2] == 1e-300 and out[1, 2] == 1.0
    assert np.isnan(out[:, 3]).all()
    assert not np.isfinite(out[:, 4]).any()  # a non-finite angle gives non-finite values


def _group(rng, n):
    """A group array with n random vehicles (angles up to 1 rad, rates up to 3 rad/s),
    random inputs, external forces, wind, drag and rotor gyroscopic terms."""
    S = np.zeros(N_ROWS * NL)
    for ln in range(n):
        v = V.replace(m=V.m * rng.uniform(0.8, 1.2), Ixx=V.Ixx * rng.uniform(0.8, 1.2))
        p = vehicle_params(v, "ENU" if ln % 2 else "NED")
        x = rng.normal(0.0, 1.0, 12) * np.array([1, 1, 1, 1, 1, 1, 0.6, 3, 0.6, 3, 2, 3])
        u = np.array([v.m * v.g * rng.uniform(0.5, 1.5), *rng.normal(0, 0.3, 3)])
        f = np.array([*rng.normal(0, 1, 3), *rng.normal(0, 3, 3), 0.1, 0.05, 1e-2])
        lanes_put(S, ln, x, u, p, f)
    return S


def lanes_put(S, ln, x, u, p, f):
    S[ln:12 * NL:NL] = x
    S[R_U * NL + ln:(R_U + 4) * NL:NL] = u
    S[R_P * NL + ln:(R_P + 12) * NL:NL] = p
    S[R_F * NL + ln:(R_F + 9) * NL:NL] = f


@pytest.mark.parametrize("method", [0, 1, 2])
@pytest.mark.parametrize("model", [0, 1])
def test_each_lane_equals_the_one_lane_step_bit_for_bit(method, model):
    """The vectorised lanes and the scalar one-lane path are the same arithmetic."""
    rng = np.random.default_rng(10 * method + model)
    S = _group(rng, NL)
    S8 = S.copy()
    for _ in range(20):
        physics_step(S8, *work_arrays(), NL, 1e-3, method, model)
    for ln in range(NL):
        S1 = np.zeros(N_ROWS * NL)
        for r in range(R_F + 9):
            S1[r * NL] = S[r * NL + ln]
        for _ in range(20):
            physics_step(S1, *work_arrays(), 1, 1e-3, method, model)
        np.testing.assert_array_equal(S1[0:12 * NL:NL], S8[ln:12 * NL:NL])
        assert S1[R_CTH * NL] == S8[R_CTH * NL + ln]


def test_a_partial_group_gives_the_same_lanes():
    """Lanes beyond L are left alone and do not change lanes 0..L-1."""
    rng = np.random.default_rng(3)
    S = _group(rng, NL)
    a, b = S.copy(), S.copy()
    physics_step(a, *work_arrays(), NL, 1e-3, 2, 0)
    physics_step(b, *work_arrays(), 5, 1e-3, 2, 0)
    for ln in range(5):
        np.testing.assert_array_equal(a[ln:12 * NL:NL], b[ln:12 * NL:NL])


def test_lane_step_is_rk4_of_the_model():
    """One RK4 step of the lanes equals RK4 written out on the public Newton-Euler model
    (libm trigonometry there): agreement to rounding."""
    x = np.array([0.1, 0.5, -0.2, 0.3, 1.0, -0.4, 0.3, 1.2, -0.2, -0.7, 0.5, 0.4])
    u = np.array([V.m * V.g * 1.1, 0.2, -0.1, 0.01])
    p = vehicle_params(V, "ENU")
    dt = 1e-3

    def f(y):
        return dynamics_newton_euler(y, u, V, "ENU")

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    expected = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    y = x.copy()
    cth = integrate_step(y, u, p, dt, 2, 1, np.zeros(9))
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-14)
    assert cth == pytest.approx(abs(math.cos(x[8])), abs=1e-16)


def test_group_array_blocks_tile_the_rows_and_hold_what_is_packed_into_them():
    """Each block of a group's rows is as wide as what its packer writes (the state, U1..U4,
    the packed vehicle, the environment's force and wind, cos theta, the quaternion
    plant's state), and the blocks tile ``[0, N_ROWS)`` without gap or overlap."""
    from quadlab._engine import layout
    from quadlab.frames import INPUT_NAMES, STATE_NAMES

    v = Vehicle.preset("benigno2015")
    widths = {"R_X": len(STATE_NAMES), "R_U": len(INPUT_NAMES),
              "R_P": len(layout.pack_vehicle(v)),
              "R_F": 3 + 3 + 2 + 1,  # force, wind velocity, two drag coefficients, gyroscopic
              "R_CTH": 1,
              "R_Q": 3 + 3 + 4 + 3}  # position, velocity, unit quaternion, body rates
    starts = sorted((getattr(lanes, name), name) for name in widths)
    end = 0
    for start, name in starts:
        assert start == end, f"{name} starts at {start}, the previous block ends at {end}"
        end = start + widths[name]
    assert end == N_ROWS
    # the work arrays hold a stage point (the quaternion state) and four stages (its
    # derivative plus |cos theta|) per lane
    q = widths["R_Q"]
    assert [w.size for w in work_arrays()] == [q * NL] + [(q + 1) * NL] * 4
