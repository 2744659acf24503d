import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.controllers import BUILTIN, GeometricController, LQRController
from quadlab.simulation.inputs import SimConfig
from quadlab.simulation.single import simulate_loop
from quadlab.simulation.trajectory import (
    Circle,
    FigureEight,
    Helix,
    InfeasibleTrajectoryError,
    Waypoints,
    check_feasibility,
    minimum_derivative,
    tracking_metrics,
)

V = Vehicle.preset("benigno2015")
TRAJS = [Circle(radius=1.0, period=8.0, ramp=2.0), Helix(radius=0.5, period=6.0, climb_rate=0.2),
         FigureEight(size=1.0, period=10.0),
         Waypoints(((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-jerk"),
         Waypoints(((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-snap"),
         Waypoints(((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-jerk", "rest"),
         Waypoints(((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-snap", "rest"),
         Waypoints(((0, 0, 0, 1, 0), (1, 1, 0, 1, 0), (6, 1, 1, 2, 1.0)), "min-snap",
                   allocation="optimal")]


@pytest.mark.parametrize("traj", TRAJS, ids=lambda t: type(t).__name__ + getattr(t, "kind", "")
                         + getattr(t, "continuity", "") + getattr(t, "allocation", ""))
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


# --- minimum-snap / minimum-jerk through waypoints -----------------------------------------

PTS = ((0, 0, 0, 1, 0), (2, 1, 0.5, 1, 0.3), (3.5, 1.5, 1.5, 2, 1.0), (6, 0, 2, 1.5, 0.2),
       (7, -0.5, 1.0, 1.0, 0.0))
KINDS = [("min-jerk", 3), ("min-snap", 4)]


@pytest.mark.parametrize("kind, k", KINDS)
@pytest.mark.parametrize("allocation", ["fixed", "optimal"])
def test_smooth_is_continuous_from_the_coefficients(kind, k, allocation):
    """Derivatives 0 .. 2k-2 match at every interior waypoint (to snap and beyond)."""
    w = Waypoints(PTS, kind, allocation=allocation)
    c, T, m = w.coefficients, np.diff(w.times), 2 * k
    n = np.arange(m)
    for i in range(T.size - 1):
        for r in range(2 * k - 1):
            fall = np.array([math.perm(j, r) for j in n], dtype=float)
            left = c[:, i, :] @ fall / T[i] ** r  # s = 1 on segment i
            right = c[:, i + 1, r] * math.factorial(r) / T[i + 1] ** r  # s = 0 on segment i+1
            np.testing.assert_allclose(left, right, rtol=1e-8, atol=1e-8 * (1 + abs(left).max()))
    # the waypoints are hit exactly, at rest at both ends
    for ti, q in zip(w.times, np.array(PTS)[:, 1:], strict=True):
        np.testing.assert_allclose(w.derivative(ti + 0.0, 0), q, atol=1e-12)
    for r in range(1, k):
        np.testing.assert_allclose(c[:, 0, r], 0.0, atol=1e-12)
        assert np.abs(w.derivative(w.times[-1] - 1e-9, r)).max() < 1e-5
    np.testing.assert_allclose(w.times[[0, -1]], [0.0, 7.0])


@pytest.mark.parametrize("kind, k", KINDS)
def test_smooth_is_continuous_by_finite_differences(kind, k):
    """Finite differences of the evaluated positions across a waypoint agree with the
    closed-form derivatives up to snap (jerk for minimum jerk); the rest mode's jump shows."""
    h = 2e-3
    stencils = {1: [-0.5, 0, 0.5], 2: [1, -2, 1], 3: [-0.5, 1, 0, -1, 0.5], 4: [1, -4, 6, -4, 1]}
    for cont in ("smooth", "rest"):
        w = Waypoints(PTS, kind, cont)
        jumps = []
        for tk in w.times[1:-1]:
            for r in range(1, k + 1):
                st = np.array(stencils[r], dtype=float)
                off = (np.arange(st.size) - st.size // 2) * h
                fd = sum(c * w.derivative(tk + o, 0) for c, o in zip(st, off, strict=True)) / h**r
                left, right = w.derivative(tk - 1e-9, r), w.derivative(tk + 1e-9, r)
                jumps.append(np.abs(left - right).max())
                if cont == "smooth":
                    np.testing.assert_allclose(fd, w.derivative(tk, r), rtol=1e-3,
                                               atol=1e-3 * (1 + np.abs(left).max()))
                    assert jumps[-1] < 1e-5 * (1 + np.abs(left).max())
        if cont == "rest":
            assert max(jumps) > 1.0  # its highest derivative jumps at the waypoints


@pytest.mark.parametrize("kind, k", KINDS)
def test_closed_form_derivatives(kind, k):
    """derivative(t, r) is the time derivative of derivative(t, r - 1) (central differences)."""
    h = 1e-5
    for cont in ("smooth", "rest"):
        w = Waypoints(PTS, kind, cont)
        for t in np.linspace(0.05, 6.95, 29) + 0.013:  # off the waypoints
            for r in range(1, 2 * k):
                fd = (w.derivative(t + h, r - 1) - w.derivative(t - h, r - 1)) / (2 * h)
                d = w.derivative(t, r)
                np.testing.assert_allclose(fd, d, rtol=1e-5, atol=1e-5 * (1 + np.abs(d).max()))
            p, v, a, psi = w(t)
            np.testing.assert_allclose(np.append(p, psi), w.derivative(t, 0), atol=1e-12)
            np.testing.assert_allclose(v, w.derivative(t, 1)[:3], atol=1e-12)
            np.testing.assert_allclose(a, w.derivative(t, 2)[:3], atol=1e-12)


def _independent_qp(times, values, k, degree):
    """min sum_i integral (p_i^(k))^2 over degree-`degree` Legendre pieces in global time,
    positions hit, derivatives 1..k-1 continuous and zero at the ends: cost Hessian by
    Gauss-Legendre quadrature, solved by eliminating the constraints (null space)."""
    from numpy.polynomial import Legendre
    from scipy.linalg import lstsq, null_space

    n, m = len(times) - 1, degree + 1
    basis = [[Legendre.basis(j, domain=[times[i], times[i + 1]]) for j in range(m)]
             for i in range(n)]
    xg, wg = np.polynomial.legendre.leggauss(2 * degree)
    H = np.zeros((n * m, n * m))
    for i in range(n):
        a, b = times[i], times[i + 1]
        tq, wq = 0.5 * (b - a) * xg + 0.5 * (a + b), 0.5 * (b - a) * wg
        D = np.array([bj.deriv(k)(tq) for bj in basis[i]])
        H[i * m:(i + 1) * m, i * m:(i + 1) * m] = (D * wq) @ D.T

    def row(i, r, t):
        out = np.zeros(n * m)
        out[i * m:(i + 1) * m] = [bj.deriv(r)(t) if r else bj(t) for bj in basis[i]]
        return out

    A, rhs = [], []
    for i in range(n):
        A += [row(i, 0, times[i]), row(i, 0, times[i + 1])]
        rhs += [values[i], values[i + 1]]
    for r in range(1, k):
        for i in range(n - 1):
            A.append(row(i, r, times[i + 1]) - row(i + 1, r, times[i + 1]))
            rhs.append(0.0)
        A += [row(0, r, times[0]), row(n - 1, r, times[-1])]
        rhs += [0.0, 0.0]
    A, rhs = np.array(A), np.array(rhs)
    x0 = lstsq(A, rhs)[0]
    Z = null_space(A)
    y = np.linalg.solve(Z.T @ H @ Z, -Z.T @ H @ x0)
    x = x0 + Z @ y

    def evaluate(t):
        i = min(int(np.searchsorted(times, t, side="right") - 1), n - 1)
        return sum(x[i * m + j] * basis[i][j](t) for j in range(m))

    return evaluate, float(x @ H @ x)


@pytest.mark.parametrize("kind, k", KINDS)
@pytest.mark.parametrize("degree_extra", [0, 2])
def test_smooth_is_the_optimum_of_an_independent_qp(kind, k, degree_extra):
    """Same trajectory and cost as a QP in another basis, also over higher-degree pieces
    (the optimum over all piecewise polynomials has degree 2k - 1)."""
    rng = np.random.default_rng(3)
    times = np.array([0.0, 1.0, 2.5, 3.0, 4.5])
    values = rng.normal(size=times.size)
    c, cost = minimum_derivative(np.diff(times), values, k)
    evaluate, cost_qp = _independent_qp(times, values, k, 2 * k - 1 + degree_extra)
    assert cost == pytest.approx(cost_qp, rel=1e-6)
    pts = tuple((t, v, 0.0, 0.0, 0.0) for t, v in zip(times, values, strict=True))
    w = Waypoints(pts, kind)
    for t in np.linspace(0.0, 4.5, 37):
        assert w.derivative(t, 0)[0] == pytest.approx(evaluate(t), abs=1e-6)
    # several axes at once: the same system, column by column
    c2, cost2 = minimum_derivative(np.diff(times), np.column_stack([values, -2 * values]), k)
    np.testing.assert_allclose(c2[:, :, 0], c, atol=1e-12)
    np.testing.assert_allclose(cost2, [cost, 4 * cost], rtol=1e-10)
    # rest-to-rest is feasible for the same constraints, so it costs more
    assert minimum_derivative(np.diff(times), values, k, "rest")[1] > cost


def test_rest_mode_keeps_the_old_numbers():
    """continuity="rest" reproduces the pre-"smooth" Waypoints exactly (values recorded
    from quadlab before the change)."""
    pts = ((0, 0, 0, 1, 0), (3, 1, 0, 1, 0), (6, 1, 1, 2, 1.0), (8, -1, 0.5, 1.5, 0.2))
    old = {
        ("min-jerk", 0.7): ([0.08672395061728393, 0.0, 1.0], [0.3200123456790123, 0.0, 0.0],
                            [0.6360493827160493, 0.0, 0.0], 0.0),
        ("min-jerk", 7.3): ([-0.5296612500000002, 0.6175846875, 1.6175846875],
                            [-1.552687500000002, -0.3881718750000005, -0.3881718750000005],
                            [2.047500000000003, 0.5118750000000007, 0.5118750000000007],
                            0.38813549999999986),
        ("min-snap", 4.1): ([1.0, 0.22820411888431602, 1.228204118884316],
                            [0.0, 0.5844106355738452, 0.5844106355738452],
                            [0.0, 0.671093552812072, 0.671093552812072], 0.22820411888431602),
        ("min-snap", 7.3): ([-0.6003085312500005, 0.5999228671874999, 1.5999228671874999],
                            [-1.6484365625000095, -0.41210914062500237, -0.41210914062500237],
                            [3.2606437499999927, 0.8151609374999982, 0.8151609374999982],
                            0.35987658749999973),
    }
    for (kind, t), (p, v, a, psi) in old.items():
        got = Waypoints(pts, kind, continuity="rest")(t)
        assert got[0].tolist() == p and got[1].tolist() == v and got[2].tolist() == a
        assert got[3] == psi
        np.testing.assert_allclose(Waypoints(pts, kind, "rest").derivative(t, 0)[:3], p,
                                   atol=1e-14)
    # two waypoints: nothing to join, so smooth and rest are the same polynomial
    two = ((0, 0, 0, 0, 0), (2, 1, -1, 2, 0.5))
    for kind, _ in KINDS:
        for t in (0.3, 1.0, 1.7):
            for r in range(3):
                np.testing.assert_allclose(Waypoints(two, kind)(t)[r],
                                           Waypoints(two, kind, "rest")(t)[r], atol=1e-12)


@pytest.mark.parametrize("kind, k", KINDS)
def test_optimal_allocation(kind, k):
    """Total time kept, cost no higher than the given times', no better neighbour, and a
    symmetric course gets symmetric times."""
    fixed = Waypoints(PTS, kind)
    best = Waypoints(PTS, kind, allocation="optimal")
    assert best.times[0] == 0.0 and best.times[-1] == 7.0
    assert best.cost < fixed.cost
    rng = np.random.default_rng(0)
    T = np.diff(best.times)
    for _ in range(10):
        d = rng.normal(size=T.size)
        d -= d.mean()
        Tp = T * (1 + 1e-3 * d)
        Tp *= T.sum() / Tp.sum()
        q = np.array(PTS)[:, 1:4]
        c = sum(minimum_derivative(Tp, q[:, a], k)[1] for a in range(3))
        assert c >= best.cost * (1 - 1e-7)
    sym = Waypoints(((0, 0, 0, 1, 0), (1, 1, 0, 1, 0), (4, 2, 0, 1, 0)), kind,
                    allocation="optimal")
    assert sym.times[1] == pytest.approx(2.0, abs=1e-4)
    # rest-to-rest allocation too: each segment's cost is d^2 c_k / T^(2k-1)
    rest = Waypoints(((0, 0, 0, 1, 0), (1, 1, 0, 1, 0), (4, 3, 0, 1, 0)), kind, "rest",
                     "optimal")
    # minimise 1/T^(2k-1) + 4/(4-T)^(2k-1): T = 4 / (1 + 4^(1/(2k)))
    assert rest.times[1] == pytest.approx(4 / (1 + 4 ** (1 / (2 * k))), abs=1e-4)


def test_bad_waypoint_options():
    pts = ((0, 0, 0, 0, 0), (1, 1, 1, 1, 0))
    with pytest.raises(ValueError, match="continuity"):
        Waypoints(pts, "min-snap", "stop")
    with pytest.raises(ValueError, match="allocation"):
        Waypoints(pts, "min-snap", allocation="fast")


def test_scenario_trajectory_options(tmp_path):
    from quadlab.config.scenarios import load_scenarios
    from quadlab.errors import ScenarioError

    f = tmp_path / "t.toml"
    base = ('duration = 8.0\n[controller]\ntype = "se3"\n[references.trajectory]\n'
            'type = "min-snap"\nwaypoints = [[0, 0, 0, 1, 0], [4, 1, 0, 1, 0], [8, 1, 1, 1, 0]]\n')
    f.write_text(base)
    (s,) = load_scenarios(f)
    assert s.trajectory.continuity == "smooth" and s.trajectory.allocation == "fixed"
    f.write_text(base + 'continuity = "rest"\nallocation = "optimal"\n')
    (s,) = load_scenarios(f)
    assert s.trajectory.continuity == "rest" and s.trajectory.allocation == "optimal"
    f.write_text(base + 'continuity = "stop"\n')
    with pytest.raises(ScenarioError, match="continuity"):
        load_scenarios(f)


# --- feasibility ----------------------------------------------------------------------------

def test_too_aggressive_climb_is_reported_with_time_and_excess():
    """benigno2015: w_max = 100 rad/s, 4 b w_max^2 = 34.55 N, m = 1.2 kg. A 5 m climb in
    1 s (minimum snap, rest to rest) needs m (g + 7.5 * 5) = 56.8 N at its peak."""
    assert V.max_thrust == pytest.approx(4 * V.b * 100.0**2) == pytest.approx(34.552)
    w = Waypoints(((0, 0, 0, 1, 0), (1, 0, 0, 6, 0)), "min-snap")
    rep = check_feasibility(w, V, h=1e-3)
    assert not rep.ok
    high = [v for v in rep.violations if v.kind == "thrust-high"]
    assert len(high) == 1
    # the profile's acceleration 5 (420 s^2 - 1680 s^3 + 2100 s^4 - 840 s^5) peaks at
    # s = 1/2 - sqrt(3)/ (2 sqrt(5)) ... found here on a fine grid of the closed form
    s = np.linspace(0, 1, 200001)
    acc = 5 * (420 * s**2 - 1680 * s**3 + 2100 * s**4 - 840 * s**5)
    i = np.argmax(acc)
    need = V.m * (V.g + acc[i])
    assert high[0].t_worst == pytest.approx(s[i], abs=1e-3)
    assert high[0].value == pytest.approx(need, rel=1e-5)
    assert high[0].excess == pytest.approx(need - V.max_thrust, rel=1e-4)
    # the interval is where m (g + a) > 34.55 N
    over = s[V.m * (V.g + acc) > V.max_thrust]
    assert high[0].start == pytest.approx(over[0], abs=2e-3)
    assert high[0].end == pytest.approx(over[-1], abs=2e-3)
    # the braking half needs thrust pointing down: beyond the default 90 deg tilt limit
    assert any(v.kind == "tilt" for v in rep.violations)
    with pytest.raises(InfeasibleTrajectoryError, match=r"34\.552 N") as info:
        check_feasibility(w, V, raise_error=True)
    assert info.value.report.violations
    assert "t = 0.2" in str(info.value)


def test_gentle_trajectory_passes_and_ned_mirrors_enu():
    w = Waypoints(PTS, "min-snap")
    rep = check_feasibility(w, V, max_tilt=math.radians(40))
    assert rep.ok and str(rep).endswith(": feasible")
    assert rep.raise_if_infeasible() is rep
    assert rep.thrust.min() > 0.5 * V.hover_thrust and rep.thrust.max() < V.max_thrust
    ned = Waypoints(tuple((t, y, x, -z, math.pi / 2 - p) for t, x, y, z, p in PTS), "min-snap")
    rep_ned = check_feasibility(ned, V, "NED", max_tilt=math.radians(40))
    np.testing.assert_allclose(rep_ned.thrust, rep.thrust, rtol=1e-9)
    np.testing.assert_allclose(rep_ned.tilt, rep.tilt, atol=1e-9)


def test_tilt_limit_on_a_circle():
    """A circle needs tilt atan(r w^2 / g); a limit below it is reported."""
    c = Circle(radius=2.0, period=3.0)
    tilt = math.atan(2.0 * (2 * math.pi / 3.0) ** 2 / V.g)
    rep = check_feasibility(c, V, duration=3.0)
    assert rep.ok
    np.testing.assert_allclose(rep.tilt, tilt, rtol=1e-9)
    np.testing.assert_allclose(rep.thrust, V.m * math.hypot(V.g, 2.0 * (2 * math.pi / 3) ** 2))
    rep = check_feasibility(c, V, duration=3.0, max_tilt=math.radians(30))
    (v,) = rep.violations
    assert v.kind == "tilt" and v.start == 0.0 and v.end == 3.0
    assert v.excess == pytest.approx(tilt - math.radians(30))
    with pytest.raises(ValueError, match="duration"):
        check_feasibility(c, V)
    # rotors that cannot slow down enough: a free-fall-like descent is below the minimum
    slow = V.replace(w_min=60.0)
    rep = check_feasibility(Waypoints(((0, 0, 0, 6, 0), (1.5, 0, 0, 1, 0)), "min-snap"), slow)
    assert any(v.kind == "thrust-low" and v.limit == pytest.approx(4 * V.b * 3600)
               for v in rep.violations)


def test_trajectory_docs_and_docstrings_run(capsys):
    """docs/trajectories.md's python blocks run and print what the page says."""
    import doctest
    import re
    from pathlib import Path

    import quadlab.simulation.trajectory

    assert doctest.testmod(quadlab.simulation.trajectory).failed == 0
    path = Path(__file__).resolve().parents[1] / "docs" / "trajectories.md"
    text = path.read_text(encoding="utf-8")
    for code in re.findall(r"```python\n(.*?)```", text, flags=re.S):
        exec(compile(code, str(path), "exec"), {})
    out = capsys.readouterr().out
    assert "snap cost 11.95, rest 760.5, optimal times 6.156" in out
    assert all(n in text for n in ("11.95 m²/s⁷", "760.5", "6.156"))
    for line in ("8.301", "worst at t = 0.275 s: 56.849 N vs 34.552 N (by 22.297 N)",
                 "(limit 20.0 deg): feasible"):
        assert line in out and line in text


def test_simulate_reports_an_infeasible_trajectory_before_the_flight(tmp_path, capsys):
    from quadlab.cli import main

    fast = tmp_path / "fast.toml"
    fast.write_text('vehicle = "benigno2015"\nduration = 2.0\n[controller]\ntype = "se3"\n'
                    '[initial]\nposition = [3.0, 0.0, 1.0]\n[references.trajectory]\n'
                    'type = "circle"\nradius = 3.0\nperiod = 2.0\nz = 1.0\n')
    main(["simulate", str(fast), "--no-figures", "--out", str(tmp_path / "a")])
    err = capsys.readouterr().err
    assert "warning: experiment" in err and "thrust above the rotors' maximum" in err
    slow = tmp_path / "slow.toml"
    slow.write_text(fast.read_text().replace("period = 2.0", "period = 20.0")
                    .replace("radius = 3.0", "radius = 1.0").replace("[3.0, 0.0", "[1.0, 0.0"))
    assert main(["simulate", str(slow), "--no-figures", "--out", str(tmp_path / "b")]) == 0
    assert "warning" not in capsys.readouterr().err


def test_speed_and_acceleration_limits_scale_the_times_to_the_fastest_they_allow():
    from quadlab.simulation.trajectory import Waypoints

    pts = ((0.0, 0, 0, 1, 0), (2.0, 1, 0, 1, 0), (3.0, 1, 1, 1, 0), (6.0, 0, 1, 1, 0))
    free = Waypoints(pts, "min-snap")
    v0, a0 = free.peaks()
    fast = Waypoints(pts, "min-snap", max_speed=2.0 * v0)  # twice as fast is allowed
    np.testing.assert_allclose(fast.times, 0.5 * free.times, rtol=1e-12)
    v, a = fast.peaks()
    assert v == pytest.approx(2.0 * v0, rel=1e-9) and a == pytest.approx(4.0 * a0, rel=1e-9)
    both = Waypoints(pts, "min-snap", max_speed=10 * v0, max_acceleration=0.25 * a0)
    v, a = both.peaks()
    assert a == pytest.approx(0.25 * a0, rel=1e-9) and v < 10 * v0  # the binding limit
    # the same path: positions at corresponding times agree
    for t in (0.3, 1.7, 2.9, 4.4):
        np.testing.assert_allclose(both.derivative(2.0 * t), free.derivative(t), atol=1e-12)
    with pytest.raises(ValueError, match="max_speed"):
        Waypoints(pts, "min-snap", max_speed=-1.0)


def test_a_smooth_trajectory_with_too_many_waypoints_is_refused_before_the_solve():
    from quadlab.simulation.trajectory import MAX_SMOOTH_WAYPOINTS, Waypoints

    pts = tuple((float(i), float(i % 3), 0.0, 1.0, 0.0) for i in range(MAX_SMOOTH_WAYPOINTS + 1))
    with pytest.raises(ValueError, match="at most 200"):
        Waypoints(pts, "min-snap")
    assert Waypoints(pts, "min-snap", continuity="rest").times.size == len(pts)
