import math
import os
import subprocess
import sys

import control
import numpy as np
import pytest
from numba import njit

from quadlab import Vehicle
from quadlab.controllers import REGISTRY, CascadeGains, CascadePID, thesis_gains
from quadlab.controllers.pid import PIDGains
from quadlab.frames import IX
from quadlab.model import vehicle_params
from quadlab.simulation import integrate_step
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
from quadlab.simulation.results import SimStatus
from quadlab.simulation.single import simulate_loop

V = Vehicle.preset("benigno2015")
ALL = ("x", "y", "z", "roll", "pitch", "yaw")


def steps(**kw):
    return ReferenceSchedule(steps={k: [(0.0, v)] for k, v in kw.items()})


# ----------------------------------------------------------------- integrators
@njit
def _integrate(x, u, p, dt, n, method):
    fext = np.zeros(9)
    for _ in range(n):
        integrate_step(x, u, p, dt, method, 1, fext)
    return x


def rolling_exact(t, w, a):
    """Torque-free constant roll rate w with thrust a = U1/m (psi = theta = 0), ENU."""
    y = -a * (t / w - np.sin(w * t) / w**2)
    z = a * (1 - np.cos(w * t)) / w**2 - 9.81 * t**2 / 2
    return y, z


@pytest.mark.parametrize("method, order", [(0, 1), (1, 2), (2, 4)])
def test_integrator_order_of_convergence(method, order):
    w, T = 2.0, 1.0
    p = vehicle_params(V)
    u = np.array([15.0, 0.0, 0.0, 0.0])
    errors = []
    for dt in (0.02, 0.01, 0.005):
        x = np.zeros(12)
        x[IX.phid] = w
        x = _integrate(x, u, p, dt, int(round(T / dt)), method)
        y, z = rolling_exact(T, w, 15.0 / V.m)
        assert x[IX.phi] == pytest.approx(w * T, rel=1e-12)  # exact for every method
        errors.append(math.hypot(x[IX.y] - y, x[IX.z] - z))
    rates = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    for r in rates:
        assert r == pytest.approx(order, abs=0.15), rates


# ----------------------------------------------------------------- linear references
def closed_loop_step(plant_gain, gains: PIDGains, n_samples, step=1.0):
    """Independent route: ZOH double integrator and the PID's z-transfer function, closed
    by python-control; samples at the control instants."""
    h = gains.h
    G = control.c2d(control.tf([plant_gain], [1, 0, 0]), h, method="zoh")
    z = control.tf([1, 0], [1], h)
    # forward-Euler integrator and filter (the defaults)
    integ = h / (z - 1)
    C = gains.kp + gains.ki * integ + gains.kd * gains.n / (1 + gains.n * integ)
    T = control.feedback(C * G, 1)
    t = np.arange(n_samples) * h
    _, y = control.step_response(T, t)
    return step * y


@pytest.mark.parametrize(
    "loop, channel, col, gain",
    [("z", "z", IX.z, 1 / V.m), ("roll", "phi", IX.phi, V.l / V.Ixx),
     ("pitch", "theta", IX.theta, V.l / V.Iyy), ("yaw", "psi", IX.psi, 1 / V.Izz)],
)
def test_thesis_steps_equal_the_linear_discrete_closed_loop(loop, channel, col, gain):
    """A single-axis step keeps the other axes at rest, where the model is exactly a
    double integrator: the nonlinear simulation must equal the linear sampled loop."""
    g = thesis_gains("ENU")
    size = 1.0 if loop == "z" else 0.1
    res = simulate_loop(V, g, steps(**{channel: size}), config=SimConfig(duration=3.0))
    assert res.ok
    n = 300
    y_sim = res.x[:: 10, col][:n]
    y_lin = closed_loop_step(gain, g.loop(loop), n, step=size)
    np.testing.assert_allclose(y_sim, y_lin, atol=1e-9 * max(1.0, size))


# ----------------------------------------------------------------- agreements
def test_python_controller_path_equals_compiled_loop():
    g = thesis_gains("ENU").replace(loops=ALL)
    refs = steps(x=1.0, y=-0.5, z=1.0, psi=0.3)
    cfg = SimConfig(duration=4.0)
    a = simulate_loop(V, g, refs, config=cfg)
    b = simulate_loop(V, CascadePID(g, V), refs, config=cfg)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    np.testing.assert_array_equal(a.reference, b.reference)


def test_euler_lagrange_and_newton_euler_simulations_agree():
    g = thesis_gains("ENU").replace(loops=ALL)
    refs = steps(x=1.0, y=1.0, z=1.0, psi=0.5)
    a = simulate_loop(V, g, refs, config=SimConfig(duration=5.0, model="euler-lagrange"))
    b = simulate_loop(V, g, refs, config=SimConfig(duration=5.0, model="newton-euler"))
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)


def test_compiled_and_pure_python_simulations_agree(tmp_path):
    code = (
        "import numpy as np, sys\n"
        "from quadlab import Vehicle\n"
        "from quadlab.controllers import thesis_gains\n"
        "from quadlab.simulation import ReferenceSchedule, SimConfig, simulate_loop\n"
        "g = thesis_gains('ENU').replace(loops=('x','y','z','roll','pitch','yaw'))\n"
        "r = ReferenceSchedule(steps={'x': [(0, 1.0)], 'z': [(0, 1.0)], 'psi': [(0.2, 0.3)]})\n"
        "res = simulate_loop(Vehicle.preset('benigno2015'), g, r, "
        "config=SimConfig(duration=0.5, actuators='rotors', motor_tau=0.02))\n"
        "np.save(sys.argv[1], np.c_[res.x, res.u, res.w])\n"
    )
    out = []
    for flag in ("0", "1"):
        path = tmp_path / f"r{flag}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env)
        out.append(np.load(path))
    np.testing.assert_allclose(out[0], out[1], rtol=1e-12, atol=1e-12)


def test_attitude_response_independent_of_heading():
    g = thesis_gains("ENU")
    ref = []
    for psi0 in (0.0, 1.0, math.pi / 2, -2.5):
        x0 = np.zeros(12)
        x0[IX.psi] = psi0
        r = ReferenceSchedule(initial=(0, 0, 0, 0, 0, psi0), steps={"phi": [(0.0, 0.1)]})
        res = simulate_loop(V, g, r, config=SimConfig(duration=2.0), x0=x0)
        ref.append(res.x[:, [IX.phi, IX.theta, IX.z]])
        assert res.x[-1, IX.psi] == pytest.approx(psi0, abs=1e-9)
    for other in ref[1:]:
        np.testing.assert_allclose(other, ref[0], atol=1e-10)


def test_ned_z_step_mirrors_enu():
    enu = simulate_loop(V, thesis_gains("ENU"), steps(z=1.0), config=SimConfig(duration=3.0))
    ned = simulate_loop(V, thesis_gains("NED"), steps(z=-1.0), frame="NED",
                        config=SimConfig(duration=3.0))
    np.testing.assert_allclose(ned.x[:, IX.z], -enu.x[:, IX.z], atol=1e-12)
    np.testing.assert_allclose(ned.u[:, 0], enu.u[:, 0], atol=1e-9)


def test_zero_order_hold():
    res = simulate_loop(V, thesis_gains("ENU"), steps(z=1.0), config=SimConfig(duration=1.0))
    for k in range(0, 1000, 10):
        block = res.u_cmd[k:k + 10]
        assert np.all(block == block[0])
    assert np.any(res.u_cmd[10] != res.u_cmd[0])


# ----------------------------------------------------------------- position control
@pytest.mark.parametrize("psi0", [0.0, math.pi / 2, -2.0])
@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_position_flight_reaches_target_at_any_heading(psi0, frame):
    g = thesis_gains(frame).replace(loops=ALL, tilt_max=0.3)
    x0 = np.zeros(12)
    x0[IX.psi] = psi0
    target_z = 1.0 if frame == "ENU" else -1.0
    r = ReferenceSchedule(initial=(0, 0, 0, 0, 0, psi0),
                          steps={"x": [(0.0, 1.0)], "y": [(0.0, 1.0)], "z": [(0.0, target_z)]})
    res = simulate_loop(V, g, r, frame=frame, config=SimConfig(duration=10.0), x0=x0)
    assert res.ok
    np.testing.assert_allclose(res.x[-1, [0, 2, 4]], [1.0, 1.0, target_z], atol=2e-3)
    assert np.max(np.abs(res.reference[:, 3:5])) <= 0.3 + 1e-12


# ----------------------------------------------------------------- failures
def test_printed_thesis_z_gains_diverge_without_raising():
    g = thesis_gains("ENU")
    bad = g.replace(z=g.z.with_gains(-20.0, 0.75, -8.0))
    res = simulate_loop(V, bad, steps(z=1.0), config=SimConfig(duration=30.0))
    assert res.status in (SimStatus.DIVERGED, SimStatus.OUT_OF_BOUNDS)
    assert f"{res.status.value} at t =" in res.message
    assert res.t[-1] < 30.0 and np.all(np.isfinite(res.x))


class NaNController:
    def reset(self):
        pass

    def step(self, t, x, reference):
        return [np.nan, 0, 0, 0] if t >= 0.5 else [V.m * V.g, 0, 0, 0]


def test_controller_returning_nan_stops_with_a_message():
    res = simulate_loop(V, NaNController(), config=SimConfig(duration=2.0))
    assert res.status is SimStatus.DIVERGED
    assert "controller returned" in res.message and "t = 0.5" in res.message
    assert res.t[-1] < 0.5 + 1e-9


def test_not_a_controller():
    with pytest.raises(TypeError, match="reset"):
        simulate_loop(V, object())


def test_gimbal_lock_stops_the_euler_plant():
    class Flip:
        def reset(self):
            pass

        def step(self, t, x, reference):
            return [V.m * V.g, 0.0, 0.5, 0.0]  # constant pitch torque

    res = simulate_loop(V, Flip(), config=SimConfig(duration=3.0, model="newton-euler"))
    assert res.status is SimStatus.DIVERGED and "90 deg" in res.message
    # the quaternion plant (the default) flies on through it
    res = simulate_loop(V, Flip(), config=SimConfig(duration=1.0))
    assert res.ok and np.abs(res.x[:, 8]).max() > 1.5


# ----------------------------------------------------------------- actuators
def test_rotor_limits_clip_and_report():
    res = simulate_loop(V, thesis_gains("ENU"), steps(z=1.0),
                        config=SimConfig(duration=3.0, actuators="rotors"))
    assert res.ok
    assert res.saturated.any()
    assert res.w.max() <= V.w_max + 1e-9 and res.w.min() >= V.w_min - 1e-9
    assert res.u[:, 0].max() <= 4 * V.b * V.w_max**2 + 1e-9
    assert res.u_cmd[:, 0].max() > res.u[:, 0].max()  # the kick was cut
    ideal = simulate_loop(V, thesis_gains("ENU"), steps(z=1.0), config=SimConfig(duration=3.0))
    assert ideal.saturated.any() and ideal.w.max() > V.w_max  # needed, not delivered
    np.testing.assert_array_equal(ideal.u, ideal.u_cmd)


def test_motor_lag_is_first_order():
    tau = 0.05

    class Step:
        def reset(self):
            pass

        def step(self, t, x, reference):
            return [V.m * V.g * (1.2 if t >= 0.1 else 1.0), 0, 0, 0]

    res = simulate_loop(V, Step(), config=SimConfig(duration=0.5, actuators="rotors",
                                                    motor_tau=tau))
    w0 = V.hover_rotor_speed
    w1 = math.sqrt(1.2) * w0
    k0 = 100  # t = 0.1 s, the first sample with the new command (applied from k0 + 1)
    t = res.t[k0:] - res.t[k0]
    expected = w1 + (w0 - w1) * np.exp(-t / tau)
    np.testing.assert_allclose(res.w[k0:, 0], expected, rtol=1e-9)


def test_motor_lag_needs_rotors():
    with pytest.raises(ValueError, match="rotors"):
        SimConfig(motor_tau=0.1)


# ----------------------------------------------------------------- result object
def test_result_shapes_and_exports(tmp_path):
    res = simulate_loop(V, thesis_gains("ENU"), steps(z=1.0), config=SimConfig(duration=1.0))
    n = 1001
    assert res.t.shape == (n,) and res.x.shape == (n, 12) and res.u.shape == (n, 4)
    assert res.status is SimStatus.COMPLETED and res.ok
    path = res.to_csv(tmp_path / "r.csv")
    data = np.genfromtxt(path, delimiter=",", names=True)
    assert data["z"][-1] == pytest.approx(res.x[-1, IX.z])
    assert data["t"][1] == pytest.approx(0.001)
    df = res.to_dataframe()
    assert list(df.columns[:3]) == ["t", "x", "xd"] and len(df) == n
    m = res.metrics()
    assert set(m) == set(ALL)
    assert math.isnan(m["roll"].overshoot_pct)  # no roll step in this run


@pytest.mark.parametrize(
    "kwargs, match",
    [({"physics_hz": 1000.0, "control_hz": 300.0}, "whole multiple"),
     ({"duration": 1.005}, "whole number"),
     ({"integrator": "rk45"}, "integrator"),
     ({"duration": -1.0}, "duration"),
     ({"actuators": "magic"}, "actuators")],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimConfig(**kwargs)


def test_sample_time_mismatch():
    g = thesis_gains("ENU", h=0.005)
    with pytest.raises(ValueError, match="sample time"):
        simulate_loop(V, g, config=SimConfig(control_hz=100.0))


def test_printed_z_gains_in_ned_drift_only_after_minutes():
    """Errata 12: in NED the printed set has a slow unstable pole (+0.037 1/s) nearly
    cancelled by a zero: fine at 10 s, gone after a few minutes."""
    g = thesis_gains("NED")
    bad = g.replace(z=g.z.with_gains(-20.0, 0.75, -8.0))
    res = simulate_loop(V, bad, steps(z=-1.0), frame="NED",
                        config=SimConfig(duration=300.0, physics_hz=100.0))
    z = res.x[:, IX.z]
    assert abs(z[1000] + 1.0) < 1e-3  # t = 10 s: looks settled
    assert abs(z[-1] + 1.0) > 1.0  # t = 300 s: drifted away


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_builtin_controllers_satisfy_the_protocol(name):
    """Conformance: every controller of the registry, built by its factory, is a Controller
    (reset, step) that holds the vehicle at a 0.5 m step of z."""
    from quadlab.controllers import Controller

    info = REGISTRY[name]
    if not info.available():
        pytest.skip(f"{name} needs {info.requires}")
    ctrl = info.factory(V, "ENU")
    if isinstance(ctrl, CascadeGains):  # the PID: its gains run compiled; the object too
        ctrl = CascadePID(ctrl, V)
    assert isinstance(ctrl, Controller)
    hz = 250.0 if name == "px4" else 100.0  # PX4's rate loop runs at the IMU rate
    res = simulate_loop(V, ctrl, steps(z=0.5), config=SimConfig(duration=5.0, control_hz=hz))
    assert res.ok and abs(res.x[-1, IX.z] - 0.5) < 2e-2, name


def test_ideal_motors_follow_the_command_at_once():
    class Step:
        def reset(self):
            pass

        def step(self, t, x, reference):
            return [V.m * V.g * (1.2 if t >= 0.1 else 1.0), 0, 0, 0]

    res = simulate_loop(V, Step(), config=SimConfig(duration=0.2, actuators="rotors"))
    k0 = 100
    assert res.w[k0 - 1, 0] == pytest.approx(V.hover_rotor_speed)
    assert res.w[k0, 0] == pytest.approx(math.sqrt(1.2) * V.hover_rotor_speed)
    assert res.u[k0, 0] == pytest.approx(1.2 * V.m * V.g)


def test_reference_schedule_semantics():
    r = ReferenceSchedule(initial=(0, 0, 5, 0, 0, 0),
                          steps={"z": [(0.0, 1.0), (1.0, 2.0), (1.0, 3.0), (2.5, 4.0)],
                                 "x": [(0.5, 7.0)]})
    assert r.at(0.0)[2] == 1.0 and r.at(0.0)[0] == 0.0  # a step at t holds from t on
    assert r.at(0.99)[2] == 1.0
    assert r.at(1.0)[2] == 3.0  # two steps at the same time: the later one wins
    assert r.at(1.0 - 1e-12)[2] == 3.0  # instants within 1e-9 s of a step take it
    assert r.at(2.4)[2] == 3.0 and r.at(100.0)[2] == 4.0 and r.at(100.0)[0] == 7.0
    assert ReferenceSchedule(initial=(1, 2, 3, 4, 5, 6)).at(3.0).tolist() == [1, 2, 3, 4, 5, 6]


def test_a_payload_drop_heavier_than_the_vehicle_is_refused_by_single_runs_and_batches():
    from quadlab.simulation import BatchMember, Disturbances, simulate_batch

    drop = Disturbances(payload_time=0.5, payload_mass=-5.0)  # 1.2 kg vehicle
    with pytest.raises(ValueError, match="payload_mass.*1.2 \\+ \\(-5\\) = -3.8 kg"):
        simulate_loop(V, thesis_gains(), steps(z=0.5), disturbances=drop)
    ok = BatchMember(V, thesis_gains(), steps(z=0.5))
    with pytest.raises(ValueError, match="member 1: disturbance payload_mass"):
        simulate_batch([ok, BatchMember(V, thesis_gains(), steps(z=0.5), disturbances=drop)],
                       config=SimConfig(duration=0.5))
    light = Disturbances(payload_time=0.5, payload_mass=-1.0)  # a drop that leaves 0.2 kg
    assert simulate_loop(V, thesis_gains(), steps(z=0.5), disturbances=light,
                         config=SimConfig(duration=0.6)).t[-1] > 0
