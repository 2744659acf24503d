"""PX4's multicopter cascade as a quadlab controller (``[controller] type = "px4"``): its
law is the engine's kernel :func:`quadlab._engine.ctrl_px4.px4_kernel` (written from PX4's
equations, docs/px4.md), its gains PX4's parameters by name (:data:`PX4_PARAMS`: PX4's
defaults and ranges), read and written as QGroundControl ``.params`` files by
:mod:`quadlab.config.px4params`.

The cascade: position P -> velocity PID with acceleration output and the hover thrust ->
thrust vector and attitude set-point (tilt limited) -> quaternion attitude P with the yaw
weight -> rate set-point (rate limits) -> rate PID (K gain, feed-forward, derivative on the
measured rate, integrator limits) -> normalised torques and thrust -> the control allocation
of the vehicle's rotors (the normalised pseudo-inverse of their effectiveness,
:func:`allocation_matrix`) -> motor outputs 0..1 through PX4's thrust model
(``THR_MDL_FAC``) -> rotor speeds ``w = sqrt(T / b)`` with ``T_max = b w_max^2``.

The rate loop runs at the control rate: set ``[simulation] control_hz`` to the IMU rate
(250-1000 Hz); the attitude loop at ``attitude_hz`` and the position loop at
``position_hz`` (decimated in the kernel; at most the control rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._engine import ctrl_px4 as k
from .._engine.control import register
from .._engine.layout import CP_KIND, K_PX4, N_CP
from ..errors import InputError
from ..frames import check_frame, frame_signs
from ..mixer import SPIN, mixing_matrix, rotor_positions
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .compiled import CompiledController

__all__ = ["PX4Controller", "PX4Param", "PX4_PARAMS", "PX4_GEOMETRY", "PX4Params", "ParamsError",
           "allocation_matrix", "allocator_geometry", "effectiveness_matrix", "hover_thrust"]

MODES = ("position", "attitude", "rates")


class ParamsError(InputError):
    """A ``.params`` file that cannot be read, or a value outside PX4's range."""


@dataclass(frozen=True)
class PX4Param:
    """One PX4 parameter: its name, PX4's default, its range (``None``: unbounded, as PX4
    declares it) and its unit.
    """

    name: str
    default: float
    min: float | None
    max: float | None
    unit: str = ""
    integer: bool = False  # an int32 parameter (an enum)

    def check(self, value: float, where: str = "") -> float:
        """``value`` as a float, or ParamsError when it is not finite or out of range (or
        not a whole number for an integer parameter).
        """
        lo = -math.inf if self.min is None else self.min
        hi = math.inf if self.max is None else self.max
        at = f"{where}: " if where else ""
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ParamsError(f"{at}parameter {self.name} = {value!r} is outside PX4's range "
                              f"[{self.min if self.min is not None else '-inf'}, "
                              f"{self.max if self.max is not None else 'inf'}]")
        if self.integer and value != round(value):
            raise ParamsError(f"{at}parameter {self.name} = {value!r} must be a whole number "
                              f"(PX4's enum {self.min:g}..{self.max:g})")
        return float(value)


_P = PX4Param
#: PX4's parameters of the cascade quadlab flies (mc_pos_control, mc_att_control,
#: mc_rate_control, the motors' thrust model, the gyro derivative filter).
PX4_PARAMS: dict[str, PX4Param] = {p.name: p for p in (
    _P("MPC_XY_P", 0.95, 0.0, 2.0, "1/s"),
    _P("MPC_Z_P", 1.0, 0.1, 1.5, "1/s"),
    _P("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "1/s"),
    _P("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2"),
    _P("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, ""),
    _P("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "1/s"),
    _P("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "1/s^2"),
    _P("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, ""),
    _P("MPC_THR_HOVER", 0.5, 0.1, 0.8, "norm"),
    _P("MPC_THR_MIN", 0.12, 0.05, 0.5, "norm"),
    _P("MPC_THR_MAX", 1.0, 0.0, 1.0, "norm"),
    _P("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg"),
    _P("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s"),
    _P("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s"),
    _P("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s"),
    _P("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s"),
    _P("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s"),
    _P("MC_YAW_P", 2.8, 0.0, 5.0, "1/s"),
    _P("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, ""),
    _P("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s"),
    _P("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s"),
    _P("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s"),
    _P("MC_ROLLRATE_P", 0.15, 0.01, 0.5),
    _P("MC_ROLLRATE_I", 0.2, 0.0, None),
    _P("MC_ROLLRATE_D", 0.003, 0.0, 0.01),
    _P("MC_ROLLRATE_FF", 0.0, 0.0, None),
    _P("MC_ROLLRATE_K", 1.0, 0.01, 5.0),
    _P("MC_RR_INT_LIM", 0.3, 0.0, None),
    _P("MC_PITCHRATE_P", 0.15, 0.01, 0.6),
    _P("MC_PITCHRATE_I", 0.2, 0.0, None),
    _P("MC_PITCHRATE_D", 0.003, 0.0, None),
    _P("MC_PITCHRATE_FF", 0.0, 0.0, None),
    _P("MC_PITCHRATE_K", 1.0, 0.01, 5.0),
    _P("MC_PR_INT_LIM", 0.3, 0.0, None),
    _P("MC_YAWRATE_P", 0.2, 0.0, 0.6),
    _P("MC_YAWRATE_I", 0.1, 0.0, None),
    _P("MC_YAWRATE_D", 0.0, 0.0, None),
    _P("MC_YAWRATE_FF", 0.0, 0.0, None),
    _P("MC_YAWRATE_K", 1.0, 0.01, 5.0),
    _P("MC_YR_INT_LIM", 0.3, 0.0, None),
    _P("MC_YAW_TQ_CUTOFF", 2.0, 0.0, 10.0, "Hz"),
    _P("IMU_DGYRO_CUTOFF", 30.0, 0.0, 1000.0, "Hz"),
    _P("THR_MDL_FAC", 0.0, 0.0, 1.0, ""),
)}


#: The most rotors PX4's control allocator takes (its ``max_num_mc_motors``).
PX4_MAX_ROTORS = 12

#: PX4's control-allocation geometry (module control_allocator) of up to
#: :data:`PX4_MAX_ROTORS` rotors (a dump of any multirotor reads), with PX4's ranges: what
#: :func:`allocator_geometry` writes and the ``.params`` reader checks.
PX4_GEOMETRY: dict[str, PX4Param] = {p.name: p for p in (
    _P("CA_AIRFRAME", 0, 0, 9, "", integer=True),  # 0: multirotor
    _P("CA_ROTOR_COUNT", 0, 0, PX4_MAX_ROTORS, "", integer=True),
    *(_P(f"CA_ROTOR{i}_{axis}", 0.0, -100.0, 100.0, "m") for i in range(PX4_MAX_ROTORS)
      for axis in ("PX", "PY", "PZ")),
    *(_P(f"CA_ROTOR{i}_KM", 0.05, -1.0, 1.0, "m") for i in range(PX4_MAX_ROTORS)),
    *(_P(f"CA_ROTOR{i}_CT", 6.5, 0.0, 100.0, "N") for i in range(PX4_MAX_ROTORS)),
)}


def allocator_geometry(vehicle: Vehicle, airframe: str | None = None,
                       ct: float | None = None, ct_what: str = "N at output 1"
                       ) -> list[tuple[str, float | int, str]]:
    """PX4's control-allocation geometry of ``vehicle`` as (name, value, what), in PX4's
    rotor order of ``airframe`` (default: ``px4-quad-x`` for an x layout, ``px4-quad-plus``
    for +; :func:`quadlab.mixer.px4_airframe_motors`; rotor ``n`` is PX4's output
    ``n + 1``): ``CA_AIRFRAME`` 0 (multirotor), ``CA_ROTOR_COUNT``, and per rotor its position
    in FRD (``CA_ROTORn_PX``, ``_PY``, ``_PZ``, m, from the arm length and the layout), its
    moment coefficient ``CA_ROTORn_KM = +-d / b`` (positive counter-clockwise) and its thrust
    coefficient ``CA_ROTORn_CT`` (``ct``, N; default ``b w_max^2``, the thrust of output 1
    in the cascade's motor model).

    Raises
    ------
    ArgumentError
        An airframe the vehicle's layout cannot fly, or a vehicle without a finite w_max
        (without ``ct``).
    """
    from ..errors import ArgumentError
    from ..mixer import px4_airframe_motors

    airframe = airframe or ("px4-quad-x" if vehicle.layout == "x" else "px4-quad-plus")
    motors = px4_airframe_motors(vehicle, airframe)
    if ct is None:
        if not math.isfinite(vehicle.w_max):
            raise ArgumentError(f"vehicle '{vehicle.name}': PX4's thrust model needs a finite "
                                "w_max", "w_max")
        ct = vehicle.b * vehicle.w_max**2
    pos = rotor_positions(vehicle)
    rows: list[tuple[str, float | int, str]] = [
        ("CA_AIRFRAME", 0, "multirotor"), ("CA_ROTOR_COUNT", 4, "rotors")]
    for n, j in enumerate(motors):
        rows += [
            (f"CA_ROTOR{n}_PX", round(float(pos[j, 0]), 6) + 0.0,
             f"m forward (quadlab motor {j + 1})"),
            (f"CA_ROTOR{n}_PY", round(float(-pos[j, 1]), 6) + 0.0, "m right"),
            (f"CA_ROTOR{n}_PZ", 0.0, "m down"),
            (f"CA_ROTOR{n}_KM", round(SPIN[j] * vehicle.d / vehicle.b, 6),
             "d / b, m (+ counter-clockwise)"),
            (f"CA_ROTOR{n}_CT", round(float(ct), 6), ct_what),
        ]
    return rows


@dataclass(frozen=True)
class PX4Params:
    """A set of PX4 parameter values (every one of :data:`PX4_PARAMS`, checked against its
    range): PX4's defaults with ``overrides`` over them.
    """

    values: tuple[tuple[str, float], ...]

    @classmethod
    def of(cls, overrides: dict[str, float] | None = None, where: str = "") -> PX4Params:
        """PX4's defaults with ``overrides`` (checked: known names, values in range)."""
        vals = {name: p.default for name, p in PX4_PARAMS.items()}
        for name, value in (overrides or {}).items():
            if name not in PX4_PARAMS:
                at = f"{where}: " if where else ""
                raise ParamsError(f"{at}unknown PX4 parameter {name!r}; known: "
                                  f"{', '.join(PX4_PARAMS)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamsError(f"{where + ': ' if where else ''}parameter {name} must be a "
                                  f"number, got {value!r}")
            vals[name] = PX4_PARAMS[name].check(float(value), where)
        return cls(tuple(vals.items()))

    def __getitem__(self, name: str) -> float:
        return dict(self.values)[name]

    def as_dict(self) -> dict[str, float]:
        """Name -> value."""
        return dict(self.values)

    def replace(self, **changes: float) -> PX4Params:
        """A copy with ``changes`` (checked)."""
        return PX4Params.of({**self.as_dict(), **changes})


def effectiveness_matrix(vehicle: Vehicle) -> NDArray[np.float64]:
    """PX4's effectiveness matrix (6 x 4: roll, pitch, yaw torque, thrust x, y, z; FRD) of
    the vehicle's rotors, quadlab's numbering: rotor ``i`` at ``r_i`` (FRD), axis
    ``a = (0, 0, -1)``, ``CT = T_max`` (N at output 1), ``KM = SPIN_i d / b`` (positive
    counter-clockwise): moment ``CT (r_i x a) - CT KM a``, thrust ``CT a``.
    """
    pos = rotor_positions(vehicle)
    ct = 1.0 if not math.isfinite(vehicle.w_max) else vehicle.b * vehicle.w_max**2
    E = np.zeros((6, 4))
    a = np.array([0.0, 0.0, -1.0])
    for i in range(4):
        r = np.array([pos[i, 0], -pos[i, 1], 0.0])  # FLU -> FRD
        km = SPIN[i] * vehicle.d / vehicle.b
        E[0:3, i] = ct * np.cross(r, a) - ct * km * a
        E[3:6, i] = ct * a
    return E


def allocation_matrix(vehicle: Vehicle) -> NDArray[np.float64]:
    """PX4's normalised control allocation (4 x 6) of the vehicle: the pseudo-inverse of
    :func:`effectiveness_matrix`, roll and pitch columns divided by the larger of
    ``sqrt(|c|^2 / (n_c / 2))`` of the two (``n_c`` the column's entries above 1e-3: PX4's
    ``ControlAllocationPseudoInverse::updateControlAllocationMatrixScale``; quad-x and quad-+
    both +-0.7071), yaw by its largest entry, thrust by the mean norm of the actuators'
    thrust rows; entries below 1e-3 zeroed.
    """
    return _normalised_allocation(vehicle)[0]


def _normalised_allocation(vehicle: Vehicle) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`allocation_matrix` and its scale per axis (PX4's
    ``_control_allocation_scale``: the normalised mix is the pseudo-inverse's columns divided
    by it).
    """
    mix = np.asarray(np.linalg.pinv(effectiveness_matrix(vehicle)), dtype=np.float64)

    def rp_scale(col: NDArray[np.float64]) -> float:
        used = int(np.count_nonzero(np.abs(col) > 1e-3))
        return math.sqrt(float(col @ col) / (used / 2)) if used else 1.0

    rp = max(rp_scale(mix[:, 0]), rp_scale(mix[:, 1]))
    yaw = float(mix[:, 2].max())
    norms = np.linalg.norm(mix[:, 3:6], axis=1)
    thrust = float(norms[norms > 1e-12].mean()) if np.any(norms > 1e-12) else 1.0
    scale = np.array([rp, rp, yaw, thrust, thrust, thrust])
    scale = np.where(scale > 1e-12, scale, 1.0)
    mix = mix / scale
    mix[np.abs(mix) < 1e-3] = 0.0
    return mix, scale


def hover_thrust(vehicle: Vehicle) -> float:
    """The vehicle's normalised hover thrust ``m g / (4 b w_max^2)`` (what PX4's hover
    thrust estimator converges to).
    """
    return vehicle.m * vehicle.g / (4 * vehicle.b * vehicle.w_max**2)


class PX4Controller(CompiledController):
    """PX4's cascade as a :class:`~quadlab.controllers.base.Controller`; its law is the
    engine's kernel :func:`quadlab._engine.ctrl_px4.px4_kernel`.

    Parameters
    ----------
    vehicle : Vehicle
        Needs a finite ``w_max`` (the motors' output 1).
    frame : {"ENU", "NED"}
    params : dict or PX4Params, optional
        PX4 parameters by name over PX4's defaults (checked against PX4's ranges); without
        ``MPC_THR_HOVER`` it is the vehicle's hover thrust (:func:`hover_thrust`).
    mode : {"position", "attitude", "rates"}
        What the reference commands: position and heading (default); roll, pitch, yaw
        (the attitude set-point, hover thrust); body rates in the reference's roll, pitch,
        yaw entries (rad/s, the scenario's body frame; hover thrust).
    position_hz, attitude_hz : float
        The outer loops' rates (at most the control rate: a period shorter than the control
        period runs at every instant).
    h : float
        The rate-loop period of a ``step`` called from Python (the simulator gives its own).
    motor_fac : float, optional
        The vehicle's motors' factor of PX4's thrust model (default: ``THR_MDL_FAC``, the
        motors as PX4 models them).
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *,
                 params: PX4Params | dict[str, float] | None = None, mode: str = "position",
                 position_hz: float = 50.0, attitude_hz: float = 250.0, h: float = 0.004,
                 motor_fac: float | None = None, trajectory: TrajectoryFunction | None = None,
                 feedforward: bool = True) -> None:
        super().__init__()
        if mode not in MODES:
            raise InputError(f"PX4Controller: mode must be one of {', '.join(MODES)}, got "
                             f"{mode!r}")
        if not (math.isfinite(vehicle.w_max) and vehicle.w_max > 0):
            raise InputError("PX4Controller: the vehicle's w_max must be finite (the motors' "
                             f"output 1), got {vehicle.w_max!r}")
        for name, v in (("position_hz", position_hz), ("attitude_hz", attitude_hz), ("h", h)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"PX4Controller: {name} must be > 0, got {v!r}")
        if isinstance(params, PX4Params):
            self.params = params
        else:
            over = dict(params or {})
            if "MPC_THR_HOVER" not in over:
                lo, hi = PX4_PARAMS["MPC_THR_HOVER"].min, PX4_PARAMS["MPC_THR_HOVER"].max
                assert lo is not None and hi is not None
                over["MPC_THR_HOVER"] = round(min(max(hover_thrust(vehicle), lo), hi), 4)
            self.params = PX4Params.of(over, "PX4Controller")
        if motor_fac is not None and not 0.0 <= motor_fac <= 1.0:
            raise InputError(f"PX4Controller: motor_fac must be in [0, 1], got {motor_fac!r}")
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        self.sigma, _ = frame_signs(self.frame)
        self.mode = mode
        self.position_hz, self.attitude_hz, self.h = position_hz, attitude_hz, h
        self.motor_fac = motor_fac
        self.trajectory = trajectory
        self.feedforward = bool(feedforward)
        self.mix = allocation_matrix(vehicle)

    def pack(self) -> NDArray[np.float64]:
        """The kernel's row (offsets ``PX_*`` of :mod:`quadlab._engine.ctrl_px4`)."""
        p, v = self.params.as_dict(), self.vehicle
        P = np.zeros(N_CP)
        P[CP_KIND] = K_PX4
        P[k.PX_SIGMA] = self.sigma
        P[k.PX_MODE] = MODES.index(self.mode)
        P[k.PX_DT] = self.h
        P[k.PX_G] = v.g
        P[k.PX_HOVER] = p["MPC_THR_HOVER"]
        P[k.PX_POS_P:k.PX_POS_P + 3] = p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]
        for off, kind in ((k.PX_VEL_P, "P"), (k.PX_VEL_I, "I"), (k.PX_VEL_D, "D")):
            xy, z = p[f"MPC_XY_VEL_{kind}_ACC"], p[f"MPC_Z_VEL_{kind}_ACC"]
            P[off:off + 3] = xy, xy, z
        P[k.PX_THR_MIN], P[k.PX_THR_MAX] = p["MPC_THR_MIN"], p["MPC_THR_MAX"]
        P[k.PX_TILT] = math.radians(p["MPC_TILTMAX_AIR"])
        P[k.PX_VXY_MAX] = p["MPC_XY_VEL_MAX"]
        P[k.PX_VZ_UP], P[k.PX_VZ_DN] = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        yw = p["MC_YAW_WEIGHT"]
        P[k.PX_ATT_P:k.PX_ATT_P + 3] = (p["MC_ROLL_P"], p["MC_PITCH_P"],
                                        p["MC_YAW_P"] / yw if yw > 1e-4 else p["MC_YAW_P"])
        P[k.PX_YAW_W] = yw
        for i, axis in enumerate(("ROLL", "PITCH", "YAW")):
            K = p[f"MC_{axis}RATE_K"]
            P[k.PX_RATE_MAX + i] = math.radians(p[f"MC_{axis}RATE_MAX"])
            P[k.PX_RATE_P + i] = K * p[f"MC_{axis}RATE_P"]
            P[k.PX_RATE_I + i] = K * p[f"MC_{axis}RATE_I"]
            P[k.PX_RATE_D + i] = K * p[f"MC_{axis}RATE_D"]
            P[k.PX_RATE_FF + i] = p[f"MC_{axis}RATE_FF"]
            P[k.PX_INT_LIM + i] = p[f"MC_{axis[0]}R_INT_LIM"]  # MC_RR_, MC_PR_, MC_YR_
        P[k.PX_DGYRO_HZ] = p["IMU_DGYRO_CUTOFF"]
        P[k.PX_YAW_TQ_HZ] = p["MC_YAW_TQ_CUTOFF"]
        P[k.PX_THR_FAC] = p["THR_MDL_FAC"]
        P[k.PX_MOTOR_FAC] = p["THR_MDL_FAC"] if self.motor_fac is None else self.motor_fac
        P[k.PX_TMAX] = v.b * v.w_max**2
        P[k.PX_B] = v.b
        P[k.PX_POS_PERIOD] = 1.0 / self.position_hz
        P[k.PX_ATT_PERIOD] = 1.0 / self.attitude_hz
        P[k.PX_FF] = 1.0 if self.feedforward else 0.0
        P[k.PX_VELD_HZ] = 5.0
        P[k.PX_MIX:k.PX_MIX + 16] = self.mix[:, [0, 1, 2, 5]].ravel()
        P[k.PX_M:k.PX_M + 16] = mixing_matrix(v, self.frame).ravel()
        # the normalised torque of each output: PX4's allocated control (saturation flags)
        scale = _normalised_allocation(v)[1]
        P[k.PX_ALLOC:k.PX_ALLOC + 12] = (scale[:3, None] * effectiveness_matrix(v)[:3]).ravel()
        return P

    def options(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this controller (but the vehicle and frame)."""
        return {"params": self.params, "mode": self.mode, "position_hz": self.position_hz,
                "attitude_hz": self.attitude_hz, "h": self.h, "motor_fac": self.motor_fac,
                "trajectory": self.trajectory, "feedforward": self.feedforward}


register(PX4Controller, PX4Controller.pack)
