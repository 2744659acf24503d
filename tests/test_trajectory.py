import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.controllers import BUILTIN, GeometricController, LQRController
from quadlab.sim import SimConfig, simulate_loop
from quadlab.trajectory import Circle, FigureEight, Helix, Waypoints, tracking_metrics

V = Vehicle.preset("benigno2015")
TRAJS = [Circle(radius=1.0, period=8.0, ramp=2.0), Helix(radius=0.5, period=6.0, climb_rate=0.2),
         FigureEight(size=1.0, period=10.0),
         Waypoints(((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-jerk"),
         Waypoints(((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-snap")]


@pytest.mark.parametrize("traj", TRAJS, ids=lambda t: type(t).__name__)
def test_feed_forward_is_the_derivative(traj):
    h = 1e-5
    for t in np.linspace(0.05, 5.95, 40):
        p1, v1, _, _ = traj(t - h)
        p2, v2, _, _ = traj(t + h)
        _, v, a, _ = traj(t)
        np.testing.assert_allclose((p2 - p1) / (2 * h), v, atol=1e-7)
        np.testing.assert_allclose((v2 - v1) / (2 * h), a, atol=1e-6)


@pytest.mark.parametrize("kind, order", [("min-jerk", 3), ("min-snap", 4)])
def test_segments_rest_at_waypoints(kind, order):
    traj = Waypoints(((0, 0, 0, 0, 0), (2, 1, -1, 2, 0.5)), kind)
    p, v, a, psi = traj(2.0)
    np.testing.assert_allclose(p, [1, -1, 2])
    assert psi == 0.5
    h = 1e-4
    # velocity and acceleration vanish at both ends (and jerk too for min-snap)
    for t in (h, 2 - h):
        _, v, a, _ = traj(t)
        assert np.abs(v).max() < 1e-6 and np.abs(a).max() < 1e-2
    assert traj(1.0)[0][0] == pytest.approx(0.5)  # symmetric profile: half-way at half time


def test_circle_geometry():
    c = Circle(radius=2.0, period=4.0, z=3.0, center=(1.0, -1.0))
    for t in np.linspace(0, 8, 17):
        p, v, a, _ = c(t)
        assert math.hypot(p[0] - 1.0, p[1] + 1.0) == pytest.approx(2.0)
        assert np.linalg.norm(v) == pytest.approx(2.0 * 2 * math.pi / 4.0)
        assert np.linalg.norm(a) == pytest.approx(2.0 * (2 * math.pi / 4.0) ** 2)
        assert p[2] == 3.0


def test_bad_trajectories():
    with pytest.raises(ValueError, match="increasing"):
        Waypoints(((0, 0, 0, 0, 0), (0, 1, 1, 1, 0)))
    with pytest.raises(ValueError, match="kind"):
        Waypoints(((0, 0, 0, 0, 0), (1, 1, 1, 1, 0)), "min-crackle")
    with pytest.raises(ValueError, match="radius"):
        Circle(radius=-1.0)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_geometric_controller_tracks_a_circle(frame):
    up = 1.0 if frame == "ENU" else -1.0
    traj = Circle(radius=1.0, period=10.0, z=up, ramp=3.0)
    x0 = np.zeros(12)
    x0[[0, 4]] = [1.0, up]
    res = simulate_loop(V, GeometricController(V, frame, trajectory=traj), traj.schedule(20.0),
                        frame=frame, x0=x0, config=SimConfig(duration=20.0))
    assert res.ok
    m = tracking_metrics(res.t, res.x[:, [0, 2, 4]], res.x[:, 10], traj, skip=5.0)
    assert m["rms_position_error"] < 0.02 and m["max_position_error"] < 0.03


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_every_builtin_tracks_a_slow_circle_within_a_bound(name):
    """Without feed-forward the regulators lag, but stay within a bound on a slow circle."""
    traj = Circle(radius=1.0, period=20.0, z=1.0, ramp=5.0)
    x0 = np.zeros(12)
    x0[[0, 4]] = [1.0, 1.0]
    ctrl = BUILTIN[name](V, "ENU")
    if name == "pid":
        from quadlab.controllers import thesis_gains

        ctrl = thesis_gains("ENU").replace(loops=("x", "y", "z", "roll", "pitch", "yaw"))
    res = simulate_loop(V, ctrl, traj.schedule(30.0), x0=x0, config=SimConfig(duration=30.0))
    assert res.ok
    m = tracking_metrics(res.t, res.x[:, [0, 2, 4]], res.x[:, 10], traj, skip=10.0)
    assert m["max_position_error"] < 0.6, m


def test_geometric_controller_recovers_a_large_attitude_error():
    x0 = np.zeros(12)
    x0[6], x0[8], x0[7] = 1.2, -0.8, 2.0  # 69 deg roll, -46 deg pitch, spinning
    res = simulate_loop(V, GeometricController(V), x0=x0, config=SimConfig(duration=6.0))
    assert res.ok
    np.testing.assert_allclose(res.x[-1, [6, 8]], 0.0, atol=1e-3)
    assert np.linalg.norm(res.x[-1, [0, 2, 4]]) < 0.01


def test_geometric_controller_at_its_set_point_is_hover():
    c = GeometricController(V)
    u = c.step(0.0, np.zeros(12), np.zeros(6))
    np.testing.assert_allclose(u, [V.m * V.g, 0, 0, 0], atol=1e-12)
    assert LQRController(V).step(0.0, np.zeros(12), np.zeros(6))[0] == pytest.approx(V.m * V.g)
