r"""Trim and linearisation anywhere, and the plant as a python-control system.

**The flight model** used here is the thesis's Euler-Lagrange model
(:func:`quadlab.dynamics`) plus the steady part of the disturbance model: wind and the
aerodynamic drag on the air-relative velocity ``v_r = v - wind``,
``F = -c1 v_r - c2 |v_r| v_r`` (world frame, :class:`quadlab.Disturbances`), the same
force the compiled simulator applies::

    xdot = f(x, U) = dynamics(x, U) + [0, Fx/m, 0, Fy/m, 0, Fz/m, 0, ...]

**Trim** (:func:`trim`): a steady flight condition is given by the world velocity ``v``, the
heading ``psi`` and the yaw rate ``r``. It holds when the Euler angles' rates are constant
(``phi_dot = theta_dot = 0``, ``psi_dot = r``) and the air-relative velocity turns with the
heading, ``v_dot = r e_z x (v - wind)`` (``e_z`` the world vertical axis; zero for straight
flight; with wind the ground track of a turn is a trochoid). The six equations (three
accelerations, three Euler-angle accelerations) are solved for
``(phi, theta, U1..U4)``: first in closed form from the force balance
``m v_dot = thrust + weight + drag`` (the thrust direction fixes roll and pitch at the given
heading), then polished by a least-squares solve on the full model; the residual is
reported. Hover, climb, descent, forward flight with drag and a steady turn are all cases of
it. A condition is refused with a clear error when a rotor would need a speed outside
``[w_min, w_max]`` or the tilt exceeds ``tilt_max``.

**Linearisation** (:func:`linearize_at`): central differences of ``f`` around the trim point
(steps ``1e-6 max(1, |x_i|)``: truncation and round-off both near ``1e-10`` relative; the
tests compare with the analytic hover Jacobians to 1e-7 and with closed-form drag
derivatives), optionally with the rotors: inputs the rotor speed commands, ``U = M w^2``,
and, with a motor lag, four rotor-speed states ``tau w_dot = w_cmd - w``.
:func:`quadlab.linearize` stays the analytic hover linearisation of the symbolic model.

**python-control** (:func:`plant_nlsys`): the flight model as a
``control.NonlinearIOSystem`` with the thesis's state and input names, continuous (for
``control.linearize``, ``find_eqpt``, ``input_output_response``) or discrete with ``dt = h``
(fixed-step RK4 in ``n_sub`` steps with the input held, as the simulator integrates);
:func:`closed_loop_nlsys` connects the discrete plant to the scenario's PID cascade (also a
discrete system: its integrators, filters and previous errors are the states) with the six
references as inputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._args import MAX_ANGLE, MAX_SPEED, instance, number, vector
from .errors import ArgumentError, InputError
from .frames import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, check_frame, frame_signs
from .linear import output_matrix
from .mixer import mixing_matrix
from .model import dynamics
from .simulation import Disturbances
from .vehicle import Vehicle

if TYPE_CHECKING:  # annotations only (a scenario is read by quadlab.config)
    from .config.scenarios import Scenario

#: a float64 array (SI values)
_F64Array = NDArray[np.float64]

__all__ = ["TrimError", "TrimPoint", "Linearization", "flight_dynamics", "trim",
           "linearize_at", "plant_nlsys", "closed_loop_nlsys"]

_EPS_STEP = 1e-6
_MAX_YAW_RATE = 50.0  # rad/s: the default body-rate limit of a run (docs/outcomes.md)


class TrimError(InputError):
    """A flight condition that cannot be trimmed (rotors, tilt, bad input)."""


def _steady_environment(env: Disturbances | None) -> Disturbances:
    if env is None:
        env = Disturbances()
    instance(env, Disturbances, "environment", "a quadlab.Disturbances (wind and drag) or None",
             type_error=TrimError)
    unsteady = []
    if env.force_steps:
        unsteady.append("force_steps")
    if env.turbulence_std:
        unsteady.append("turbulence_std")
    if env.gust_duration and any(env.gust_velocity):
        unsteady.append("gust")
    if math.isfinite(env.payload_time) and env.payload_mass:
        unsteady.append("payload change")
    if unsteady:
        raise TrimError("a trim is a steady condition: the environment may hold wind and drag "
                        f"only, not {', '.join(unsteady)}")
    return env


def _drag_accel(v: _F64Array, vehicle: Vehicle, env: Disturbances) -> _F64Array:
    vr = v - np.asarray(env.wind_velocity, dtype=v.dtype)
    speed = math.sqrt(float(np.real(vr @ vr)))
    force = -env.drag_linear * vr - env.drag_quadratic * speed * vr
    return force / vehicle.m


def flight_dynamics(x: ArrayLike, u: ArrayLike, vehicle: Vehicle, frame: str = "ENU",
                    environment: Disturbances | None = None) -> _F64Array:
    """``xdot`` of the Euler-Lagrange model plus wind and drag (see the module docstring)."""
    env = _steady_environment(environment)
    x = np.asarray(x, dtype=float)
    xdot = np.array(dynamics(x, u, vehicle, frame), dtype=float)
    if env.drag_linear or env.drag_quadratic:
        a = _drag_accel(x[[1, 3, 5]], vehicle, env)
        xdot[[1, 3, 5]] += a
    return xdot


@dataclass(frozen=True)
class TrimPoint:
    """A steady flight condition and the state and input that hold it.

    Attributes
    ----------
    x, u : numpy.ndarray
        State (thesis order; position 0) and input ``U1..U4``.
    xdot_expected : numpy.ndarray
        What ``f(x, u)`` must equal there (velocity, the turn's acceleration, ``psi_dot``).
    residual : float
        ``max |f(x, u) - xdot_expected|``.
    rotor_speeds : numpy.ndarray
        Rotor speeds that give ``u``, rad/s.
    tilt : float
        Angle between the body and world vertical axes, rad.
    """

    x: _F64Array
    u: _F64Array
    xdot_expected: _F64Array
    residual: float
    rotor_speeds: _F64Array
    tilt: float
    vehicle: Vehicle
    frame: str
    velocity: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    environment: Disturbances = field(default_factory=Disturbances)

    def linearize(self, *, rotors: bool = False) -> Linearization:
        """:func:`linearize_at` this point (what ``quadlab.linearize(at=point)`` calls)."""
        return linearize_at(self, rotors=rotors)

    def describe(self) -> str:
        """One line: the condition and its attitude and thrust."""
        v = self.velocity
        return (f"v = ({v[0]:g}, {v[1]:g}, {v[2]:g}) m/s, psi = {self.yaw:g} rad, "
                f"psi_dot = {self.yaw_rate:g} rad/s: phi = {self.x[6]:.6g} rad, theta = "
                f"{self.x[8]:.6g} rad, U = [{', '.join(f'{c:.6g}' for c in self.u)}], "
                f"residual {self.residual:.1e}")


def trim(vehicle: Vehicle, frame: str = "ENU", velocity: ArrayLike = (0.0, 0.0, 0.0), *,
         yaw: float = 0.0, yaw_rate: float = 0.0, environment: Disturbances | None = None,
         tilt_max: float = math.radians(60.0)) -> TrimPoint:
    """The state and input of a steady flight condition (see the module docstring).

    Parameters
    ----------
    velocity : 3 floats
        World velocity, m/s (the frame's axes: ENU z up, NED z down).
    yaw, yaw_rate : float
        Heading, rad, and its constant rate, rad/s (a steady turn).
    environment : Disturbances, optional
        Wind and drag (other disturbances are not steady and are refused).
    tilt_max : float
        Largest tilt accepted, rad.

    Raises
    ------
    TrimError
        For a non-finite input, or a condition beyond the rotors or the tilt limit.
    """
    instance(vehicle, Vehicle, "vehicle", "a quadlab.Vehicle (Vehicle.preset(NAME))",
             type_error=TrimError)
    frame = check_frame(frame)
    env = _steady_environment(environment)
    v = vector(velocity, "velocity", 3, bound=MAX_SPEED, unit="m/s", error=TrimError,
               type_error=TrimError)
    yaw = number(yaw, "yaw", lo=-MAX_ANGLE, hi=MAX_ANGLE, unit="rad", error=TrimError,
                 type_error=TrimError)
    yaw_rate = number(yaw_rate, "yaw_rate", unit="rad/s", error=TrimError, type_error=TrimError)
    tilt_max = number(tilt_max, "tilt_max", unit="rad", error=TrimError, type_error=TrimError)
    if not 0 < tilt_max < math.pi / 2:
        raise TrimError(f"tilt_max must lie in (0, pi/2) rad, got {tilt_max!r}")
    sigma, _ = frame_signs(frame)
    m, g = vehicle.m, vehicle.g
    ez = np.array([0.0, 0.0, 1.0])
    if abs(yaw_rate) > _MAX_YAW_RATE:
        raise TrimError(f"yaw_rate {yaw_rate:g} rad/s is beyond {_MAX_YAW_RATE:g} rad/s: not a "
                        "flight condition to trim")
    # a steady turn turns the air-relative velocity with the heading (so the drag, the
    # thrust and the attitude stay constant in the turning frame; with wind, the ground track
    # is then a trochoid, not a circle)
    wind = np.asarray(env.wind_velocity, dtype=float)
    a_req = yaw_rate * np.cross(ez, v - wind)
    with np.errstate(all="ignore"):
        drag = _drag_accel(v, vehicle, env) * m if (env.drag_linear or env.drag_quadratic) \
            else np.zeros(3)
        weight = np.array([0.0, 0.0, -sigma * m * g])  # gravity along -up
        thrust = m * a_req - weight - drag  # the thrust vector the rotors must give
        T = float(np.linalg.norm(thrust))
    if not math.isfinite(T):
        raise TrimError(f"the condition needs a non-finite thrust (velocity {tuple(v)} m/s with "
                        "this drag): not a flight condition")
    if T <= 0:
        raise TrimError("the condition needs no thrust (free fall): not a trimmed flight")
    t_max = 4 * vehicle.b * vehicle.w_max**2
    if T > t_max * (1 + 1e-9):
        raise TrimError(f"the condition needs {T:.4g} N of thrust, beyond the rotors' "
                        f"{t_max:.4g} N (4 b w_max^2)")
    tilt0 = math.acos(max(-1.0, min(1.0, abs(thrust[2]) / T)))
    if tilt0 > tilt_max + 1e-9:
        raise TrimError(f"the condition needs a tilt of {math.degrees(tilt0):.1f} deg, beyond "
                        f"tilt_max = {math.degrees(tilt_max):.1f} deg (fly slower, or raise "
                        "tilt_max)")
    # body thrust axis b3 = sigma R e3 points along thrust; in the heading frame
    c, s = math.cos(yaw), math.sin(yaw)
    th = np.array([c * thrust[0] + s * thrust[1], -s * thrust[0] + c * thrust[1], thrust[2]])
    th = sigma * th / T  # R_y(theta) R_x(phi) e3 in the heading frame
    phi0 = math.asin(max(-1.0, min(1.0, -th[1])))
    theta0 = math.atan2(th[0], th[2])
    x = np.zeros(12)
    x[[1, 3, 5]] = v
    x[10], x[11] = yaw, yaw_rate
    expected = np.zeros(12)
    expected[[0, 2, 4]] = v
    expected[[1, 3, 5]] = a_req  # the turn's acceleration (zero in straight flight)
    expected[10] = yaw_rate

    def residual(z: _F64Array) -> _F64Array:
        xx = x.copy()
        xx[6], xx[8] = z[0], z[1]
        r = flight_dynamics(xx, z[2:], vehicle, frame, env) - expected
        return r[[1, 3, 5, 7, 9, 11]]

    from scipy.optimize import least_squares

    z0 = np.array([phi0, theta0, T, 0.0, 0.0, 0.0])
    scale = np.array([1.0, 1.0, max(T, 1.0), vehicle.l * T / 4 + 1e-9,
                      vehicle.l * T / 4 + 1e-9, 0.1 * T / 4 + 1e-9])
    try:
        with np.errstate(all="ignore"):
            sol = least_squares(residual, z0, x_scale=scale, xtol=1e-15, ftol=1e-15,
                                gtol=1e-15)
    except ValueError as exc:
        raise TrimError(f"no trim found for this condition ({exc})") from None
    x[6], x[8] = sol.x[0], sol.x[1]
    u = np.asarray(sol.x[2:], dtype=float)
    res = float(np.max(np.abs(flight_dynamics(x, u, vehicle, frame, env) - expected)))
    if res > 1e-8 * max(1.0, g):
        raise TrimError(f"no trim found for this condition (residual {res:.2e})")
    tilt = math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[8]))))
    if tilt > tilt_max:
        raise TrimError(f"the condition needs a tilt of {math.degrees(tilt):.1f} deg, beyond "
                        f"tilt_max = {math.degrees(tilt_max):.1f} deg (fly slower, or raise "
                        "tilt_max)")
    w2 = np.linalg.solve(mixing_matrix(vehicle, frame), u)
    lo, hi = vehicle.w_min**2, vehicle.w_max**2
    bad = [k for k in range(4) if not lo - 1e-9 * hi <= w2[k] <= hi * (1 + 1e-12)]
    if bad:
        k = bad[0]
        need = math.sqrt(max(w2[k], 0.0))
        raise TrimError(f"the condition needs rotor {k + 1} at {need:.4g} rad/s, outside "
                        f"[w_min, w_max] = [{vehicle.w_min:g}, {vehicle.w_max:g}] rad/s "
                        f"(total thrust {T:.4g} N of {4 * vehicle.b * vehicle.w_max**2:.4g} N)")
    return TrimPoint(x, u, expected, res, np.sqrt(np.maximum(w2, 0.0)), tilt, vehicle, frame,
                     (float(v[0]), float(v[1]), float(v[2])), float(yaw), float(yaw_rate), env)


@dataclass(frozen=True)
class Linearization:
    """``xdot = A dx + B du``, ``y = C dx + D du`` about an operating point.

    ``dx``, ``du`` are deviations from ``(x0, u0)``; ``state_names``, ``input_names`` and
    ``output_names`` label them (the thesis order, plus ``w1..w4`` with motor states).
    ``method`` says how the Jacobians were computed.
    """

    A: _F64Array
    B: _F64Array
    C: _F64Array
    D: _F64Array
    x0: _F64Array
    u0: _F64Array
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    point: TrimPoint
    method: str

    def to_control(self) -> Any:
        """A ``control.StateSpace`` with named signals."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, states=list(self.state_names),
                          inputs=list(self.input_names), outputs=list(self.output_names),
                          name=f"{self.point.vehicle.name}-trim-{self.point.frame}")

    def eigenvalues(self) -> NDArray[np.inexact[Any]]:
        """Eigenvalues of A (a float array when they are all real, else complex)."""
        return np.linalg.eigvals(self.A)

    def controllability_rank(self) -> int:
        """Rank of ``[B, AB, ..., A^(n-1) B]``, each block scaled to unit norm first (the
        same column space; without it the powers of A span 20 decades here and the SVD
        tolerance hides the small blocks).
        """
        return _krylov_rank(self.A, self.B)

    def observability_rank(self) -> int:
        """Rank of ``[C; CA; ...; CA^(n-1)]`` (blocks scaled as for controllability)."""
        return _krylov_rank(self.A.T, self.C.T)


def _krylov_rank(A: _F64Array, B: _F64Array) -> int:
    blocks, X = [], B.copy()
    for _ in range(A.shape[0]):
        norm = float(np.linalg.norm(X))
        blocks.append(X / norm if norm > 0 else X)
        X = A @ (X / norm if norm > 0 else X)
    return int(np.linalg.matrix_rank(np.hstack(blocks)))


def _jacobian(fun: Callable[[_F64Array], _F64Array], z0: _F64Array) -> _F64Array:
    cols = []
    for j in range(z0.size):
        h = _EPS_STEP * max(1.0, abs(z0[j]))
        zp, zm = z0.copy(), z0.copy()
        zp[j] += h
        zm[j] -= h
        cols.append((fun(zp) - fun(zm)) / (2 * h))
    J = np.column_stack(cols)
    # entries below the differences' accuracy are zero: about 1e-10 of the largest entry of
    # the same row (each row is one component of f, with its own rounding)
    row_scale = np.maximum(np.abs(J).max(axis=1, keepdims=True), 1e-300)
    J[np.abs(J) < 1e-9 * row_scale] = 0.0
    return J


def linearize_at(point: TrimPoint, *, rotors: bool = False) -> Linearization:
    """Linearise the flight model at a trim point (central differences).

    With ``rotors=True`` the inputs are the rotor speed commands ``w1_cmd..w4_cmd`` (rad/s;
    ``U = M w^2`` through the mixer) and, if the vehicle has a motor lag, the rotor speeds
    ``w1..w4`` are four more states (``motor_tau w_dot = w_cmd - w``).
    """
    v, frame, env = point.vehicle, point.frame, point.environment
    C = output_matrix()
    if not rotors:
        def f_x(x: _F64Array) -> _F64Array:
            return flight_dynamics(x, point.u, v, frame, env)

        def f_u(u: _F64Array) -> _F64Array:
            return flight_dynamics(point.x, u, v, frame, env)

        A = _jacobian(f_x, point.x.copy())
        B = _jacobian(f_u, point.u.copy())
        return Linearization(A, B, C, np.zeros((6, 4)), point.x.copy(), point.u.copy(),
                             tuple(STATE_NAMES), tuple(INPUT_NAMES), tuple(OUTPUT_NAMES),
                             point, "central differences")
    M = mixing_matrix(v, frame)
    w0 = point.rotor_speeds.copy()
    tau = v.motor_tau
    cmd_names = tuple(f"w{k}_cmd" for k in range(1, 5))
    if tau > 0:
        z0 = np.concatenate([point.x, w0])

        def f_z(z: _F64Array, wc: _F64Array) -> _F64Array:
            xdot = flight_dynamics(z[:12], M @ (z[12:] ** 2), v, frame, env)
            return np.concatenate([xdot, (wc - z[12:]) / tau])

        A = _jacobian(lambda z: f_z(z, w0), z0)
        B = _jacobian(lambda wc: f_z(z0, wc), w0.copy())
        Cz = output_matrix(16)
        names = tuple(STATE_NAMES) + tuple(f"w{k}" for k in range(1, 5))
        return Linearization(A, B, Cz, np.zeros((6, 4)), z0, w0, names, cmd_names,
                             tuple(OUTPUT_NAMES), point, "central differences, motor states")
    A = _jacobian(lambda x: flight_dynamics(x, M @ w0**2, v, frame, env), point.x.copy())
    B = _jacobian(lambda wc: flight_dynamics(point.x, M @ wc**2, v, frame, env), w0.copy())
    return Linearization(A, B, C, np.zeros((6, 4)), point.x.copy(), w0, tuple(STATE_NAMES),
                         cmd_names, tuple(OUTPUT_NAMES), point, "central differences, rotors")


def _rk4(x: _F64Array, u: _F64Array, dt: float, n: int, vehicle: Vehicle, frame: str,
         env: Disturbances) -> _F64Array:
    for _ in range(n):
        k1 = flight_dynamics(x, u, vehicle, frame, env)
        k2 = flight_dynamics(x + 0.5 * dt * k1, u, vehicle, frame, env)
        k3 = flight_dynamics(x + 0.5 * dt * k2, u, vehicle, frame, env)
        k4 = flight_dynamics(x + dt * k3, u, vehicle, frame, env)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def plant_nlsys(vehicle: Vehicle, frame: str = "ENU", *,
                environment: Disturbances | None = None, dt: float | None = None,
                n_sub: int = 10, name: str = "quadrotor") -> Any:
    """The flight model as a ``control.NonlinearIOSystem``.

    States ``x, x_dot, ..., psi_dot`` (thesis order), inputs ``U1..U4``, outputs the 12
    states. ``dt=None``: continuous time. ``dt=h``: discrete time, one step = ``n_sub`` RK4
    steps of ``h / n_sub`` with the input held (the simulator's zero-order hold).
    """
    import control

    frame = check_frame(frame)
    env = _steady_environment(environment)

    if dt is None:
        def updfcn(t: float, x: _F64Array, u: _F64Array, params: Any) -> _F64Array:
            return flight_dynamics(x, u, vehicle, frame, env)
    else:
        if not (math.isfinite(dt) and dt > 0) or n_sub < 1:
            raise ArgumentError(f"need dt > 0 and n_sub >= 1, got {dt!r}, {n_sub!r}")

        def updfcn(t: float, x: _F64Array, u: _F64Array, params: Any) -> _F64Array:
            return _rk4(np.asarray(x, dtype=float), np.asarray(u, dtype=float), dt / n_sub,
                        n_sub, vehicle, frame, env)

    def outfcn(t: float, x: _F64Array, u: _F64Array, params: Any) -> _F64Array:
        return np.asarray(x, dtype=float)

    return control.nlsys(updfcn, outfcn, states=list(STATE_NAMES), inputs=list(INPUT_NAMES),
                         outputs=list(STATE_NAMES), dt=0 if dt is None else dt, name=name)


def closed_loop_nlsys(scenario: Scenario) -> Any:
    """The scenario's closed loop (discrete plant and PID cascade) as a python-control system.

    Inputs: the references ``x_ref, y_ref, z_ref, phi_ref, theta_ref, psi_ref``; outputs: the
    12 states and ``U1..U4``. Only the PID cascade with ideal actuators and no disturbances is
    connected this way (other controllers and the rotor model run in :func:`quadlab.simulate`).
    The controller's initial states are the caller's: zero is the zero start; the bumpless
    start is ``np.ravel(cascade_start(gains, x0))``
    (:func:`quadlab.controllers.cascade.cascade_start`).
    """
    import control

    from .controllers.cascade import LOOPS, CascadeGains, cascade_step
    from .controllers.pid import PIDState

    if scenario.controller_type != "pid" or not isinstance(scenario.controller, CascadeGains):
        raise InputError("closed_loop_nlsys connects the PID cascade only; scenario "
                         f"'{scenario.name}' uses '{scenario.controller_type}'")
    if scenario.config.actuators != "ideal" or scenario.disturbances.active:
        raise InputError("closed_loop_nlsys models ideal actuators without disturbances")
    h = 1.0 / scenario.config.control_hz
    vehicle, frame = scenario.vehicle, scenario.frame
    plant = plant_nlsys(vehicle, frame, dt=h, n_sub=scenario.config.n_sub, name="plant")
    gains = scenario.controller
    n_c = len(LOOPS) * 3
    ref_names = [f"{n}_ref" for n in ("x", "y", "z", "phi", "theta", "psi")]

    def step(x: _F64Array, ref: _F64Array, cstate: _F64Array) -> tuple[_F64Array, _F64Array]:
        c = np.asarray(cstate, dtype=float).reshape(len(LOOPS), 3)
        state = tuple(PIDState(*row) for row in c)
        u, _, new = cascade_step(gains, state, np.asarray(x, dtype=float),
                                 np.asarray(ref, dtype=float), vehicle.m, vehicle.g, frame)
        return u, np.array(new, dtype=float).ravel()

    def c_upd(t: float, c: _F64Array, inp: _F64Array, params: Any) -> _F64Array:
        return step(inp[:12], inp[12:], c)[1]

    def c_out(t: float, c: _F64Array, inp: _F64Array, params: Any) -> _F64Array:
        return step(inp[:12], inp[12:], c)[0]

    ctrl = control.nlsys(c_upd, c_out, states=[f"pid{i}" for i in range(n_c)],
                         inputs=list(STATE_NAMES) + ref_names, outputs=list(INPUT_NAMES),
                         dt=h, name="cascade")
    return control.interconnect(
        [plant, ctrl], inputs=ref_names, outputs=list(STATE_NAMES) + list(INPUT_NAMES),
        connections=[[f"plant.{u}", f"cascade.{u}"] for u in INPUT_NAMES]
        + [[f"cascade.{s}", f"plant.{s}"] for s in STATE_NAMES],
        dt=h, name=f"{scenario.name}-closed-loop")
