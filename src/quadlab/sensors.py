"""Sensor models: IMU, barometer, magnetometer, GPS (parameters, checks, a per-sample API).

The parameters are frozen dataclasses (``[sensors]`` of a scenario, ``docs/estimation.md``);
the laws are the numba kernels of :mod:`quadlab._engine.sensors`, which the compiled
closed loop runs and :class:`SensorSim` calls sample by sample (for a bridge or an
environment that steps its own plant). Units are SI; noise *densities* are per square
root of hertz (a sample at ``rate_hz`` has the standard deviation ``density *
sqrt(rate_hz)``), bias random walks per square root of a second.

Defaults are those of common parts: the IMU of an Analog Devices ADIS16448 as the RotorS
simulator and Kalibr model it, a u-blox M8 class GNSS receiver, a MEAS MS5611 barometer
and a Honeywell HMC5883L magnetometer in a 50 uT field inclined 60 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from ._engine.sensors import sample_periods
from .errors import InputError
from .faults import SensorFault, check_sensor_faults

__all__ = ["BaroModel", "GpsModel", "ImuModel", "MagModel", "SensorSim", "Sensors",
           "sample_periods"]


def _finite_ge0(obj: object, prefix: str) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
                raise InputError(f"{prefix}.{f.name} must be finite numbers, got {v!r}")
        if f.metadata.get("ge0") and any(x < 0 for x in vals):
            raise InputError(f"{prefix}.{f.name} must be >= 0, got {v!r}")
        if f.metadata.get("gt0") and any(x <= 0 for x in vals):
            raise InputError(f"{prefix}.{f.name} must be > 0, got {v!r}")


_GE0 = {"ge0": True}
_GT0 = {"gt0": True}


@dataclass(frozen=True)
class ImuModel:
    """An IMU: gyro ``(1 + s) omega + b + b_walk + N_g sqrt(f) n`` (rad/s) and accelerometer of
    the true specific force (body frame, m/s^2: the acceleration minus gravity; +g up at
    rest), both clipped at their range.

    Attributes
    ----------
    rate_hz : float
        Sample rate, Hz (a divisor of the physics rate; its period divides the control period).
    gyro_noise : float
        Gyro white-noise density, rad/s/sqrt(Hz) (ADIS16448: 3.39e-4).
    accel_noise : float
        Accelerometer white-noise density, m/s^2/sqrt(Hz) (ADIS16448: 4e-3).
    gyro_bias_walk, accel_bias_walk : float
        Bias random walks, rad/s/sqrt(s) and m/s^2/sqrt(s) (3.88e-5 and 6e-3).
    gyro_bias, accel_bias : tuple of 3 floats
        Constant (turn-on) biases, rad/s and m/s^2 (default 0).
    gyro_scale, accel_scale : tuple of 3 floats
        Scale-factor errors (0.01 = +1 %).
    gyro_range, accel_range : float
        Saturation, rad/s and m/s^2 (1000 deg/s and 18 g).
    """

    rate_hz: float = field(default=1000.0, metadata=_GT0)
    gyro_noise: float = field(default=3.39e-4, metadata=_GE0)
    accel_noise: float = field(default=4.0e-3, metadata=_GE0)
    gyro_bias_walk: float = field(default=3.88e-5, metadata=_GE0)
    accel_bias_walk: float = field(default=6.0e-3, metadata=_GE0)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_range: float = field(default=math.radians(1000.0), metadata=_GT0)
    accel_range: float = field(default=18.0 * 9.80665, metadata=_GT0)

    def __post_init__(self) -> None:
        _finite_ge0(self, "sensors.imu")


@dataclass(frozen=True)
class GpsModel:
    """A GNSS receiver: position (m) and velocity (m/s), world frame, ``latency`` seconds old,
    with white noise ``position_std`` and ``velocity_std`` per axis.
    """

    rate_hz: float = field(default=10.0, metadata=_GT0)
    position_std: float = field(default=0.5, metadata=_GE0)
    velocity_std: float = field(default=0.1, metadata=_GE0)
    latency: float = field(default=0.0, metadata=_GE0)

    def __post_init__(self) -> None:
        _finite_ge0(self, "sensors.gps")


@dataclass(frozen=True)
class BaroModel:
    """A barometer: the ISA pressure altitude of the true height above ``ground_altitude`` (m
    above sea level), with white noise ``altitude_std`` (m) and a random-walk drift
    (``drift``, m/sqrt(s)).
    """

    rate_hz: float = field(default=50.0, metadata=_GT0)
    altitude_std: float = field(default=0.2, metadata=_GE0)
    drift: float = field(default=1e-3, metadata=_GE0)
    ground_altitude: float = 0.0

    def __post_init__(self) -> None:
        _finite_ge0(self, "sensors.baro")
        if not -500.0 <= self.ground_altitude <= 11000.0:
            raise InputError("sensors.baro.ground_altitude must be in [-500, 11000] m (the ISA "
                             f"troposphere), got {self.ground_altitude!r}")


@dataclass(frozen=True)
class MagModel:
    """A magnetometer: the earth field (``field_strength`` uT, ``inclination`` below the
    horizon, ``declination`` east of north, rad) in the body frame, plus the hard-iron bias
    (uT) and white noise of ``heading_std`` (rad) of the horizontal field per axis.
    """

    rate_hz: float = field(default=50.0, metadata=_GT0)
    heading_std: float = field(default=0.02, metadata=_GE0)
    field_strength: float = field(default=50.0, metadata=_GT0)
    inclination: float = math.radians(60.0)
    declination: float = 0.0
    hard_iron: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _finite_ge0(self, "sensors.mag")
        if abs(self.inclination) >= math.radians(89.0):
            raise InputError("sensors.mag.inclination must be within +-89 deg (a horizontal "
                             f"field for the heading), got {self.inclination!r}")

    def world_field(self, frame: str) -> tuple[float, float, float]:
        """The field in the world frame (uT): ENU (east, north, up) or NED."""
        b, inc, dec = self.field_strength, self.inclination, self.declination
        north, east, down = b * math.cos(inc) * math.cos(dec), b * math.cos(inc) * math.sin(dec), \
            b * math.sin(inc)
        return (north, east, down) if frame == "NED" else (east, north, -down)

    @property
    def axis_std(self) -> float:
        """The white noise per axis, uT: ``heading_std`` of the horizontal field."""
        return self.heading_std * self.field_strength * math.cos(self.inclination)


@dataclass(frozen=True)
class Sensors:
    """The sensors of a vehicle (None: absent), an offset of their generator's seed (the
    generator of a run is seeded from ``[disturbances] seed`` plus ``seed``) and their faults
    (:class:`quadlab.faults.SensorFault`, ``docs/faults.md``; on sensors present, at most 4;
    the compiled loop applies them, :class:`SensorSim` does not: it has no time).
    """

    imu: ImuModel | None = None
    gps: GpsModel | None = None
    baro: BaroModel | None = None
    mag: MagModel | None = None
    seed: int = 0
    faults: tuple[SensorFault, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", check_sensor_faults(self.faults, self))


class SensorSim:
    """The sensor models sample by sample, from Python (the kernels of the compiled loop).

    >>> sim = SensorSim(Sensors(imu=ImuModel()), seed=1)
    >>> gyro, accel = sim.imu(q=[1, 0, 0, 0], omega=[0, 0, 0], specific_force=[0, 0, 9.81])

    ``frame`` decides the magnetometer's world field; ``physics_hz`` and ``control_hz`` are
    the caller's step and control rates (default: both the IMU's rate), checked against the
    sensors' rates as a scenario's are. ``walk(h)`` advances the bias random
    walks and the barometer's drift by ``h`` seconds (the loop does it every control period).
    ``specific_force`` is the accelerometer's input from the plant's acceleration, the
    contact force of the ground (``ground_height``, m along the world up axis; None: none)
    included, with gravity ``g``: the compiled loop's law.
    """

    def __init__(self, sensors: Sensors, frame: str = "ENU", seed: int = 0,
                 physics_hz: float | None = None, control_hz: float | None = None,
                 ground_height: float | None = None, g: float = 9.80665) -> None:
        from ._engine import sensors as ks
        from ._engine.sensors import pack_estimation

        self._k = ks
        if physics_hz is None:  # the caller's step: by default one per IMU sample
            physics_hz = sensors.imu.rate_hz if sensors.imu is not None else 1000.0
        if control_hz is None:
            control_hz = physics_hz
        # the rates are checked as a scenario's are (each must divide the step rate)
        self._ep = pack_estimation(sensors, None, frame, float(physics_hz), float(control_hz),
                                   float(g), ground_height)[None]
        self._sx = np.zeros((1, ks.N_SX))
        self._rng = np.zeros(1, dtype=np.uint64)
        ks.sn_seed(self._rng, 0, int(seed) + sensors.seed)
        self.sensors = sensors

    def imu(self, q: object, omega: object, specific_force: object
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gyro (rad/s) and accelerometer (m/s^2) of the attitude ``q`` (unit quaternion
        [w, x, y, z], body to world), body rates ``omega`` and the specific force (world frame).
        """
        if self.sensors.imu is None:
            raise InputError("this SensorSim has no IMU (Sensors(imu=ImuModel()))")
        q = np.asarray(q, dtype=float)
        f = np.asarray(specific_force, dtype=float)
        w = np.asarray(omega, dtype=float)
        fb = self._k.rot_t(q[0], q[1], q[2], q[3], f[0], f[1], f[2])
        out = np.zeros(6)
        self._k.imu_sample(self._ep, 0, self._sx, 0, self._rng, w[0], w[1], w[2], fb[0], fb[1],
                           fb[2], out, 0, 1.0, 1.0)
        return out[:3], out[3:]

    def specific_force(self, acceleration: object, height: float, at_rest: bool
                       ) -> NDArray[np.float64]:
        """The specific force (world frame, m/s^2) of the plant's acceleration (world) at
        the height ``height`` along the world up axis: ``a - g``, or, resting on the ground
        (at or below ``ground_height``, ``at_rest``: velocity and body rates zero, ``a`` not
        lifting it), the contact's ``+g`` up (``a = 0``).
        """
        a = np.asarray(acceleration, dtype=float)
        ep = self._ep
        sg = ep[0, self._k.EP_SIGMA] * ep[0, self._k.EP_G]
        return np.array(self._k.contact_specific_force(ep, 0, a[0], a[1], a[2], sg,
                                                       float(height), bool(at_rest)))

    def walk(self, h: float) -> None:
        """Advance the bias random walks and the barometer drift by ``h`` seconds."""
        self._k.sensor_walk(self._ep, 0, self._sx, 0, self._rng, float(h))

    def baro(self, height: float) -> float:
        """The barometer's altitude (m) of the true height along the world up axis."""
        if self.sensors.baro is None:
            raise InputError("this SensorSim has no barometer")
        return float(self._k.baro_sample(self._ep, 0, self._sx, 0, self._rng, float(height),
                                         1.0))

    def mag(self, q: object) -> NDArray[np.float64]:
        """The magnetometer's field (body frame, uT) at the attitude ``q``."""
        if self.sensors.mag is None:
            raise InputError("this SensorSim has no magnetometer")
        q = np.asarray(q, dtype=float)
        out = np.zeros(3)
        self._k.mag_sample(self._ep, 0, 0, self._rng, q[0], q[1], q[2], q[3], out, 0, 1.0)
        return out

    def gps(self, position: object, velocity: object) -> NDArray[np.float64]:
        """A GPS fix [x, y, z, vx, vy, vz] of the true position and velocity (world frame)."""
        if self.sensors.gps is None:
            raise InputError("this SensorSim has no GPS")
        out = np.zeros(6)
        self._k.gps_sample(self._ep, 0, 0, self._rng, np.asarray(position, dtype=float),
                           np.asarray(velocity, dtype=float), out, 0, 1.0)
        return out
