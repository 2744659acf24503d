"""Every packed array of the engine, with its named offsets and its pack function.

No other module uses a literal offset into a packed array: they import the names here.

Controller kernels
------------------
Every compiled controller is a kernel with the one signature::

    kernel(t, h, xm, om, ref, P, Z, u, att) -> None

* ``t`` (s) the control instant, ``h`` (s) the control period;
* ``xm`` (12,) the measured state in the thesis order (``quadlab.frames.STATE_NAMES``);
* ``om`` (3,) the measured body rates (p, q, r) in rad/s (from the quaternion plant, or
  ``W(eta) eta_dot`` of the measured state with the Euler-angle plants);
* ``ref`` (N_REF,) the reference of that instant: ``REF_POS`` (x, y, z), ``REF_ATT``
  (phi, theta, psi), then the feed-forward ``REF_VEL`` (3, m/s) and ``REF_ACC`` (3, m/s^2),
  zero for a set-point;
* ``P`` (N_CP,) the controller's packed parameters (its section below, written once by its
  pack function);
* ``Z`` (N_Z,) the controller's state, zero at the start of a run (the controller's
  ``reset()``), updated in place; a kernel that starts from the first measurement (the
  cascade's bumpless start, LQG's estimate) does so at its first sample;
* ``u`` (4,) receives U1..U4 (N, N, N, N m);
* ``att`` (2,) receives the roll and pitch set-points to record (what the Python class
  exposes as ``attitude_reference``; ``ref[REF_ATT]``, ``ref[REF_ATT + 1]`` if it has none).

``P[CP_KIND]`` is the controller's kind (``K_*``), which
:func:`quadlab._engine.control.control_step` dispatches on.
"""

from __future__ import annotations

import math
from collections import namedtuple
from functools import lru_cache

import numpy as np

# ------------------------------------------------------------------ the state (thesis order)
(ST_X, ST_VX, ST_Y, ST_VY, ST_Z, ST_VZ, ST_PHI, ST_DPHI, ST_THETA, ST_DTHETA, ST_PSI,
 ST_DPSI) = range(12)
N_STATE = 12

# ------------------------------------------------------------------ vehicle parameters
# (the last four are derived reciprocals, so that the compiled loop multiplies instead of
# dividing)
P_M, P_G, P_L, P_IXX, P_IYY, P_IZZ, P_SIGMA, P_MINV, P_IIXX, P_IIYY, P_IIZZ, P_JR = range(12)
N_PARAMS = 12


def pack_vehicle(vehicle, frame: str = "ENU") -> np.ndarray:
    """A :class:`~quadlab.vehicle.Vehicle` in a frame as the parameter row of the physics."""
    from ..frames import frame_signs

    sigma, _ = frame_signs(frame)
    p = np.empty(N_PARAMS)
    p[P_M], p[P_G], p[P_L] = vehicle.m, vehicle.g, vehicle.l
    p[P_IXX], p[P_IYY], p[P_IZZ] = vehicle.Ixx, vehicle.Iyy, vehicle.Izz
    p[P_SIGMA] = sigma
    p[P_MINV] = 1.0 / vehicle.m
    p[P_IIXX], p[P_IIYY], p[P_IIZZ] = 1.0 / vehicle.Ixx, 1.0 / vehicle.Iyy, 1.0 / vehicle.Izz
    p[P_JR] = vehicle.Jr
    return p


# ------------------------------------------------------------------ actuators
#: rotors on (1/0), squared speed limits (rad^2/s^2), motor time constant (s)
A_ROTORS, A_W2MIN, A_W2MAX, A_TAU = range(4)
N_ACT = 4


def pack_actuators(vehicle, config) -> np.ndarray:
    """The actuator row of a vehicle under a :class:`~quadlab.SimConfig`."""
    rotors = config.actuators == "rotors"
    tau = vehicle.motor_tau if config.motor_tau is None else config.motor_tau
    act = np.zeros(N_ACT)
    act[A_ROTORS] = 1.0 if rotors else 0.0
    act[A_W2MIN] = vehicle.w_min**2
    act[A_W2MAX] = vehicle.w_max**2 if math.isfinite(vehicle.w_max) else np.inf
    act[A_TAU] = tau if rotors else 0.0
    if getattr(config, "battery", None) is not None:
        pack_battery(act, config.battery, vehicle)
    return act


# ---- rotor faults (quadlab.faults), appended to the actuator row ----
#: the number of rotor faults (0: none, the usual flight), then MAX_FAULTS slots of
#: FT_N entries each from A_FAULT: the rotor (0..3, as a float), its start time (s), its
#: effectiveness (0..1), stuck (1/0)
A_NFAULT = A_TAU + 1
A_FAULT = A_NFAULT + 1
FT_ROTOR, FT_TIME, FT_EFF, FT_STUCK = range(4)
FT_N = 4
N_FAULT_SLOTS = 4  # quadlab.faults.MAX_FAULTS
# ---- the battery (quadlab.battery, .power.battery_step), appended after the faults ----
#: on (1/0); capacity (C); charge drawn (C, the run's state, updated in place); the pack's
#: open-circuit voltage empty and full (V); internal resistance (ohm); cutoff (V, pack);
#: efficiency; avionics power (W); the rotors' drag coefficient d; the nominal w_max^2;
#: the initial state of charge; the last terminal voltage (V, state)
(A_BAT, A_BAT_C, A_BAT_Q, A_BAT_E0, A_BAT_E1, A_BAT_R, A_BAT_VCUT, A_BAT_ETA, A_BAT_AUX,
 A_BAT_D, A_BAT_W2MAX, A_BAT_S0, A_BAT_V) = range(A_FAULT + N_FAULT_SLOTS * FT_N,
                                                  A_FAULT + N_FAULT_SLOTS * FT_N + 13)
N_ACT = A_BAT_V + 1  # the whole row (the four above, the faults, the battery)


def pack_battery(act: np.ndarray, battery, vehicle) -> np.ndarray:
    """Write a :class:`quadlab.battery.Battery` into an actuator row, in place (it switches
    the rotors on, as :func:`pack_faults`). The first limit ``A_W2MAX`` is the unloaded
    pack's (``w_max * E / V_full``).
    """
    act[A_BAT] = 1.0
    act[A_BAT_C] = battery.coulombs
    act[A_BAT_Q] = 0.0
    act[A_BAT_E0] = battery.open_circuit(0.0)
    act[A_BAT_E1] = battery.v_full_pack
    act[A_BAT_R] = battery.internal_resistance
    act[A_BAT_VCUT] = battery.cells * battery.v_cutoff
    act[A_BAT_ETA] = battery.efficiency
    act[A_BAT_AUX] = battery.avionics_w
    act[A_BAT_D] = vehicle.d
    act[A_BAT_W2MAX] = act[A_W2MAX]
    act[A_BAT_S0] = battery.initial_charge
    v = battery.open_circuit(battery.initial_charge)
    act[A_BAT_V] = v
    act[A_W2MAX] = act[A_BAT_W2MAX] * (v / battery.v_full_pack) ** 2
    act[A_ROTORS] = 1.0
    return act


def pack_faults(act: np.ndarray, faults) -> np.ndarray:
    """Write rotor faults (:class:`quadlab.faults.RotorFault`, at most N_FAULT_SLOTS) into an
    actuator row, in place. A faulted run needs per-rotor thrusts: its rotors are switched
    on (``A_ROTORS``; with "ideal" actuators the motors stay ideal: ``A_TAU`` 0, speeds
    clipped to their limits).
    """
    act[A_NFAULT] = len(faults)
    for j, f in enumerate(faults):
        o = A_FAULT + j * FT_N
        act[o + FT_ROTOR] = f.rotor - 1
        act[o + FT_TIME] = f.time
        act[o + FT_EFF] = f.gain
        act[o + FT_STUCK] = 1.0 if f.stuck else 0.0
    if faults:
        act[A_ROTORS] = 1.0
    return act


# ------------------------------------------------------------------ outcome codes
# (quadlab.simulation.OUTCOMES maps each to its SimStatus and cause): completed, NaN or infinity,
# speed or Euler rate beyond its limit, |position| beyond its limit, pitch at +-90 deg, a
# Python controller's bad command, ground impact too fast, tilted too long, body rate too
# high, too far from the reference
OK, NAN, DIVERGED, OUT, GIMBAL, CTRL, CRASH, TILT, SPIN, FAR = range(10)
#: the battery ran out: its charge, its terminal voltage under the cutoff, a power it
#: cannot give
BATTERY, BATTERY_CUTOFF, BATTERY_POWER = 10, 11, 12

# ------------------------------------------------------------------ limits
# |position| (m), |velocity| (m/s), |Euler rate| (rad/s), cos of the largest tilt, tilt dwell
# (s), largest |body rate| (rad/s), largest distance from the reference position (m), ground
# on (1/0), ground height along the world up axis (m), crash speed (m/s), the largest tilt (rad)
(B_POS, B_SPEED, B_RATE, B_COS_TILT, B_DWELL, B_BODY_RATE, B_DIST, B_GROUND, B_GROUND_H,
 B_CRASH, B_TILT) = range(11)
#: then the ground effect's rotor radius (m; 0: no ground effect, .aero.ground_effect_gain)
B_GE_R = 11
N_BOUNDS = 12


def pack_limits(config) -> np.ndarray:
    """The limits and the ground of a :class:`~quadlab.SimConfig`."""
    b = np.zeros(N_BOUNDS)
    b[B_POS], b[B_SPEED], b[B_RATE] = config.max_position, config.max_speed, config.max_rate
    b[B_COS_TILT] = math.cos(config.max_tilt)
    b[B_TILT] = config.max_tilt
    b[B_DWELL] = config.tilt_dwell
    b[B_BODY_RATE] = config.max_body_rate
    b[B_DIST] = config.max_distance
    b[B_GROUND] = 0.0 if config.ground_height is None else 1.0
    b[B_GROUND_H] = 0.0 if config.ground_height is None else config.ground_height
    b[B_CRASH] = config.crash_speed
    radius = getattr(config, "ground_effect_radius", None)
    b[B_GE_R] = 0.0 if radius is None else radius
    return b


# ------------------------------------------------------------------ record columns
# t, x (12), u applied (4), u commanded (4), w (4), sat (4), ref (6)
C_T, C_X, C_UA, C_UC, C_W, C_S, C_R = 0, 1, 13, 17, 21, 25, 29
N_COLS = 35

# ------------------------------------------------------------------ environment
(E_TURB_STD, E_TURB_TAU, E_PAY_T, E_PAY_DM, E_DELAY, E_SENSOR, E_WX, E_WY, E_WZ, E_CLIN,
 E_CQUAD, E_GUST_T0, E_GUST_T, E_GUST_X, E_GUST_Y, E_GUST_Z, E_GYRO) = range(17)
N_ENV = 17
#: rows of the sensor array: noise standard deviation, bias (12 columns each, thesis order)
SN_STD, SN_BIAS = 0, 1
#: columns of a force step: its time, then the force (N, world)
FS_T, FS_F = 0, 1


def pack_environment(dist, gyroscopic: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """``(env, steps, sensor, seed)`` of a :class:`~quadlab.Disturbances`; ``gyroscopic``
    switches the rotors' gyroscopic torque on.
    """
    env = np.zeros(N_ENV)
    env[E_TURB_STD] = dist.turbulence_std
    env[E_TURB_TAU] = dist.turbulence_tau
    env[E_PAY_T] = dist.payload_time
    env[E_PAY_DM] = dist.payload_mass
    env[E_DELAY] = dist.control_delay
    sensor = np.zeros((2, N_STATE))
    sensor[SN_STD] = dist.sensor_noise_std
    sensor[SN_BIAS] = dist.sensor_bias
    env[E_SENSOR] = 1.0 if np.any(sensor != 0) else 0.0
    env[E_WX], env[E_WY], env[E_WZ] = dist.wind_velocity
    env[E_CLIN] = dist.drag_linear
    env[E_CQUAD] = dist.drag_quadratic
    env[E_GUST_T0] = dist.gust_time
    env[E_GUST_T] = dist.gust_duration
    env[E_GUST_X], env[E_GUST_Y], env[E_GUST_Z] = dist.gust_velocity
    env[E_GYRO] = 1.0 if gyroscopic else 0.0
    if dist.force_steps:
        steps = np.zeros((len(dist.force_steps), 4))
        for j, row in enumerate(dist.force_steps):
            steps[j, FS_T] = row[0]
            steps[j, FS_F:FS_F + 3] = row[1:4]
    else:
        steps = np.array([[np.inf, 0.0, 0.0, 0.0]])
    return env, steps, sensor, int(dist.seed)


# ------------------------------------------------------------------ external effects
# held over a physics step: force (N, world), wind velocity (m/s, world), linear and quadratic
# drag coefficients, and sigma * Jr * (sum of signed rotor speeds) for the rotor gyroscopic
# torque
X_FX, X_FY, X_FZ, X_WX, X_WY, X_WZ, X_CLIN, X_CQUAD, X_GYRO = range(9)
N_EXT = 9

# ------------------------------------------------------------------ group rows (lanes.py)
# rows of a group array: the state (12, thesis order, Euler angles), the input applied (4),
# the vehicle parameters (N_PARAMS), the external effects (N_EXT), |cos theta| at the start
# of the last step, and the quaternion plant's state (13: position, velocity, unit quaternion
# [w, x, y, z] of R, body rates; used with model 2, where the Euler rows are derived from it
# after each step). Row r of lane ln is S[r * NL + ln].
R_X = 0
R_U = R_X + N_STATE
R_P = R_U + 4
R_F = R_P + N_PARAMS
R_CTH = R_F + N_EXT
R_Q = R_CTH + 1
#: the quaternion plant's state: position, velocity, quaternion [w, x, y, z], body rates
Q_POS, Q_VEL, Q_QUAT, Q_RATES = 0, 3, 6, 10
N_Q = 13
N_ROWS = R_Q + N_Q

# ------------------------------------------------------------------ streaming metrics
#: the six loops' (state column, reference column): x, y, z, roll, pitch, yaw
LOOP_COLS = ((ST_X, 0), (ST_Y, 1), (ST_Z, 2), (ST_PHI, 3), (ST_THETA, 4), (ST_PSI, 5))
N_LOOPS = 6
N_MS = 30
N_MET = 10
# summary row: status, t_end, saturation fraction, peak |U| (4), final x (12), metrics (6 x 10)
S_STATUS, S_TEND, S_SAT, S_PEAK, S_XF, S_MET = 0, 1, 2, 3, 7, 19
N_SUMMARY = S_MET + N_LOOPS * N_MET

# ------------------------------------------------------------------ the discrete PID
# a PID's packed parameters (quadlab.controllers.pid): gains, derivative filter (0: none),
# set-point weights, output limits, back-calculation gain, the integrator's and the filter's
# discretisation (0 forward, 1 backward Euler, 0.5 Tustin), anti-windup (0 none, 1 clamping,
# 2 back-calculation), sample time
(PID_KP, PID_KI, PID_KD, PID_N, PID_B, PID_C, PID_UMIN, PID_UMAX, PID_KB, PID_CI, PID_CD,
 PID_AW, PID_H) = range(13)
N_PID = 13
#: a PID's state: integrator, derivative filter, previous derivative input
PIDS_I, PIDS_D, PIDS_E = range(3)
N_PIDS = 3
_METHOD_C = {"forward-euler": 0.0, "backward-euler": 1.0, "tustin": 0.5}
_AW_CODE = {"none": 0.0, "clamping": 1.0, "back-calculation": 2.0}


def pack_pid(g) -> np.ndarray:
    """A :class:`~quadlab.controllers.pid.PIDGains` as the row the compiled step reads."""
    p = np.zeros(N_PID)
    p[PID_KP], p[PID_KI], p[PID_KD] = g.kp, g.ki, g.kd
    p[PID_N] = 0.0 if g.n is None else g.n  # 0 encodes "no filter"
    p[PID_B], p[PID_C] = g.b, g.c
    p[PID_UMIN], p[PID_UMAX] = g.u_min, g.u_max
    p[PID_KB] = g.back_gain()
    p[PID_CI] = _METHOD_C[g.integrator]
    p[PID_CD] = _METHOD_C[g.filter_method]
    p[PID_AW] = _AW_CODE[g.anti_windup]
    p[PID_H] = g.h
    return p


# ------------------------------------------------------------------ the engine's inputs
# The arrays of a run, grouped; every array has a member axis first (one row per member).
#: x0 (N_STATE), p (N_PARAMS), act (N_ACT), mixer and mixer_inv (4 x 4: U = M w^2), w0 (4:
#: the rotor speeds at the start)
Plant = namedtuple("Plant", "x0 p act mixer mixer_inv w0")
#: the step schedules (ref0 (6), ref_t and ref_v (6 x k), ref_n (6)) and a reference table
#: (n x N_REF, one per control instant, with its feed-forward; n = 0 for none; its member
#: axis may have one row for every member)
References = namedtuple("References", "ref0 ref_t ref_v ref_n table")
#: packed controller rows (N_CP), the command held before the first delayed one (4), and the
#: kernel registered outside the engine that the rows may need, or None (no member axis;
#: :func:`quadlab._engine.control.kernel_of`)
Control = namedtuple("Control", "params hover kernel")
#: env (N_ENV), force steps (k x 4), sensor (2 x N_STATE), seeds (int64)
Environment = namedtuple("Environment", "env steps sensor seeds")
#: streaming-metric start indices and final references (N_LOOPS each), records (n x
#: N_COLS), summaries (N_SUMMARY or 0 columns)
Outputs = namedtuple("Outputs", "k0m refm recs summary")


@lru_cache(maxsize=256)
def _mixer_rows(vehicle, frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The mixer, its inverse, the hover rotor speeds and the parameter row of a vehicle
    (memoised: a vehicle is a frozen dataclass, and a tuner flies one many times).
    """
    from ..mixer import mixing_matrix

    M = mixing_matrix(vehicle, frame)
    Minv = np.linalg.inv(M)
    w0 = np.sqrt(np.clip(Minv @ np.array([vehicle.m * vehicle.g, 0.0, 0.0, 0.0]), 0.0, None))
    for a in (M, Minv, w0):
        a.flags.writeable = False
    p = pack_vehicle(vehicle, frame)
    p.flags.writeable = False
    return M, Minv, w0, p


def pack_plant(vehicle, frame: str, config, x0) -> Plant:
    """The :class:`Plant` of one vehicle (no member axis): the hover rotor speeds as ``w0``."""
    M, Minv, w0, p = _mixer_rows(vehicle, frame)
    return Plant(np.asarray(x0, dtype=float), p.copy(), pack_actuators(vehicle, config),
                 M.copy(), Minv.copy(), w0.copy())


def pack_references(schedule, table=None) -> References:
    """A :class:`~quadlab.ReferenceSchedule` (and an optional reference table, n x
    N_REF) as :class:`References` (no member axis).
    """
    from ..frames import REFERENCE_NAMES

    kmax = max([len(s) for s in schedule.steps.values()] + [1])
    ref_t = np.zeros((6, kmax))
    ref_v = np.zeros((6, kmax))
    ref_n = np.zeros(6, dtype=np.int64)
    for name, pairs in schedule.steps.items():
        c = REFERENCE_NAMES.index(name)
        ref_n[c] = len(pairs)
        for j, (t, v) in enumerate(pairs):
            ref_t[c, j] = t
            ref_v[c, j] = v
    tab = np.zeros((0, N_REF)) if table is None else np.ascontiguousarray(table, dtype=float)
    return References(np.array(schedule.initial, dtype=float), ref_t, ref_v, ref_n, tab)


def reference_table(trajectory, n_ctrl: int, h_of) -> np.ndarray:
    """The reference table (n_ctrl x N_REF) of a trajectory: position, heading, feed-forward
    velocity and acceleration at the control instants ``h_of(i)``.
    """
    tab = np.zeros((n_ctrl, N_REF))
    for i in range(n_ctrl):
        p, v, a, psi = trajectory(h_of(i))
        tab[i, REF_POS:REF_POS + 3] = p
        tab[i, REF_ATT + 2] = psi
        tab[i, REF_VEL:REF_VEL + 3] = v
        tab[i, REF_ACC:REF_ACC + 3] = a
    return tab


# ------------------------------------------------------------------ reference vector
REF_POS = 0  # x, y, z (m)
REF_ATT = 3  # phi, theta, psi (rad)
REF_VEL = 6  # feed-forward velocity (m/s, world)
REF_ACC = 9  # feed-forward acceleration (m/s^2, world)
N_REF = 12

# ------------------------------------------------------------------ controller kinds
K_CASCADE, K_LQR, K_LQG, K_FL, K_BACKSTEPPING, K_SMC, K_SE3 = range(7)
#: the PID cascade complemented by a neural network (ctrl_nn.py)
K_PIDNN = 7
K_PX4 = 8

# ------------------------------------------------------------------ controller parameters
#: every controller's packed parameters start with its kind
CP_KIND = 0
#: length of a packed controller parameter row (the largest controller's need, rounded up)
N_CP = 512
#: length of a controller state row
N_Z = 64

# ---- section: cascade (owned by the engine) ----
#: the cascade's loops, in the order of its packed rows (``quadlab.controllers.cascade.LOOPS``)
CAS_LOOPS = ("x", "y", "z", "roll", "pitch", "yaw")
# the built-in PID cascade (quadlab.controllers.cascade): tilt compensation (1/0), the
# position loop's tilt limit (rad), the controller's model m and g, the frame's sigma, the
# six loops' active flags (x, y, z, roll, pitch, yaw), then their PID rows (6 x N_PID),
# then the feed-forward switch (1/0: ref[REF_VEL:], ref[REF_ACC:] used or ignored), then
# the bumpless start (1/0: the first sample starts every PID at its equilibrium at the
# measurement, or from zero)
CAS_TILT_COMP, CAS_TILT_MAX, CAS_M, CAS_G, CAS_SIGMA = 1, 2, 3, 4, 5
CAS_ACTIVE = 6
CAS_PID = CAS_ACTIVE + N_LOOPS
CAS_FF = CAS_PID + N_LOOPS * N_PID
CAS_BUMPLESS = CAS_FF + 1
#: the cascade's state: the six PIDs' states (6 x N_PIDS), then 1.0 once the first sample
#: has started them (0.0 at rest: the bumpless start is still to come)
CASZ_PID = 0
CASZ_STARTED = CASZ_PID + N_LOOPS * N_PIDS


def pack_cascade(gains, m: float, g: float, frame: str = "ENU") -> np.ndarray:
    """:class:`~quadlab.controllers.cascade.CascadeGains` as a controller row; ``m`` and ``g``
    are the controller's model of the vehicle (hover feed-forward ``m g``, the position
    loop's ``g``), which may differ from the plant's.
    """
    from ..frames import frame_signs

    P = np.zeros(N_CP)
    P[CP_KIND] = K_CASCADE
    P[CAS_TILT_COMP] = 1.0 if gains.tilt_compensation else 0.0
    P[CAS_TILT_MAX] = gains.tilt_max
    P[CAS_M], P[CAS_G] = m, g
    P[CAS_SIGMA], _ = frame_signs(frame)
    for c, name in enumerate(CAS_LOOPS):
        P[CAS_ACTIVE + c] = 1.0 if name in gains.loops else 0.0
        P[CAS_PID + c * N_PID:CAS_PID + (c + 1) * N_PID] = pack_pid(gains.loop(name))
    P[CAS_FF] = 1.0 if gains.feedforward else 0.0
    P[CAS_BUMPLESS] = 1.0 if gains.bumpless else 0.0
    return P
# ---- end section: cascade ----

# ---- section: lqr, lqg (ctrl_linear.py) ----
# LQR/LQI (quadlab.controllers.lqr.LQRController). Parameters:
LQR_H = 1  # the controller's sample time h (s), the step of its integrators
LQR_INTEGRAL = 2  # 1.0: LQI (integrators on z and psi); 0.0: plain LQR
LQR_U0 = 3  # hover command u0 = [m g, 0, 0, 0] (N, N, N, N m), 4 entries
LQR_NK = 14  # columns of the packed gain (12 state errors, xi_z, xi_psi)
LQR_K = 7  # gain K, 4 x LQR_NK row-major; columns 12, 13 are zero without the integrators
LQR_FF = LQR_K + 4 * LQR_NK  # 1.0: feed-forward of ref[REF_VEL:], ref[REF_ACC:] used; 0.0: not
LQR_SIGMA = LQR_FF + 1  # thrust direction along body z: +1 ENU, -1 NED
LQR_G = LQR_FF + 2  # the design's g (m/s^2): the attitude references of a_ref
LQR_M = LQR_FF + 3  # the design's m (kg): the thrust feed-forward m a_ref
N_LQR_P = LQR_FF + 4  # entries used
# LQR state:
LQR_Z_XI = 0  # integrators xi_z (m s), xi_psi (rad s), 2 entries
N_LQR_Z = 2
# LQG (quadlab.controllers.lqg.LQGController): its row starts with the LQR row of its
# controller.lqr (the LQR_* offsets above), then the steady-state Kalman predictor:
LQG_NX = 12  # estimated states (thesis order)
LQG_NY = 9  # measurements
LQG_AD = N_LQR_P  # Ad (12 x 12, row-major), the ZOH hover model at heading 0
LQG_BD = LQG_AD + LQG_NX * LQG_NX  # Bd (12 x 4, row-major)
LQG_L = LQG_BD + LQG_NX * 4  # predictor gain L (12 x 9, row-major), at heading 0
LQG_MEAS = LQG_L + LQG_NX * LQG_NY  # the state index of each measurement (9, as floats)
#: 1.0: the predictor's command is the one the controller's model of the rotors can give
#: (squared speeds clipped to LQG_W2MIN..LQG_W2MAX through the mixer LQG_MIX and its
#: inverse LQG_MIXINV, 4 x 4 row-major, U = M w^2); 0.0: the command as computed
LQG_SAT = LQG_MEAS + LQG_NY
LQG_W2MIN = LQG_SAT + 1
LQG_W2MAX = LQG_SAT + 2
LQG_MIX = LQG_SAT + 3
LQG_MIXINV = LQG_MIX + 16
N_LQG_P = LQG_MIXINV + 16  # entries used
# LQG state: the LQR state (LQR_Z_XI) of its LQR, then
LQG_Z_STARTED = N_LQR_Z  # 0.0 until the first measurement has initialised x_hat, then 1.0
LQG_Z_XHAT = LQG_Z_STARTED + 1  # the estimate x_hat (12) for the coming sample
LQG_Z_NEXT = LQG_Z_XHAT + LQG_NX  # scratch (12): the next x_hat while it is computed
LQG_Z_U = LQG_Z_NEXT + LQG_NX  # scratch (4): the predictor's command
N_LQG_Z = LQG_Z_U + 4  # entries used


def _pack_lqr_into(P: np.ndarray, controller) -> None:
    """Write the LQR row of an :class:`~quadlab.controllers.lqr.LQRController` into ``P``."""
    design = controller.design
    K = np.asarray(design.K, dtype=float)
    n = 14 if design.integral else 12
    if K.shape != (4, n):
        raise ValueError(f"LQR gain K must be 4 x {n}, got {K.shape}")
    u0 = np.asarray(controller.u0, dtype=float)
    if u0.shape != (4,):
        raise ValueError(f"LQR u0 must have 4 entries, got {u0.shape}")
    P[LQR_H] = float(controller.h)
    P[LQR_INTEGRAL] = 1.0 if design.integral else 0.0
    P[LQR_U0:LQR_U0 + 4] = u0
    Kp = np.zeros((4, LQR_NK))
    Kp[:, :n] = K
    P[LQR_K:LQR_K + 4 * LQR_NK] = Kp.ravel()
    P[LQR_FF] = 1.0 if getattr(controller, "feedforward", True) else 0.0
    P[LQR_SIGMA] = controller.sigma
    P[LQR_G] = controller.vehicle.g
    P[LQR_M] = controller.vehicle.m


def pack_lqr(controller) -> np.ndarray:
    """The packed parameter row (``N_CP``) of an LQR/LQI controller (kind ``K_LQR``)."""
    P = np.zeros(N_CP)
    P[CP_KIND] = K_LQR
    _pack_lqr_into(P, controller)
    return P


def pack_lqg(controller) -> np.ndarray:
    """The packed parameter row (``N_CP``) of an LQG controller (kind ``K_LQG``).

    The measured state indices are read from the rows of its selection matrix ``Cm``.
    """
    P = np.zeros(N_CP)
    P[CP_KIND] = K_LQG
    _pack_lqr_into(P, controller.lqr)
    P[LQR_U0:LQR_U0 + 4] = np.asarray(controller.u0, dtype=float)
    shapes = {"Ad": (LQG_NX, LQG_NX), "Bd": (LQG_NX, 4), "L": (LQG_NX, LQG_NY),
              "Cm": (LQG_NY, LQG_NX)}
    mats = {}
    for name, shape in shapes.items():
        mats[name] = np.asarray(getattr(controller, name), dtype=float)
        if mats[name].shape != shape:
            raise ValueError(f"LQG {name} must be {shape[0]} x {shape[1]}, "
                             f"got {mats[name].shape}")
    Cm = mats["Cm"]
    meas = np.argmax(Cm, axis=1)
    select = np.zeros_like(Cm)
    select[np.arange(LQG_NY), meas] = 1.0
    if not np.array_equal(Cm, select):
        raise ValueError("LQG Cm must select one state per measurement (rows of 0 and one 1)")
    P[LQG_AD:LQG_AD + LQG_NX * LQG_NX] = mats["Ad"].ravel()
    P[LQG_BD:LQG_BD + LQG_NX * 4] = mats["Bd"].ravel()
    P[LQG_L:LQG_L + LQG_NX * LQG_NY] = mats["L"].ravel()
    P[LQG_MEAS:LQG_MEAS + LQG_NY] = meas
    if controller.rotor_limits:
        M, Minv, _, _ = _mixer_rows(controller.lqr.vehicle, controller.frame)
        v = controller.lqr.vehicle
        P[LQG_SAT] = 1.0
        P[LQG_W2MIN] = v.w_min**2
        P[LQG_W2MAX] = v.w_max**2 if math.isfinite(v.w_max) else np.inf
        P[LQG_MIX:LQG_MIX + 16] = M.ravel()
        P[LQG_MIXINV:LQG_MIXINV + 16] = Minv.ravel()
    return P
# ---- end section: lqr, lqg ----

# ---- section: fl, backstepping, smc (ctrl_nonlinear.py) ----
# The three model-based controllers of quadlab.controllers.nonlinear share one row layout:
# the controller's model of the vehicle, the outer position loop, then the per-axis gains
# of the law ([roll, pitch, yaw, z], 4 entries each). They keep no state (Z unused).
NL_MASS = 1  # m (kg), the controller's model
NL_G = 2  # g (m/s^2)
NL_ARM = 3  # l (m)
NL_INERTIA = 4  # Ixx, Iyy, Izz (kg m^2), 3 entries
NL_SIGMA = 7  # thrust direction along body z: +1 ENU, -1 NED
NL_POSITION = 8  # 1.0: x/y errors give the roll/pitch set-points; 0.0: ref[REF_ATT] used
NL_KP_POS = 9  # position loop k_p (1/s^2)
NL_KD_POS = 10  # position loop k_d (1/s)
NL_TILT_MAX = 11  # roll/pitch set-point limit (rad)
NL_GAINS = 12  # start of the law's gains, 4 blocks of 4 entries
NL_FL_KP = NL_GAINS  # feedback linearisation k_p = w^2 (1/s^2)
NL_FL_KD = NL_GAINS + 4  # feedback linearisation k_d = 2 zeta w (1/s)
NL_BS_C1 = NL_GAINS  # backstepping c1 (1/s)
NL_BS_C2 = NL_GAINS + 4  # backstepping c2 (1/s)
NL_SMC_LAM = NL_GAINS  # sliding surface slope lam (1/s)
NL_SMC_K = NL_GAINS + 4  # switching gain k (units/s^2)
NL_SMC_ETA = NL_GAINS + 8  # proportional reaching gain eta (1/s)
NL_SMC_PHI = NL_GAINS + 12  # boundary-layer width phi (units/s)
NL_FF = NL_GAINS + 16  # 1.0: feed-forward of ref[REF_VEL:], ref[REF_ACC:] used; 0.0: not
NL_N = NL_FF + 1  # entries used


def _pack_model_based(controller, kind):
    """The shared part of a model-based controller's row (``_ModelBased`` attributes)."""
    v = controller.vehicle
    P = np.zeros(N_CP)
    P[CP_KIND] = kind
    P[NL_MASS] = v.m
    P[NL_G] = v.g
    P[NL_ARM] = v.l
    P[NL_INERTIA:NL_INERTIA + 3] = (v.Ixx, v.Iyy, v.Izz)
    P[NL_SIGMA] = controller.sigma
    P[NL_POSITION] = 1.0 if controller.position else 0.0
    P[NL_KP_POS] = controller.kp_pos
    P[NL_KD_POS] = controller.kd_pos
    P[NL_TILT_MAX] = controller.tilt_max
    P[NL_FF] = 1.0 if getattr(controller, "feedforward", True) else 0.0
    return P


def _gains4(controller, name):
    a = np.asarray(getattr(controller, name), dtype=np.float64)
    if a.shape != (4,):
        raise ValueError(f"{type(controller).__name__}.{name} must have 4 entries, "
                         f"got shape {a.shape}")
    return a


def pack_fl(controller):
    """Row of a :class:`quadlab.controllers.FeedbackLinearization` (``K_FL``)."""
    P = _pack_model_based(controller, K_FL)
    P[NL_FL_KP:NL_FL_KP + 4] = _gains4(controller, "kp")
    P[NL_FL_KD:NL_FL_KD + 4] = _gains4(controller, "kd")
    return P


def pack_backstepping(controller):
    """Row of a :class:`quadlab.controllers.Backstepping` (``K_BACKSTEPPING``)."""
    P = _pack_model_based(controller, K_BACKSTEPPING)
    P[NL_BS_C1:NL_BS_C1 + 4] = _gains4(controller, "c1")
    P[NL_BS_C2:NL_BS_C2 + 4] = _gains4(controller, "c2")
    return P


def pack_smc(controller):
    """Row of a :class:`quadlab.controllers.SlidingMode` (``K_SMC``)."""
    P = _pack_model_based(controller, K_SMC)
    P[NL_SMC_LAM:NL_SMC_LAM + 4] = _gains4(controller, "lam")
    P[NL_SMC_K:NL_SMC_K + 4] = _gains4(controller, "k")
    P[NL_SMC_ETA:NL_SMC_ETA + 4] = _gains4(controller, "eta")
    P[NL_SMC_PHI:NL_SMC_PHI + 4] = _gains4(controller, "phi")
    return P
# ---- end section: fl, backstepping, smc ----

# ---- section: se3 (ctrl_se3.py) ----
SE3_M = 1  # mass m (kg)
SE3_G = 2  # gravitational acceleration g (m/s^2)
SE3_SIGMA = 3  # thrust sign along body z: +1 ENU/FLU, -1 NED/FRD
SE3_L = 4  # arm length l (m)
SE3_J = 5  # Ixx, Iyy, Izz (3, kg m^2)
SE3_KX = 8  # position gain k_x (N/m)
SE3_KV = 9  # velocity gain k_v (N s/m)
SE3_KR = 10  # attitude gains k_R per body axis (3, N m/rad)
SE3_KW = 13  # body-rate gains k_W per body axis (3, N m s/rad)
SE3_FF = 16  # 1.0: feed-forward of ref[REF_VEL:], ref[REF_ACC:] used; 0.0: not
N_SE3 = 17  # entries used


def pack_se3(controller) -> np.ndarray:
    """The parameter row of a :class:`~quadlab.controllers.GeometricController`.

    Reads the controller's vehicle (``m``, ``g``, ``l``), ``sigma``, ``J`` and its gains
    ``kx``, ``kv``, ``kR``, ``kW``. The trajectory, if any, is not packed: the engine
    passes its position, velocity, acceleration and heading in the reference vector.
    """
    veh = controller.vehicle
    P = np.zeros(N_CP)
    P[CP_KIND] = K_SE3
    P[SE3_M] = veh.m
    P[SE3_G] = veh.g
    P[SE3_SIGMA] = controller.sigma
    P[SE3_L] = veh.l
    P[SE3_J:SE3_J + 3] = np.asarray(controller.J, dtype=float).reshape(3)
    P[SE3_KX] = controller.kx
    P[SE3_KV] = controller.kv
    P[SE3_KR:SE3_KR + 3] = np.broadcast_to(np.asarray(controller.kR, dtype=float), (3,))
    P[SE3_KW:SE3_KW + 3] = np.broadcast_to(np.asarray(controller.kW, dtype=float), (3,))
    P[SE3_FF] = 1.0 if getattr(controller, "feedforward", True) else 0.0
    return P


# ---- end section: se3 ----

# ---- section: pid-nn (ctrl_nn.py) ----
# The PID cascade complemented by a neural network (quadlab.controllers.pidnn): its row is
# the cascade's row (the CAS_* offsets above, read by the same PID kernels) followed by two
# small MLPs, one shared by the x and y axes and one for z (world frame, z positive up),
# each mapping NN_IN inputs f through NN_HIDDEN tanh units to one tanh output,
# tanh(sum_k w2_k (tanh(W1_k f + b1_k) - tanh(b1_k))) (zero at f = 0), which is scaled and
# added to that axis's position-loop output (a_x, a_y in m/s^2; u_z in N).
NN_IN = 3  # inputs per axis: position error (m), velocity error (m/s), error integral (m s)
NN_HMAX = 32  # largest hidden layer the row has room for
NN_HIDDEN = CAS_BUMPLESS + 1  # the hidden units H of both networks (as a float, <= NN_HMAX)
NN_SCALE = NN_HIDDEN + 1  # input scales (NN_IN): 1/m, s/m, 1/(m s)
NN_ACC_MAX = NN_SCALE + NN_IN  # bound of the x and y outputs (m/s^2)
NN_THRUST_MAX = NN_ACC_MAX + 1  # bound of the z output as an acceleration (m/s^2; times m)
NN_INT_MAX = NN_THRUST_MAX + 1  # the error integrals are clipped to +-this (m s)
#: one network's block: W1 (NN_HMAX x NN_IN, row-major, rows beyond H zero), b1 (NN_HMAX),
#: w2 (NN_HMAX)
NNW_W1 = 0
NNW_B1 = NNW_W1 + NN_HMAX * NN_IN
NNW_W2 = NNW_B1 + NN_HMAX
NN_NET = NNW_W2 + NN_HMAX  # length of one network's block
NN_NET_XY = NN_INT_MAX + 1  # the horizontal network (x and y alike)
NN_NET_Z = NN_NET_XY + NN_NET  # the vertical network
N_NN_P = NN_NET_Z + NN_NET  # entries used
#: the state: the cascade's six PID states (CASZ_PID) and its start flag (CASZ_STARTED),
#: then the integrals of the position errors x, y, z (3, m s; z positive up)
NNZ_INT = CASZ_STARTED + 1
N_NN_Z = NNZ_INT + 3  # entries used


def _pack_net(P: np.ndarray, start: int, net, name: str) -> None:
    """Write one network (``w1`` (H, NN_IN), ``b1`` (H,), ``w2`` (H,)) at ``start``."""
    w1 = np.asarray(net.w1, dtype=float)
    hidden = w1.shape[0]
    if w1.shape != (hidden, NN_IN) or not 1 <= hidden <= NN_HMAX:
        raise ValueError(f"the {name} network's w1 must be H x {NN_IN} with 1 <= H <= "
                         f"{NN_HMAX}, got shape {w1.shape}")
    P[start + NNW_W1:start + NNW_W1 + hidden * NN_IN] = w1.ravel()
    P[start + NNW_B1:start + NNW_B1 + hidden] = net.b1
    P[start + NNW_W2:start + NNW_W2 + hidden] = net.w2


def pack_pidnn(params, m: float, g: float, frame: str = "ENU") -> np.ndarray:
    """The row (kind ``K_PIDNN``) of :class:`~quadlab.controllers.pidnn.PIDNNParams`: the
    cascade row of ``params.base`` (``m``, ``g`` the controller's model, as
    :func:`pack_cascade`), then the two networks and their scales.
    """
    P = pack_cascade(params.base, m, g, frame)
    P[CP_KIND] = K_PIDNN
    hidden = params.xy.hidden
    if params.z.hidden != hidden:
        raise ValueError(f"both networks need the same hidden size, got {hidden} (xy) and "
                         f"{params.z.hidden} (z)")
    P[NN_HIDDEN] = hidden
    P[NN_SCALE:NN_SCALE + NN_IN] = params.input_scale
    P[NN_ACC_MAX] = params.accel_max
    P[NN_THRUST_MAX] = params.thrust_accel_max
    P[NN_INT_MAX] = params.integral_max
    _pack_net(P, NN_NET_XY, params.xy, "xy")
    _pack_net(P, NN_NET_Z, params.z, "z")
    assert N_NN_P <= N_CP
    return P
# ---- end section: pid-nn ----


# ------------------------------------------------------------------ sensors and estimators
#: the members' packed sensor and estimator parameters (N x ``sensors.N_EP``), their traces
#: (N x n_ctrl x ``estimator.N_TR``, or N x 0 x N_TR: none) and statistics (N x
#: ``estimator.N_ES``); :mod:`quadlab._engine.sensors`, :mod:`quadlab._engine.estimator`
Estimation = namedtuple("Estimation", "ep trace summary")
