r"""The loop models of PX4's cascade (:mod:`quadlab.controllers.px4`) at hover, each sampled
at the period PX4 runs it, and their margins: what the tuner constrains for ``type = "px4"``
as it constrains the PID loops' (:class:`~quadlab.tuning.optimize.Constraints`).

Per axis, linearised at hover, from the inside out:

* **rate** (roll, pitch, yaw; at the control rate ``h``): PX4's rate PID, ``tau = K P e +
  K I h / (z - 1) e - K D a (z - 1) / (h (z - (1 - a))) omega + FF omega_sp`` (the
  derivative on the measured rate, its first-order low-pass ``a`` at ``IMU_DGYRO_CUTOFF``;
  the yaw torque low-passed at ``MC_YAW_TQ_CUTOFF``), on the rigid body
  ``omega' = k tau / I`` with ``k`` the torque of a unit normalised torque through the
  vehicle's normalised allocation (``(E A)_{ii}``, :func:`~quadlab.controllers.px4.
  effectiveness_matrix`, :func:`~quadlab.controllers.px4.allocation_matrix`), a first-order
  motor lag and the control delay (whole control periods), under a zero-order hold;
* **attitude** (at ``attitude_hz``): ``omega_sp = MC_*_P (angle_sp - angle)`` (for small
  errors PX4's quaternion error is the angle error; the yaw weight cancels with its
  compensation) on the closed rate loop, held over the attitude period;
* **velocity** (at ``position_hz``): PX4's velocity PID with acceleration output (the
  derivative on the measured velocity, low-passed at 5 Hz) on the closed inner loops:
  vertically the thrust ``T = MPC_THR_HOVER (1 - a / g)`` through the allocation (the
  acceleration ``4 T_max MPC_THR_HOVER / (m g)`` times the set-point), horizontally the
  tilt set-point ``a / g`` through the closed attitude loop (pitch for x, roll for y) and
  ``v' = g tilt`` (whatever ``MPC_THR_HOVER``: at trim the vertical loop's integrator holds
  the thrust ``m g / cos(tilt)``, so the horizontal acceleration is ``g tan(tilt)``);
* **position** (at ``position_hz``): ``v_sp = MPC_*_P (p_sp - p)`` on the closed velocity
  loop.

An inner loop is lifted to its outer loop's period exactly (the set-point held for the
``N`` inner periods, the output sampled every ``N``: ``A^N``, ``sum A^j B``), so the outer
loops see the inner ones as PX4 runs them; the attitude loop inside the horizontal loops
is run at the control instants the kernel runs it (an attitude period of 3.2 control
periods at ``control_hz`` 800: instants 0, 4, 7, 10, 13 of the position period's 16). The
position period must be a whole number of control periods and of attitude periods
(:func:`px4_loop_model` refuses otherwise: the kernel's schedule would change from one
position period to the next); the attitude loop's own margins are at its period rounded to
whole control periods. Limits (tilt, rates, thrust, anti-windup,
integrator limits) are not in a linear model. Each loop's open loop is broken at its
controller's output; its margins are those of :mod:`quadlab.tuning.frequency` (the same
definitions as the PID loops'), stability from the closed loop's poles.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..controllers.px4 import PX4Controller, allocation_matrix, effectiveness_matrix
from ..errors import InputError
from .frequency import Margins, _margins_rows

__all__ = ["PX4LoopModel", "PX4_LOOPS", "px4_loop_model", "px4_loops", "px4_margins",
           "loop_period"]

#: The loops modelled, inside out.
PX4_LOOPS = ("roll rate", "pitch rate", "yaw rate", "roll", "pitch", "yaw",
             "z velocity", "z position", "x velocity", "x position", "y velocity",
             "y position")

_F = NDArray[np.float64]


@dataclass(frozen=True)
class PX4LoopModel:
    """The plant around PX4's cascade at hover: what the loop models are built on.

    Attributes
    ----------
    h : float
        The rate loop's period (the control period), s.
    n_att, n_pos : int
        The attitude and position loops' periods in rate periods (the attitude loop's
        rounded when it is not a whole number: the attitude loop's own model).
    attitude_steps : tuple of int
        The rate periods, from a position instant, at which the kernel runs the attitude
        loop within a position period (the horizontal loops' lift; empty: every ``n_att``).
    torque : tuple of 3 floats
        Roll, pitch, yaw torque of a unit normalised torque through the allocation, N m.
    inertia : tuple of 3 floats
        ``Ixx, Iyy, Izz``, kg m^2.
    thrust_gain : float
        Vertical acceleration per unit of the acceleration set-point at hover (1 when
        ``MPC_THR_HOVER`` is the vehicle's hover thrust); the vertical loops' only (the
        horizontal acceleration of a tilt is ``g tan(tilt)`` at trim).
    g : float
    motor_tau : float
        First-order motor lag, s (0: none).
    delay : int
        Control delay, control periods.
    """

    h: float
    n_att: int
    n_pos: int
    torque: tuple[float, float, float]
    inertia: tuple[float, float, float]
    thrust_gain: float
    g: float
    motor_tau: float = 0.0
    delay: int = 0
    attitude_steps: tuple[int, ...] = ()

    def describe(self) -> str:
        """One line: what the model contains."""
        att = f"every {self.n_att}"
        if self.attitude_steps and self.attitude_steps != tuple(range(0, self.n_pos,
                                                                      self.n_att)):
            att = f"at {', '.join(map(str, self.attitude_steps))} of every {self.n_pos}"
        parts = [f"rigid body through PX4's allocation, rate loop h = {self.h:g} s, "
                 f"attitude {att}, position every {self.n_pos} period(s)"]
        if self.motor_tau > 0:
            parts.append(f"motor lag {self.motor_tau:g} s")
        if self.delay:
            parts.append(f"control delay {self.delay} sample(s)")
        return ", ".join(parts)


def _periods(period: float, h: float) -> int:
    """A loop period in rate periods (the kernel runs it at the first control instant at or
    after its time: at least every instant).
    """
    return max(1, int(round(period / h)))


def _instants(period: float, h: float, n: int) -> list[bool]:
    """Which of the first ``n`` control instants ``j h`` run a loop of ``period``: the
    kernel's rule (``quadlab._engine.ctrl_px4``: due at the first instant at or after its
    time, the next time ``period`` later).
    """
    eps = 1e-9 * max(h, 1e-6)
    due, out = 0.0, []
    for j in range(n):
        t = j * h
        runs = t >= due - eps
        while due <= t + eps:
            due += period
        out.append(runs)
    return out


def _attitude_schedule(controller: PX4Controller, h: float) -> tuple[int, ...]:
    """The control instants (rate periods from a position instant) at which the kernel runs
    the attitude loop within one position period, the same every position period.

    Raises
    ------
    InputError
        The position period is not a whole number of control periods, or not a whole
        number of attitude periods that are longer than the control period: the kernel's
        schedule then differs from one position period to the next (no linear model at the
        position period holds it).
    """
    tp, ta = 1.0 / controller.position_hz, 1.0 / controller.attitude_hz
    n_pos = _periods(tp, h)
    periods = 4
    pos = _instants(tp, h, n_pos * periods)
    att = _instants(ta, h, n_pos * periods)
    first = att[:n_pos]
    if pos != ([True] + [False] * (n_pos - 1)) * periods or att != first * periods:
        raise InputError(
            f"the PX4 loop model needs the position loop's period ({tp:g} s, position_hz "
            f"{controller.position_hz:g}) to be a whole number of control periods ({h:g} s, "
            f"control_hz {1 / h:g}) and of attitude periods ({ta:g} s, attitude_hz "
            f"{controller.attitude_hz:g}) when these are longer than the control period: "
            "the kernel runs each loop at the first control instant at or after its time, "
            "so its schedule differs from one position period to the next. Fix: choose "
            "control_hz, [controller.options] attitude_hz and position_hz so that "
            "control_hz / position_hz is a whole number and attitude_hz / position_hz too "
            "(or attitude_hz >= control_hz)")
    return tuple(j for j, runs in enumerate(first) if runs)


def px4_loop_model(controller: PX4Controller, h: float, motor_tau: float = 0.0,
                   delay: int = 0) -> PX4LoopModel:
    """The :class:`PX4LoopModel` of ``controller``'s vehicle and allocation for the rate
    period ``h``, the motor lag and the control delay.
    """
    v = controller.vehicle
    E = effectiveness_matrix(v)
    A = allocation_matrix(v)
    EA = E @ A
    p = controller.params
    # the motors: PX4's output of the normalised thrust, the motor's thrust of that output;
    # their slope at hover (1 when the motors are PX4's model)
    f = p["THR_MDL_FAC"]
    fm = f if controller.motor_fac is None else controller.motor_fac
    hover = p["MPC_THR_HOVER"]
    u = hover if f <= 0 else (-(1 - f) + math.sqrt((1 - f) ** 2 + 4 * f * hover)) / (2 * f)
    slope = ((1 - fm) + 2 * fm * u) / ((1 - f) + 2 * f * u)
    thrust = abs(float(EA[5, 5])) * slope  # N per unit normalised thrust
    return PX4LoopModel(
        h=float(h), n_att=_periods(1.0 / controller.attitude_hz, h),
        n_pos=_periods(1.0 / controller.position_hz, h),
        attitude_steps=_attitude_schedule(controller, h),
        torque=(float(EA[0, 0]) * slope, float(EA[1, 1]) * slope, float(EA[2, 2]) * slope),
        inertia=(v.Ixx, v.Iyy, v.Izz), thrust_gain=thrust * hover / (v.m * v.g), g=v.g,
        motor_tau=float(motor_tau), delay=int(delay))


# ------------------------------------------------------------------ state-space pieces
@dataclass(frozen=True)
class _SS:
    """A discrete state-space system ``x' = A x + B u, y = C x + D u``."""

    A: _F
    B: _F
    C: _F
    D: _F


def _zoh(Ac: _F, Bc: _F, h: float) -> tuple[_F, _F]:
    """Zero-order-hold discretisation of ``x' = Ac x + Bc u``."""
    from scipy.linalg import expm

    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac, Bc
    Md = expm(M * h)
    return Md[:n, :n], Md[:n, n:]


@functools.lru_cache(maxsize=256)
def _plant(gain: float, tau: float, h: float, delay: int, outputs: int,
           tilt_gain: float = 0.0) -> _SS:
    """The fine (rate-period) plant from the normalised input to its first ``outputs`` of
    (rate, angle, velocity, position): a lag ``tau``, then the chain of integrators
    ``rate' = gain u``, ``angle' = rate``, ``velocity' = tilt_gain angle``, ``position' =
    velocity``, cut after the last output (a state downstream of the measurement is no part
    of the loop), behind ``delay`` samples.
    """
    lag = 1 if tau > 0 else 0
    n = lag + outputs
    Ac = np.zeros((n, n))
    Bc = np.zeros((n, 1))
    if tau > 0:
        Ac[0, 0] = -1.0 / tau
        Bc[0, 0] = gain / tau
        Ac[1, 0] = 1.0
    else:
        Bc[0, 0] = gain
    for k in range(1, outputs):
        Ac[lag + k, lag + k - 1] = tilt_gain if k == 2 else 1.0
    A, B = _zoh(Ac, Bc, h)
    C = np.zeros((outputs, n))
    for k in range(outputs):
        C[k, lag + k] = 1.0
    if delay:  # a shift register on the input
        nd = n + delay
        Ad = np.zeros((nd, nd))
        Ad[:n, :n] = A
        Ad[:n, n + delay - 1:n + delay] = B
        for j in range(1, delay):
            Ad[n + j, n + j - 1] = 1.0
        Bd = np.zeros((nd, 1))
        Bd[n, 0] = 1.0
        A, B, C = Ad, Bd, np.hstack([C, np.zeros((outputs, delay))])
    return _SS(A, B, C, np.zeros((outputs, 1)))


def _pid(kp: float, ki: float, kd: float, ff: float, h: float, a: float,
         out_lowpass: float = 1.0) -> _SS:
    """PX4's PID at period ``h`` as a system of inputs ``(set-point, measurement)``:
    ``u = kp e + xi - kd d + ff sp``, ``xi' = xi + ki h e``, ``d`` the backward difference of
    the measurement low-passed with coefficient ``a``; the output low-passed with
    ``out_lowpass`` (1: none). States ``xi, previous measurement, previous d[, u]``.
    """
    # y = (1 - a) d_prev + a (m - m_prev) / h
    nd = 3 if out_lowpass >= 1.0 else 4
    A = np.zeros((nd, nd))
    B = np.zeros((nd, 2))
    C = np.zeros((1, nd))
    D = np.zeros((1, 2))
    # the raw output u = kp (sp - m) + xi - kd ((1 - a) d_prev + a (m - m_prev) / h) + ff sp
    cu = np.array([1.0, kd * a / h, -kd * (1 - a), 0.0][:nd])
    du = np.array([kp + ff, -kp - kd * a / h])
    A[0, 0] = 1.0 if ki != 0 else 0.0  # no integral action: a state at rest, no pole at 1
    B[0] = [ki * h, -ki * h]
    B[1, 1] = 1.0  # m_prev' = m
    A[2, 1], A[2, 2] = -a / h, 1 - a  # d' = (1 - a) d_prev + a (m - m_prev) / h
    B[2, 1] = a / h
    if nd == 3:
        C[0], D[0] = cu, du
    else:  # uf = uf_prev + b (u - uf_prev); the state holds uf
        b = out_lowpass
        A[3] = b * cu
        A[3, 3] = 1 - b
        B[3] = b * du
        C[0] = b * cu
        C[0, 3] = 1 - b
        D[0] = b * du
    return _SS(A, B, C, D)


def _gain(k: float) -> _SS:
    """A static P controller of inputs ``(set-point, measurement)``."""
    return _SS(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), np.array([[k, -k]]))


def _close(plant: _SS, ctrl: _SS, meas: int) -> _SS:
    """The closed loop of ``plant`` (its ``meas``-th output fed back) under ``ctrl``
    (inputs set-point, measurement): input the set-point, outputs the plant's. The plant has
    no feed-through.
    """
    n, nc = plant.A.shape[0], ctrl.A.shape[0]
    c = plant.C[meas:meas + 1]
    bsp, bfb = ctrl.B[:, :1], ctrl.B[:, 1:]
    dsp, dfb = ctrl.D[0, 0], ctrl.D[0, 1]
    A = np.zeros((n + nc, n + nc))
    A[:n, :n] = plant.A + dfb * plant.B @ c
    A[:n, n:] = plant.B @ ctrl.C
    A[n:, :n] = bfb @ c
    A[n:, n:] = ctrl.A
    B = np.vstack([plant.B * dsp, bsp])
    C = np.hstack([plant.C, np.zeros((plant.C.shape[0], nc))])
    return _SS(A, B, C, np.zeros((plant.C.shape[0], 1)))


def _open(plant: _SS, ctrl: _SS, meas: int) -> _SS:
    """The open loop broken at the controller's output: ``L = -u_out / u_in`` with the
    set-point zero (the closed loop is ``1 / (1 + L)``).
    """
    n, nc = plant.A.shape[0], ctrl.A.shape[0]
    c = plant.C[meas:meas + 1]
    bfb, dfb = ctrl.B[:, 1:], ctrl.D[0, 1]
    A = np.zeros((n + nc, n + nc))
    A[:n, :n] = plant.A
    A[n:, :n] = bfb @ c
    A[n:, n:] = ctrl.A
    B = np.vstack([plant.B, np.zeros((nc, 1))])
    C = -np.hstack([dfb * c, ctrl.C])
    return _SS(A, B, C, np.zeros((1, 1)))


def _lift(s: _SS, n: int) -> _SS:
    """``s`` seen every ``n`` samples with its input held over them."""
    if n == 1:
        return s
    A = np.eye(s.A.shape[0])
    B = np.zeros_like(s.B)
    for _ in range(n):
        B = s.A @ B + s.B
        A = s.A @ A
    return _SS(A, B, s.C, s.D)


def _lift_held(s: _SS, k: float, steps: tuple[int, ...], n: int) -> _SS:
    """``s`` (input a rate set-point) under a P loop on its second output, the P loop run at
    the rate periods ``steps`` (the first 0) of ``n`` and its output held between them, seen
    every ``n`` periods with its set-point held: the exact lift of an outer loop whose
    period is not a whole number of the P loop's.
    """
    nx = s.A.shape[0]
    c1 = s.C[1:2]
    # the state (x, held u): the P loop's step, the hold's step
    m_run = np.zeros((nx + 1, nx + 1))
    m_run[:nx, :nx] = s.A - k * s.B @ c1
    m_run[nx, :nx] = -k * c1[0]
    n_run = np.vstack([k * s.B, [[k]]])
    m_hold = np.eye(nx + 1)
    m_hold[:nx, :nx], m_hold[:nx, nx:] = s.A, s.B
    A = np.eye(nx + 1)
    B = np.zeros((nx + 1, 1))
    run = set(steps)
    for j in range(n):
        if j in run:
            A, B = m_run @ A, m_run @ B + n_run
        else:
            A, B = m_hold @ A, m_hold @ B
    # the first step runs the P loop: the held value at a position instant does not matter
    return _SS(A[:nx, :nx], B[:nx], s.C, s.D)


def _lowpass_coeff(dt: float, hz: float) -> float:
    """The kernel's first-order low-pass coefficient (1: no filter)."""
    return 1.0 if hz <= 0 else dt / (dt + 1.0 / (2.0 * math.pi * hz))


@dataclass(frozen=True)
class _Loop:
    """One loop: its open loop, its closed loop (for the poles), its period."""

    name: str
    open: _SS
    closed: _SS
    h: float


def _group_values(controller: PX4Controller) -> dict[str, tuple[float, ...]]:
    """Each group of loops (an axis's rate and attitude loops with, for roll and pitch, the
    horizontal loops they carry; the vertical loops) -> the parameters it depends on.
    """
    p = controller.params.as_dict()
    xy = tuple(p[f"MPC_XY_VEL_{k}_ACC"] for k in "PID") + (p["MPC_XY_P"],)
    out = {}
    for axis in ("ROLL", "PITCH", "YAW"):
        out[axis] = (tuple(p[f"MC_{axis}RATE_{k}"] for k in ("K", "P", "I", "D", "FF"))
                     + (p["IMU_DGYRO_CUTOFF"], p["MC_YAW_TQ_CUTOFF"] if axis == "YAW" else 0.0,
                        p[f"MC_{axis}_P"]) + (xy if axis != "YAW" else (0.0,) * 4))
    out["Z"] = tuple(p[f"MPC_Z_VEL_{k}_ACC"] for k in "PID") + (p["MPC_Z_P"],)
    return out


def _group_loops(group: str, v: tuple[float, ...], model: PX4LoopModel) -> list[_Loop]:
    """The loops of one group (:func:`_group_values`) on ``model``."""
    h = model.h
    ha, hp = model.n_att * h, model.n_pos * h
    a_vel = _lowpass_coeff(hp, 5.0)
    out: list[_Loop] = []

    def loop(name: str, plant: _SS, ctrl: _SS, meas: int, period: float) -> _SS:
        closed = _close(plant, ctrl, meas)
        out.append(_Loop(name, _open(plant, ctrl, meas), closed, period))
        return closed

    if group == "Z":  # the acceleration set-point -> thrust -> lag -> velocity, position
        vel = _pid(v[0], v[1], v[2], 0.0, hp, a_vel)
        loop("z velocity", _lift(_plant(model.thrust_gain, model.motor_tau, h, model.delay, 1),
                                 model.n_pos), vel, 0, hp)
        closed = _close(_lift(_plant(model.thrust_gain, model.motor_tau, h, model.delay, 2),
                              model.n_pos), vel, 0)
        loop("z position", closed, _gain(v[3]), 1, hp)
        return out
    k, kp, ki, kd, ff, dgyro, tq_hz, att_p = v[:8]
    rate = _pid(k * kp, k * ki, k * kd, ff, h, _lowpass_coeff(h, dgyro),
                _lowpass_coeff(h, tq_hz) if group == "YAW" else 1.0)
    att = _gain(att_p)
    i = ("ROLL", "PITCH", "YAW").index(group)
    gain = model.torque[i] / model.inertia[i]
    tilt = model.g  # at trim the vertical loop holds m g / cos(tilt): v' = g tan(tilt)
    name = group.lower()
    loop(f"{name} rate", _plant(gain, model.motor_tau, h, model.delay, 1), rate, 0, h)
    loop(name, _lift(_close(_plant(gain, model.motor_tau, h, model.delay, 2), rate, 0),
                     model.n_att), att, 1, ha)
    if group == "YAW":
        return out

    def inner(outputs: int) -> _SS:
        """The closed attitude loop over the chain to ``outputs`` (at the position period,
        the set-point the tilt a / g).
        """
        plant = _plant(gain, model.motor_tau, h, model.delay, outputs, tilt)
        steps = model.attitude_steps or tuple(range(0, model.n_pos, model.n_att))
        s = _lift_held(_close(plant, rate, 0), att_p, steps, model.n_pos)
        return _SS(s.A, s.B / model.g, s.C, s.D)

    xy = "x" if group == "PITCH" else "y"  # pitch moves x, roll y
    vel = _pid(v[8], v[9], v[10], 0.0, hp, a_vel)
    loop(f"{xy} velocity", inner(3), vel, 2, hp)
    loop(f"{xy} position", _close(inner(4), vel, 2), _gain(v[11]), 3, hp)
    return out


def px4_loops(controller: PX4Controller, model: PX4LoopModel) -> list[_Loop]:
    """Every loop of :data:`PX4_LOOPS` of ``controller`` on ``model``."""
    out = [lp for group, v in _group_values(controller).items()
           for lp in _group_loops(group, v, model)]
    order = {n: i for i, n in enumerate(PX4_LOOPS)}
    return sorted(out, key=lambda lp: order[lp.name])


def _response(s: _SS, w: _F, h: float) -> NDArray[np.complex128]:
    """``C (zI - A)^-1 B + D`` at ``z = exp(j w h)`` (single input, single output), through
    its transfer function (a tenth of the time of a solve per frequency; within 1e-3 of it).
    """
    from scipy.signal import ss2tf

    num, den = ss2tf(s.A, s.B, s.C, s.D)
    z = np.exp(1j * w * h)
    return np.asarray(np.polyval(num[0], z) / np.polyval(den, z), dtype=np.complex128)


def _grid(h: float, n: int = 1200) -> _F:
    return np.logspace(math.log10(1e-3 / h), math.log10(math.pi / h * (1 - 1e-6)), n)


def px4_margins(controller: PX4Controller, model: PX4LoopModel) -> dict[str, Margins]:
    """Loop name (:data:`PX4_LOOPS`) -> the :class:`~quadlab.tuning.frequency.Margins` of that
    loop (gain, phase, delay margins and the peak sensitivity of its open loop at its own
    period; stability from its closed loop's poles).
    """
    found = {name: m for group, v in _group_values(controller).items()
             for name, m in _group_margins(group, v, model)}
    return {name: found[name] for name in PX4_LOOPS}


@functools.lru_cache(maxsize=4096)
def _group_margins(group: str, v: tuple[float, ...], model: PX4LoopModel
                   ) -> tuple[tuple[str, Margins], ...]:
    """The margins of one group's loops (cached: a search's polish changes one parameter at
    a time, and the yaw loops are not searched).
    """
    out = []
    for lp in _group_loops(group, v, model):
        w = _grid(lp.h)
        L = _response(lp.open, w, lp.h)
        rho = float(np.max(np.abs(np.linalg.eigvals(lp.closed.A)))) if lp.closed.A.size else 0.0
        out.append((lp.name, _margins_rows(w, L[None, :], np.array([rho]))[0]))
    return tuple(out)


def loop_period(name: str, model: PX4LoopModel) -> float:
    """The period of loop ``name`` on ``model``, s."""
    if name.endswith("rate"):
        return model.h
    if name in ("roll", "pitch", "yaw"):
        return model.h * model.n_att
    return model.h * model.n_pos
