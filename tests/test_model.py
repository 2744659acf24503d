import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadlab import GimbalLockError, GimbalLockWarning, dynamics, dynamics_newton_euler
from quadlab.frames import IX, enu_to_ned_input, enu_to_ned_state
from quadlab.model import angular_momentum_world, rotational_kinetic_energy

rng = np.random.default_rng(20151215)


def random_states(n, max_pitch=1.4):
    xs = rng.normal(scale=[1, 2, 1, 2, 1, 2, 0.8, 3, 0.5, 3, 2, 3], size=(n, 12))
    xs[:, IX.theta] = rng.uniform(-max_pitch, max_pitch, size=n)
    us = rng.normal(scale=[4, 2, 2, 0.5], size=(n, 4)) + [12, 0, 0, 0]
    return xs, us


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_euler_lagrange_equals_newton_euler(asym_vehicle, thesis_vehicle, frame):
    for v in (asym_vehicle, thesis_vehicle):
        xs, us = random_states(500)
        for x, u in zip(xs, us):
            a = dynamics(x, u, v, frame)
            b = dynamics_newton_euler(x, u, v, frame)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * (1 + np.abs(b).max()))


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("psi", np.linspace(-math.pi, math.pi, 9))
def test_hover_trim_gives_zero_acceleration(thesis_vehicle, frame, psi):
    v = thesis_vehicle
    x = np.zeros(12)
    x[[0, 2, 4]] = [3.0, -2.0, 5.0]
    x[IX.psi] = psi
    xdot = dynamics(x, [v.m * v.g, 0, 0, 0], v, frame)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-15)


def test_thrust_direction_and_gravity(thesis_vehicle):
    v = thesis_vehicle
    up = dynamics(np.zeros(12), [2 * v.m * v.g, 0, 0, 0], v, "ENU")
    assert up[IX.zd] == pytest.approx(v.g)  # z up: accelerates upward
    down = dynamics(np.zeros(12), [2 * v.m * v.g, 0, 0, 0], v, "NED")
    assert down[IX.zd] == pytest.approx(-v.g)  # z down: upward is negative z
    free = dynamics(np.zeros(12), [0, 0, 0, 0], v, "ENU")
    assert free[IX.zd] == pytest.approx(-v.g)


def test_positive_roll_torque_sign_convention(thesis_vehicle):
    """+U2 gives +phi_dd = l U2 / Ixx; tilting the thrust then pushes towards -y (ENU, FLU)."""
    v = thesis_vehicle
    xdot = dynamics(np.zeros(12), [v.m * v.g, 1.0, 0, 0], v)
    assert xdot[IX.phid] == pytest.approx(v.l / v.Ixx)
    x = np.zeros(12)
    x[IX.phi] = 0.1
    assert dynamics(x, [v.m * v.g, 0, 0, 0], v)[IX.yd] < 0
    x = np.zeros(12)
    x[IX.theta] = 0.1  # +pitch about body y (left) tips the nose down: thrust goes +x
    assert dynamics(x, [v.m * v.g, 0, 0, 0], v)[IX.xd] > 0


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_rotation_independent_of_heading(asym_vehicle, frame):
    xs, us = random_states(200)
    for x, u in zip(xs, us):
        ref = dynamics(x, u, asym_vehicle, frame)
        for psi in (0.0, math.pi / 2, 2.5, -1.0):
            y = x.copy()
            y[IX.psi] = psi
            out = dynamics(y, u, asym_vehicle, frame)
            np.testing.assert_allclose(out[6:], ref[6:], rtol=1e-13, atol=1e-12)


def _simulate(v, x0, u_of_t, t_end, frame="ENU", rtol=1e-11):
    return solve_ivp(
        lambda t, x: dynamics(x, u_of_t(t), v, frame), (0, t_end), x0, method="DOP853",
        rtol=rtol, atol=1e-12, dense_output=False,
    )


def test_roll_step_response_same_at_every_heading(asym_vehicle):
    v = asym_vehicle
    u = lambda t: [v.m * v.g, 0.02 if t < 0.3 else -0.02, 0.0, 0.0]  # noqa: E731
    results = []
    for psi0 in (0.0, math.pi / 2, math.pi, -2.0):
        x0 = np.zeros(12)
        x0[IX.psi] = psi0
        sol = _simulate(v, x0, u, 0.6)
        results.append((psi0, sol.y[:, -1]))
    ref = results[0][1]
    assert ref[IX.phi] > 0.01  # it did roll
    for psi0, xf in results[1:]:
        np.testing.assert_allclose(xf[[6, 7, 8, 9]], ref[[6, 7, 8, 9]], atol=1e-9)
        assert xf[IX.psi] - psi0 == pytest.approx(ref[IX.psi], abs=1e-9)


def test_torque_free_body_conserves_energy_and_momentum(asym_vehicle):
    v = asym_vehicle
    x0 = np.zeros(12)
    x0[[6, 8, 10]] = [0.3, -0.2, 0.5]
    x0[[7, 9, 11]] = [1.5, -0.8, 6.0]  # tumbling, mostly spinning about body z
    sol = _simulate(v, x0, lambda t: [0, 0, 0, 0], 2.0)
    assert sol.success
    assert np.max(np.abs(np.cos(sol.y[IX.theta]))) > 0.2  # stayed clear of gimbal lock
    E0 = rotational_kinetic_energy(x0, v)
    H0 = angular_momentum_world(x0, v)
    for xk in sol.y.T[:: max(1, sol.y.shape[1] // 50)]:
        assert rotational_kinetic_energy(xk, v) == pytest.approx(E0, rel=1e-8)
        np.testing.assert_allclose(
            angular_momentum_world(xk, v), H0, rtol=0, atol=1e-8 * np.linalg.norm(H0)
        )
    # and the attitude really changed (not a trivial test)
    assert np.ptp(sol.y[IX.phi]) > 0.1


def test_ned_model_is_the_enu_model_in_other_axes(asym_vehicle):
    """f_NED(T x, M u) = T f_ENU(x, u) (T, M the frame maps; psi -> pi/2 - psi)."""
    xs, us = random_states(200)
    for x, u in zip(xs, us):
        f_enu = dynamics(x, u, asym_vehicle, "ENU")
        f_ned = dynamics(enu_to_ned_state(x), enu_to_ned_input(u), asym_vehicle, "NED")
        # the derivative maps like a state except for the constant pi/2 in psi
        mapped = enu_to_ned_state(f_enu)
        mapped[IX.psi] = -f_enu[IX.psi]
        np.testing.assert_allclose(f_ned, mapped, rtol=1e-12, atol=1e-10)


def test_gimbal_lock_raises_and_warns(thesis_vehicle):
    x = np.zeros(12)
    x[IX.theta] = math.pi / 2
    with pytest.raises(GimbalLockError, match="gimbal lock"):
        dynamics(x, [12, 0, 0, 0], thesis_vehicle)
    x[IX.theta] = math.radians(89.5)
    with pytest.warns(GimbalLockWarning):
        out = dynamics(x, [12, 0, 0, 0], thesis_vehicle)
    assert np.all(np.isfinite(out))
    x[IX.theta] = math.radians(80)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dynamics(x, [12, 0, 0, 0], thesis_vehicle)


def test_bad_input_is_rejected(thesis_vehicle):
    with pytest.raises(ValueError, match="shape"):
        dynamics(np.zeros(11), [0, 0, 0, 0], thesis_vehicle)
    with pytest.raises(ValueError, match="shape"):
        dynamics(np.zeros(12), [0, 0, 0], thesis_vehicle)
    x = np.zeros(12)
    x[3] = np.nan
    with pytest.raises(ValueError, match=r"non-finite.*\[3\]"):
        dynamics(x, [0, 0, 0, 0], thesis_vehicle)
    with pytest.raises(ValueError, match="non-finite"):
        dynamics(np.zeros(12), [np.inf, 0, 0, 0], thesis_vehicle)
    with pytest.raises(ValueError, match="frame"):
        dynamics(np.zeros(12), [0, 0, 0, 0], thesis_vehicle, frame="NWU")


def test_compiled_and_pure_python_agree(tmp_path):
    """The same source run with NUMBA_DISABLE_JIT=1 gives the same numbers."""
    code = (
        "import numpy as np, sys\n"
        "from quadlab import Vehicle, dynamics, dynamics_newton_euler\n"
        "v = Vehicle.preset('benigno2015').replace(Ixx=7e-3)\n"
        "rng = np.random.default_rng(1)\n"
        "x = rng.normal(size=(20, 12)); u = rng.normal(size=(20, 4)) + [12, 0, 0, 0]\n"
        "out = [np.r_[dynamics(a, b, v, 'NED'), dynamics_newton_euler(a, b, v)]\n"
        "       for a, b in zip(x, u)]\n"
        "np.save(sys.argv[1], np.array(out))\n"
    )
    results = []
    for flag in ("0", "1"):
        path = tmp_path / f"out{flag}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env)
        results.append(np.load(path))
    np.testing.assert_allclose(results[0], results[1], rtol=1e-13, atol=1e-13)
