"""The laws of the built-in controllers, each written once in its compiled kernel: closed
forms, invariants and values computed by hand, through the classes' ``step`` (which calls
the kernel) and the packed rows the engine flies."""

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab._engine import layout as L
from quadlab._engine.control import control_step, pack_controller
from quadlab.controllers import (
    Backstepping,
    FeedbackLinearization,
    GeometricController,
    LQGController,
    LQRController,
    SlidingMode,
    thesis_gains,
)
from quadlab.controllers.cascade import LOOPS as CAS_LOOPS
from quadlab.controllers.cascade import cascade_rest, cascade_step
from quadlab.controllers.pid import PIDGains
from quadlab.errors import InputError
from quadlab.frames import rotation_matrix
from quadlab.mixer import mixing_matrix

V = Vehicle.preset("benigno2015")
FRAMES = ("ENU", "NED")


def _kernel(ctrl, x, ref=None, Z=None, om=None):
    """One call of the controller's packed kernel: ``(u, att, Z)``."""
    P = pack_controller(ctrl)
    Z = np.zeros(L.N_Z) if Z is None else Z
    r = np.zeros(L.N_REF) if ref is None else np.asarray(ref, dtype=float)
    u, att = np.full(4, np.nan), np.full(2, np.nan)
    control_step(0.0, 0.01, np.asarray(x, dtype=float), np.zeros(3) if om is None else om, r, P,
                 Z, u, att)
    return u, att, Z


def _hover(frame):
    x = np.zeros(12)
    x[4] = 1.0 if frame == "ENU" else -1.0
    return x


# ---------------------------------------------------------------- the four oddities
@pytest.mark.parametrize("frame", FRAMES)
def test_lqg_predicts_with_the_command_the_rotors_can_give(frame):
    """A set-point 50 m away asks for more thrust than the rotors have: the predictor steps
    x_hat with the command clipped rotor by rotor (``rotor_limits``, the default), the
    applied one under the rotor model; ``rotor_limits=False`` with the command computed."""
    x = _hover(frame)
    ref = np.zeros(L.N_REF)
    ref[2] = x[4] + (50.0 if frame == "ENU" else -50.0)
    got = {}
    for limits in (True, False):
        ctrl = LQGController(V, frame, rotor_limits=limits)
        u, _, Z = _kernel(ctrl, x, ref)
        got[limits] = Z[L.LQG_Z_XHAT:L.LQG_Z_XHAT + 12].copy()
        M = mixing_matrix(V, frame)
        w2 = np.linalg.solve(M, u)
        assert w2.max() > V.w_max**2  # the command saturates
        applied = M @ np.clip(w2, V.w_min**2, V.w_max**2) if limits else u
        # x_hat starts at the measurement (y - Cm x_hat = 0): x_hat+ = Ad x + Bd (u - u0)
        want = ctrl.Ad @ x + ctrl.Bd @ (applied - ctrl.u0)
        np.testing.assert_allclose(got[limits], want, rtol=1e-12, atol=1e-12)
    assert abs(got[True][5] - got[False][5]) > 1e-3  # the predicted climb rate


def test_lqg_below_the_rotor_limits_is_unchanged_by_them():
    x = _hover("ENU")
    ref = np.zeros(L.N_REF)
    ref[2] = 1.1
    a = _kernel(LQGController(V, rotor_limits=True), x, ref)[2]
    b = _kernel(LQGController(V, rotor_limits=False), x, ref)[2]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("damping", [0.5, 0.7, 1.2])
def test_fl_damping_reaches_its_position_loop(damping):
    fl = FeedbackLinearization(V, position=True, position_bandwidth=1.5, damping=damping)
    assert fl.kd_pos == pytest.approx(2 * damping * 1.5) and fl.kp_pos == pytest.approx(2.25)
    assert pack_controller(fl)[L.NL_KD_POS] == fl.kd_pos
    fl = FeedbackLinearization(V, damping=damping, position_damping=0.9)
    assert fl.kd_pos == pytest.approx(1.8)  # unless the position loop's own is given
    # the other model-based laws keep the position loop's default
    assert Backstepping(V, position_bandwidth=1.5).kd_pos == pytest.approx(2 * 0.9 * 1.5)


@pytest.mark.parametrize("field", ["attitude_bandwidth", "altitude_bandwidth", "damping",
                                   "position_bandwidth", "position_damping"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "3"])
def test_fl_refuses_a_bandwidth_or_damping_that_is_not_positive(field, bad):
    with pytest.raises(InputError, match=f"FeedbackLinearization: {field} must be"):
        FeedbackLinearization(V, **{field: bad})


@pytest.mark.parametrize("frame", FRAMES)
def test_se3_asked_for_no_force_keeps_its_attitude(frame):
    """On the reference, with a feed-forward of free fall (a_d = -g up), the desired force
    is zero: the command is zero thrust and no moment (before: 0/0, a NaN command)."""
    sigma = 1.0 if frame == "ENU" else -1.0
    x = _hover(frame)
    x[10] = 0.4
    ref = np.zeros(L.N_REF)
    ref[:3] = x[[0, 2, 4]]
    ref[5] = 0.4
    ref[L.REF_ACC + 2] = -sigma * V.g
    u, _, _ = _kernel(GeometricController(V, frame), x, ref)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)


@pytest.mark.parametrize("frame", FRAMES)
def test_se3_with_the_force_along_the_heading_stays_finite(frame):
    """b3d parallel to b1c (the force horizontal, along the heading): b2d from the body's
    x axis instead of a 0/0."""
    sigma = 1.0 if frame == "ENU" else -1.0
    x = _hover(frame)
    ref = np.zeros(L.N_REF)
    ref[:3] = x[[0, 2, 4]]
    ref[L.REF_ACC] = 5.0  # F = m (5, 0, 0): along b1c at psi_d = 0
    ref[L.REF_ACC + 2] = -sigma * V.g
    u, _, _ = _kernel(GeometricController(V, frame), x, ref)
    assert np.all(np.isfinite(u))
    R = rotation_matrix(0.0, 0.0, 0.0)
    assert u[0] == pytest.approx(sigma * (V.m * np.array([5.0, 0.0, 0.0])) @ R[:, 2], abs=1e-12)


@pytest.mark.parametrize("model", ["ideal", "rotors"])
def test_a_scenario_gives_its_lqg_the_command_its_actuators_apply(tmp_path, model):
    from quadlab import load_scenarios

    path = tmp_path / "lqg.toml"
    path.write_text(f'vehicle = "benigno2015"\nduration = 0.1\n[controller]\ntype = "lqg"\n'
                    f'[actuators]\nmodel = "{model}"\n', encoding="utf-8")
    (sc,) = load_scenarios(path)
    assert sc.make_controller().rotor_limits == (model == "rotors")


# ---------------------------------------------------------------- LQR / LQI
def _rz_error(x, ref):
    """``x - x_ref`` with the position and velocity errors in the heading frame, the heading
    error wrapped (the LQR's error, written here from its definition)."""
    e = np.asarray(x, dtype=float).copy()
    e[[0, 2, 4]] -= ref[:3]
    e[10] = (x[10] - ref[5] + math.pi) % (2 * math.pi) - math.pi
    c, s = math.cos(x[10]), math.sin(x[10])
    for i, j in ((0, 2), (1, 3)):
        e[i], e[j] = c * e[i] + s * e[j], -s * e[i] + c * e[j]
    return e


def _walk(seed, n=40, frame="ENU"):
    rng = np.random.default_rng(seed)
    X = rng.normal(0.0, 0.3, (n, 12))
    X[:, 4] += 1.0 if frame == "ENU" else -1.0
    X[:, 10] = rng.uniform(-4.0, 4.0, n)
    R = np.zeros((n, L.N_REF))
    R[:, :3] = X[:, [0, 2, 4]] + rng.normal(0.0, 0.5, (n, 3))
    R[:, 3:5] = rng.normal(0.0, 0.2, (n, 2))
    R[:, 5] = rng.uniform(-4.0, 4.0, n)
    return X, R


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("integral", [False, True])
def test_lqr_is_u0_minus_k_times_the_heading_frame_error(frame, integral):
    """``U = u0 - K [e, xi]`` and ``xi += h [e_z, e_psi]`` after the command (forward Euler),
    whatever the heading; the roll and pitch references are recorded, not used."""
    ctrl = LQRController(V, frame, integral=integral, h=0.02)
    X, R = _walk(3, frame=frame)
    xi = np.zeros(2)
    for x, ref in zip(X, R, strict=True):
        e = _rz_error(x, ref)
        want = ctrl.u0 - ctrl.design.K @ (np.r_[e, xi] if integral else e)
        np.testing.assert_allclose(ctrl.step(0.0, x, ref[:6]), want, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(ctrl.attitude_reference, ref[3:5])
        if integral:
            xi += 0.02 * e[[4, 10]]
        np.testing.assert_allclose(ctrl.xi, xi, rtol=1e-12, atol=1e-15)
    ctrl.reset()
    assert not ctrl.xi.any()


# ---------------------------------------------------------------- LQG
@pytest.mark.parametrize("frame", FRAMES)
def test_lqg_starts_at_the_measurement_and_runs_its_predictor(frame):
    """First step: ``x_hat`` = the measured states (velocities 0), the LQR law on it. Then
    ``x_hat+ = T Ad T^T x_hat + Bd (u - u0) + T L Tm^T (y - Cm x_hat)`` at the estimated
    heading, and the command the LQR law on ``x_hat``."""
    ctrl = LQGController(V, frame, integral=False)
    X, R = _walk(9, frame=frame)
    R[:, 5] = 0.3
    xh = X[0].copy()
    xh[[1, 3, 5]] = 0.0
    for x, ref in zip(X, R, strict=True):
        want = ctrl.u0 - ctrl.lqr.design.K @ _rz_error(xh, ref)
        u = ctrl.step(0.0, x, ref[:6])
        np.testing.assert_allclose(u, want, rtol=1e-10, atol=1e-10)
        A, Lk = ctrl.models(xh[10])
        xh = A @ xh + ctrl.Bd @ (u - ctrl.u0) + Lk @ (ctrl.Cm @ x - ctrl.Cm @ xh)
        np.testing.assert_allclose(ctrl.x_hat, xh, rtol=1e-10, atol=1e-10)
    ctrl.reset()
    assert not ctrl.x_hat.any()


def test_lqg_packs_a_measurement_that_selects_one_state_only():
    assert L.N_LQG_P <= L.N_CP and L.N_LQG_Z <= L.N_Z
    ctrl = LQGController(V)
    ctrl.Cm = ctrl.Cm * 2.0
    with pytest.raises(ValueError, match="Cm must select"):
        pack_controller(ctrl)


# ---------------------------------------------------------------- FL, backstepping, SMC
def _axis_law(ctrl, e, ed):
    """The per-axis ``v`` of each law, from its definition (module docstring)."""
    if isinstance(ctrl, FeedbackLinearization):
        return -ctrl.kd * ed - ctrl.kp * e
    if isinstance(ctrl, Backstepping):
        e1 = -e
        return -ctrl.c1 * ed + e1 - ctrl.c2 * (ed - ctrl.c1 * e1)
    s = ed + ctrl.lam * e
    return -ctrl.lam * ed - ctrl.k * np.clip(s / ctrl.phi, -1, 1) - ctrl.eta * s


MODEL_BASED = {
    "fl": lambda v, f: FeedbackLinearization(v, f, attitude_bandwidth=9.0, damping=0.8),
    "backstepping": lambda v, f: Backstepping(v, f, c1=(8, 9, 7, 2), c2=(10, 11, 9, 3)),
    "smc": lambda v, f: SlidingMode(v, f, phi=(0.5, 0.5, 0.5, 0.5)),
}


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("name", sorted(MODEL_BASED))
def test_model_based_laws_impose_their_error_dynamics_on_their_model(name, frame):
    """Through the model (the controller's own vehicle, here not the preset), the command
    gives exactly ``eta_dd = v`` and ``z_dd = v_z``: ``v`` the law's per-axis value for the
    errors ``e = y - y_d`` (heading unwrapped) and the rates."""
    from quadlab.model import dynamics

    model = V.replace(m=1.5, Ixx=0.02, Iyy=0.03, Izz=0.05, l=0.3)
    ctrl = MODEL_BASED[name](model, frame)
    X, R = _walk(11, frame=frame)
    X[:, [6, 8]] *= 0.5  # away from the thrust's tilt floor
    for x, ref in zip(X, R, strict=True):
        u = ctrl.step(0.0, x, ref[:6])
        dpsi = (ref[5] - x[10] + math.pi) % (2 * math.pi) - math.pi
        e = np.array([x[6] - ref[3], x[8] - ref[4], -dpsi, x[4] - ref[2]])
        v = _axis_law(ctrl, e, x[[7, 9, 11, 5]])
        xdot = dynamics(x, u, model, frame)
        np.testing.assert_allclose(xdot[[7, 9, 11, 5]], v, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(ctrl.attitude_reference, ref[3:5])


@pytest.mark.parametrize("frame", FRAMES)
def test_the_position_loop_sets_the_tilt_of_its_pd_acceleration(frame):
    """``a = k_p (p_ref - p) - k_d v`` turned into roll/pitch set-points at the heading,
    clipped to the tilt limit."""
    sigma = 1.0 if frame == "ENU" else -1.0
    ctrl = FeedbackLinearization(V, frame, position=True, position_bandwidth=1.3, tilt_max=0.3)
    X, R = _walk(13, frame=frame)
    clipped = 0
    for x, ref in zip(X, R, strict=True):
        ctrl.step(0.0, x, ref[:6])
        ax = ctrl.kp_pos * (ref[0] - x[0]) - ctrl.kd_pos * x[1]
        ay = ctrl.kp_pos * (ref[1] - x[2]) - ctrl.kd_pos * x[3]
        c, s = math.cos(x[10]), math.sin(x[10])
        want = np.clip([sigma * (s * ax - c * ay) / V.g, sigma * (c * ax + s * ay) / V.g],
                       -0.3, 0.3)
        clipped += np.any(np.abs(want) == 0.3)
        np.testing.assert_allclose(ctrl.attitude_reference, want, rtol=1e-12, atol=1e-14)
    assert 0 < clipped < len(X)


# ---------------------------------------------------------------- SE(3)
@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_se3_attitude_error_of_one_rotation_is_its_sine(frame, axis):
    """Rotated by ``a`` about one body axis from the desired attitude (level, heading 0):
    ``e_R = sin(a)`` on that axis, ``M = -k_R e_R``, ``f = m g cos(a)`` for a tilt; the
    rates output commands ``-k_att e_R``."""
    a = 0.4
    x = _hover(frame)
    x[[6, 8, 10][axis]] = a
    ref = np.r_[x[[0, 2, 4]], 0.0, 0.0, 0.0]
    ctrl = GeometricController(V, frame)
    u = ctrl.step(0.0, x, ref)
    M = np.zeros(3)
    M[axis] = -ctrl.kR[axis] * math.sin(a)
    f = V.m * V.g * (math.cos(a) if axis < 2 else 1.0)
    np.testing.assert_allclose(u, [f, M[0] / V.l, M[1] / V.l, M[2]], rtol=1e-12, atol=1e-12)
    rates = GeometricController(V, frame, output="rates").step(0.0, x, ref)
    wd = np.zeros(3)
    wd[axis] = -ctrl.k_att * math.sin(a)
    np.testing.assert_allclose(rates.as_array(), np.r_[f, wd], rtol=1e-12, atol=1e-12)


def test_se3_body_rates_meet_the_damping_and_the_gyroscopic_term():
    x = _hover("ENU")
    ref = np.r_[x[[0, 2, 4]], 0.0, 0.0, 0.0]
    W = np.array([0.3, -0.2, 0.5])
    ctrl = GeometricController(V)
    u = ctrl.step(0.0, x, ref, omega=W)
    M = -ctrl.kW * W + np.cross(W, ctrl.J * W)
    np.testing.assert_allclose(u[1:], [M[0] / V.l, M[1] / V.l, M[2]], rtol=1e-12, atol=1e-12)
    rotors = GeometricController(V, output="rotors").step(0.0, x, ref, omega=W)
    w2 = np.linalg.solve(mixing_matrix(V, "ENU"), u)
    np.testing.assert_allclose(rotors.as_array(), np.sqrt(np.maximum(w2, 0)), rtol=1e-12)


# ---------------------------------------------------------------- every packed gain is used
@pytest.mark.parametrize("make", [
    lambda: LQRController(V, "NED"), lambda: LQGController(V, "NED"),
    *MODEL_BASED.values(), lambda: GeometricController(V, "NED")],
    ids=["lqr", "lqg", *sorted(MODEL_BASED), "se3"])
def test_every_packed_parameter_reaches_the_command(make):
    """The law tests above are not vacuous: changing any entry of the row it packs (but the
    kind, the switches and the LQG's measurement indices) changes the command on some
    state."""
    ctrl = make() if make.__code__.co_argcount == 0 else make(V, "NED")
    if hasattr(ctrl, "position"):
        ctrl.position = True  # its position loop's gains too
    P0 = pack_controller(ctrl)
    lqr = {L.LQR_INTEGRAL, L.LQR_FF}
    switches = {L.K_LQR: lqr, L.K_LQG: lqr | set(range(L.LQG_MEAS, L.LQG_MEAS + 9)),
                L.K_SE3: {L.SE3_FF}}.get(int(P0[L.CP_KIND]), {L.NL_POSITION, L.NL_FF})
    X, R = _walk(17, n=30, frame="NED")
    R[:, L.REF_VEL:] = np.random.default_rng(2).normal(0.0, 1.0, (30, 6))
    om = np.array([0.2, -0.1, 0.3])
    for off in sorted(set(np.flatnonzero(P0)) - switches - {L.CP_KIND}):
        changed = False
        for factor in (0.5, 20.0):
            P1 = P0.copy()
            P1[off] *= factor
            Z0, Z1 = np.zeros(L.N_Z), np.zeros(L.N_Z)
            for x, ref in zip(X, R, strict=True):
                u0, u1, att = np.zeros(4), np.zeros(4), np.zeros(2)
                control_step(0.0, 0.01, x, om, ref, P0, Z0, u0, att)
                control_step(0.0, 0.01, x, om, ref, P1, Z1, u1, att)
                changed = changed or not np.array_equal(u0, u1)
        assert changed, (type(ctrl).__name__, off)


# ---------------------------------------------------------------- the PID cascade
def _p_only(frame, **changes):
    """The thesis cascade with every loop a plain P (Ki = Kd = 0) of gain 2 + loop index."""
    g = thesis_gains(frame).replace(loops=CAS_LOOPS, **changes)
    return g.replace(**{name: PIDGains(kp=2.0 + i) for i, name in enumerate(CAS_LOOPS)})


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("tilt", [False, True])
def test_cascade_of_p_loops_is_its_closed_form(frame, tilt):
    """U1 = m g + Kp_z e_z (over max(cos phi cos theta, 0.5) with tilt compensation), the
    attitude set-points the hover inversion of the position loops' Kp e (clipped), and
    U2..U4 = Kp e of the attitude loops on those set-points."""
    sigma = 1.0 if frame == "ENU" else -1.0
    g = _p_only(frame, tilt_compensation=tilt)
    rng = np.random.default_rng(8)
    clipped = 0
    for _ in range(40):
        x = rng.normal(0.0, 0.6, 12)
        ref = rng.normal(0.0, 0.4, 6)
        u, (phi_d, theta_d), _ = cascade_step(g, cascade_rest(), x, ref, V.m, V.g, frame)
        ax, ay = 2.0 * (ref[0] - x[0]), 3.0 * (ref[1] - x[2])
        c, s = math.cos(x[10]), math.sin(x[10])
        th = float(np.clip(sigma * (c * ax + s * ay) / V.g, -g.tilt_max, g.tilt_max))
        ph = float(np.clip(sigma * (s * ax - c * ay) / V.g, -g.tilt_max, g.tilt_max))
        clipped += abs(th) == g.tilt_max or abs(ph) == g.tilt_max
        assert (phi_d, theta_d) == pytest.approx((ph, th), abs=1e-15)
        u1 = V.m * V.g + 4.0 * (ref[2] - x[4])
        if tilt:
            u1 /= max(math.cos(x[6]) * math.cos(x[8]), 0.5)
        np.testing.assert_allclose(u, [u1, 5.0 * (ph - x[6]), 6.0 * (th - x[8]),
                                       7.0 * (ref[5] - x[10])], rtol=1e-14, atol=1e-14)
    assert 0 < clipped < 40  # both sides of the tilt limit


@pytest.mark.parametrize("frame", FRAMES)
def test_cascade_feedforward_adds_its_closed_form(frame):
    """With the feed-forward the x, y accelerations gain (1 - c) Kd v_ref + a_ref and u_z
    gains (1 - c_z) Kd_z v_ref_z + sigma m a_ref_z (heading 0, no clip)."""
    sigma = 1.0 if frame == "ENU" else -1.0
    g = thesis_gains(frame).replace(loops=CAS_LOOPS)
    x = np.zeros(12)
    ref = np.zeros(12)
    ref[6:9], ref[9:12] = (0.3, -0.2, 0.4), (0.5, 0.1, -0.6)
    on = cascade_step(g, cascade_rest(), x, ref, V.m, V.g, frame)
    off = cascade_step(g.replace(feedforward=False), cascade_rest(), x, ref, V.m, V.g, frame)
    ax = (1.0 - g.x.c) * g.x.kd * ref[6] + ref[9]
    ay = (1.0 - g.y.c) * g.y.kd * ref[7] + ref[10]
    assert on[1][1] - off[1][1] == pytest.approx(sigma * ax / V.g, abs=1e-15)
    assert on[1][0] - off[1][0] == pytest.approx(-sigma * ay / V.g, abs=1e-15)
    uz = (1.0 - g.z.c) * g.z.kd * ref[8] + sigma * V.m * ref[11]
    assert on[0][0] - off[0][0] == pytest.approx(uz, abs=1e-13)


def test_an_inactive_loop_contributes_nothing():
    """Roll alone: U1 = m g, U3 = U4 = 0 whatever the other errors; the scenario's roll
    reference is the set-point."""
    g = _p_only("ENU").replace(loops=("roll",))
    x = np.random.default_rng(9).normal(0.0, 0.5, 12)
    ref = np.array([1.0, 2.0, 3.0, 0.2, 0.3, 0.4])
    u, att, state = cascade_step(g, cascade_rest(), x, ref, V.m, V.g, "ENU")
    np.testing.assert_array_equal(u, [V.m * V.g, 5.0 * (0.2 - x[6]), 0.0, 0.0])
    assert att == (0.2, 0.3)


def test_cascade_step_names_a_bad_row():
    g = thesis_gains("ENU")
    with pytest.raises(InputError, match="'x' needs 12"):
        cascade_step(g, cascade_rest(), np.zeros(11), np.zeros(6), V.m, V.g)
    with pytest.raises(InputError, match="'ref' needs 12"):
        cascade_step(g, cascade_rest(), np.zeros(12), np.zeros(8), V.m, V.g)
