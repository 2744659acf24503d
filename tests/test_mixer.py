import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.frames import enu_to_ned_input
from quadlab.mixer import SPIN, Mixer, mixing_matrix, rotor_positions


@pytest.fixture(params=["+", "x"])
def vehicle(request):
    return Vehicle.preset("benigno2015").replace(layout=request.param)


def torques_from_forces(vehicle, w):
    """Independent route: r_k x (0, 0, T_k) plus the drag reaction of each rotor (FLU)."""
    pos = rotor_positions(vehicle)
    tau = np.zeros(3)
    thrust = 0.0
    for k in range(4):
        T = vehicle.b * w[k] ** 2
        r = np.array([pos[k, 0], pos[k, 1], 0.0])
        tau += np.cross(r, [0.0, 0.0, T])
        tau[2] += -SPIN[k] * vehicle.d * w[k] ** 2  # reaction opposite to the spin
        thrust += T
    return np.array([thrust, tau[0] / vehicle.l, tau[1] / vehicle.l, tau[2]])


def test_matrix_matches_cross_products(vehicle):
    rng = np.random.default_rng(5)
    for _ in range(20):
        w = rng.uniform(20, 90, size=4)
        np.testing.assert_allclose(Mixer(vehicle).inputs(w), torques_from_forces(vehicle, w),
                                   rtol=1e-12, atol=1e-12)


def test_plus_layout_formulas():
    v = Vehicle.preset("benigno2015")
    w = np.array([50.0, 55.0, 60.0, 65.0])
    U = Mixer(v).inputs(w)
    w2 = w**2
    assert U[0] == pytest.approx(v.b * w2.sum())
    assert U[1] == pytest.approx(v.b * (w2[1] - w2[3]))  # left minus right
    assert U[2] == pytest.approx(v.b * (w2[2] - w2[0]))  # back minus front
    assert U[3] == pytest.approx(v.d * (w2[0] - w2[1] + w2[2] - w2[3]))  # no factor l


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_round_trip(vehicle, frame):
    mix = Mixer(vehicle, frame)
    rng = np.random.default_rng(6)
    for _ in range(20):
        w = rng.uniform(30, 90, size=4)
        back, sat = mix.rotor_speeds(mix.inputs(w))
        np.testing.assert_allclose(back, w, rtol=1e-12)
        assert not sat.any()


def test_ned_mixer_is_the_mapped_enu_mixer(vehicle):
    w = np.array([50.0, 55.0, 60.0, 65.0])
    u_enu = Mixer(vehicle, "ENU").inputs(w)
    u_ned = Mixer(vehicle, "NED").inputs(w)
    np.testing.assert_allclose(u_ned, enu_to_ned_input(u_enu))


def test_sign_of_each_torque_plus():
    v = Vehicle.preset("benigno2015")
    mix = Mixer(v)
    base = np.full(4, v.hover_rotor_speed)
    U0 = mix.inputs(base)
    for k, (idx, sign) in enumerate([(2, -1), (1, +1), (2, +1), (1, -1)]):
        w = base.copy()
        w[k] += 5.0
        dU = mix.inputs(w) - U0
        assert np.sign(dU[idx]) == sign, f"motor {k + 1}"
        # yaw: motors 1 and 3 (clockwise) push the body counter-clockwise: +U4 in FLU
        assert np.sign(dU[3]) == (1 if k in (0, 2) else -1)


def test_hover_speeds_equal_in_both_layouts(vehicle):
    w, sat = Mixer(vehicle).rotor_speeds([vehicle.m * vehicle.g, 0, 0, 0])
    np.testing.assert_allclose(w, vehicle.hover_rotor_speed, rtol=1e-12)
    assert not sat.any()


def test_saturation_is_clipped_and_reported():
    v = Vehicle.preset("benigno2015")
    mix = Mixer(v)
    w, sat = mix.rotor_speeds([10 * v.m * v.g, 0, 0, 0])
    assert sat.all() and np.allclose(w, v.w_max)
    w, sat = mix.rotor_speeds([v.m * v.g, 20.0, 0, 0])  # needs a negative w4^2
    assert sat[3] and w[3] == 0.0 and not sat[0]


def test_x_layout_arm_geometry():
    v = Vehicle.preset("crazyflie2")
    M = mixing_matrix(v)
    # motors at 45 deg: each contributes b/sqrt(2) to roll and pitch
    np.testing.assert_allclose(np.abs(M[1]), v.b / np.sqrt(2), rtol=1e-12)
    np.testing.assert_allclose(np.abs(M[2]), v.b / np.sqrt(2), rtol=1e-12)


def test_bad_mixer_input():
    mix = Mixer(Vehicle.preset("benigno2015"))
    with pytest.raises(ValueError, match="finite"):
        mix.rotor_speeds([np.nan, 0, 0, 0])
    with pytest.raises(ValueError):
        mix.inputs([1.0, 2.0])
