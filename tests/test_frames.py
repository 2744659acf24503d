import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlab.frames import (
    body_map_flu_to_frd,
    check_frame,
    enu_to_ned_input,
    enu_to_ned_state,
    euler_rates_matrix,
    euler_rates_matrix_inv,
    rot_x,
    rot_y,
    rot_z,
    rotation_matrix,
    world_map_enu_to_ned,
)

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch = st.floats(-1.5, 1.5, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_rotation_is_orthonormal(phi, theta, psi):
    R = rotation_matrix(phi, theta, psi)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_single_axis_rotations_are_active_right_handed():
    a = 0.3
    # rotating the x axis about z by +a moves it towards +y
    assert (rot_z(a) @ [1, 0, 0])[1] == pytest.approx(math.sin(a))
    # rotating y about x by +a moves it towards +z
    assert (rot_x(a) @ [0, 1, 0])[2] == pytest.approx(math.sin(a))
    # rotating z about y by +a moves it towards +x
    assert (rot_y(a) @ [0, 0, 1])[0] == pytest.approx(math.sin(a))


@settings(max_examples=100, deadline=None)
@given(angle, pitch, angle)
def test_third_column_is_thesis_eq_3_21(phi, theta, psi):
    c, s = math.cos, math.sin
    R = rotation_matrix(phi, theta, psi)
    expected = [
        c(psi) * s(theta) * c(phi) + s(psi) * s(phi),
        s(psi) * s(theta) * c(phi) - c(psi) * s(phi),
        c(theta) * c(phi),
    ]
    np.testing.assert_allclose(R[:, 2], expected, atol=1e-15)


def test_thesis_printed_eq_3_7_is_not_the_body_to_world_matrix():
    # errata 1: the printed 3.7 equals Rz(-psi) Ry(theta) Rx(phi)
    phi, theta, psi = 0.2, -0.3, 0.7
    c, s = math.cos, math.sin
    printed = np.array(
        [
            [c(psi) * c(theta), c(psi) * s(theta) * s(phi) + s(psi) * c(phi),
             c(psi) * s(theta) * c(phi) - s(psi) * s(phi)],
            [-s(psi) * c(theta), -s(psi) * s(theta) * s(phi) + c(psi) * c(phi),
             -s(psi) * s(theta) * c(phi) - c(psi) * s(phi)],
            [-s(theta), c(theta) * s(phi), c(theta) * c(phi)],
        ]
    )
    np.testing.assert_allclose(printed, rot_z(-psi) @ rot_y(theta) @ rot_x(phi), atol=1e-15)
    assert not np.allclose(printed, rotation_matrix(phi, theta, psi))


@settings(max_examples=100, deadline=None)
@given(angle, pitch, angle, st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3))
def test_W_gives_body_rates(phi, theta, psi, dphi, dtheta, dpsi):
    """omega_body = W eta_dot, checked against skew(omega) = R^T dR/dt (finite differences)."""
    h = 1e-6
    eta = np.array([phi, theta, psi])
    rate = np.array([dphi, dtheta, dpsi])
    Rp = rotation_matrix(*(eta + h * rate))
    Rm = rotation_matrix(*(eta - h * rate))
    R = rotation_matrix(*eta)
    S = R.T @ (Rp - Rm) / (2 * h)
    omega_fd = np.array([S[2, 1], S[0, 2], S[1, 0]])
    omega = euler_rates_matrix(phi, theta) @ rate
    np.testing.assert_allclose(omega, omega_fd, atol=1e-7)
    np.testing.assert_allclose(
        euler_rates_matrix_inv(phi, theta) @ euler_rates_matrix(phi, theta), np.eye(3),
        atol=1e-9,
    )


def test_W_inverse_raises_at_gimbal_lock():
    with pytest.raises(ValueError, match="gimbal lock"):
        euler_rates_matrix_inv(0.1, math.pi / 2)


def test_frame_names():
    assert check_frame("ned") == "NED"
    with pytest.raises(ValueError, match="ENU, NED"):
        check_frame("XYZ")


@settings(max_examples=100, deadline=None)
@given(angle, pitch, angle)
def test_enu_ned_state_map_is_the_attitude_map(phi, theta, psi):
    """R_ned(mapped angles) = P R_enu D: the same physical attitude."""
    x = np.zeros(12)
    x[6], x[8], x[10] = phi, theta, psi
    y = enu_to_ned_state(x)
    P, D = world_map_enu_to_ned(), body_map_flu_to_frd()
    np.testing.assert_allclose(
        rotation_matrix(y[6], y[8], y[10]), P @ rotation_matrix(phi, theta, psi) @ D, atol=1e-13
    )
    np.testing.assert_allclose(enu_to_ned_state(y)[6:9], x[6:9], atol=1e-13)


def test_enu_ned_positions_and_inputs():
    x = np.arange(12, dtype=float) * 0.01
    y = enu_to_ned_state(x)
    assert (y[0], y[2], y[4]) == (x[2], x[0], -x[4])
    np.testing.assert_array_equal(enu_to_ned_input([10, 1, 2, 3]), [10, 1, -2, -3])


def test_documented_positive_angle_directions():
    """docs/conventions.md: in FLU +phi lifts the left side, +theta tips the nose down,
    +psi turns the nose left; in FRD (z down) +theta tips the nose up."""
    a = 0.2
    assert (rotation_matrix(a, 0, 0) @ [0, 1, 0])[2] > 0  # left side (y_b) up
    assert (rotation_matrix(0, a, 0) @ [1, 0, 0])[2] < 0  # nose (x_b) down in z-up world
    assert (rotation_matrix(0, 0, a) @ [1, 0, 0])[1] > 0  # nose towards +y (left)
    # FRD body in an NED world: the same formula, but z_w points down
    nose_z_down = (rotation_matrix(0, a, 0) @ [1, 0, 0])[2]
    assert nose_z_down < 0  # negative z in NED means the nose went up
