r"""MAVLink software/hardware-in-the-loop bridge: quadlab's plant, an autopilot's control.

:class:`MavlinkBridge` is the simulator end of PX4's simulator interface (PX4's
``simulator_mavlink``; docs/export.md). quadlab is the TCP server (127.0.0.1, port 4560 by
default) and the autopilot connects to it. Every step of the bridge (one IMU sample,
``imu_hz``: ``quadlab sitl`` steps the plant at that rate) sends ``HIL_SENSOR`` (gyroscope and
accelerometer every step; magnetometer and barometer at their own rates, flagged in
``fields_updated`` only when they are new; no differential pressure), ``HIL_GPS`` at the GPS
rate and ``HIL_STATE_QUATERNION`` (the true state, for logging and tests), each with a newer
``time_usec``.

**Start-up and lockstep** (as PX4's own simulators): until the autopilot's first
``HIL_ACTUATOR_CONTROLS`` the bridge streams the sensors without waiting for answers (paced
at ``boot_pace`` times real time; PX4's clock advances with the sensors' ``time_usec``) and
the outputs are zero; from the first answer on it runs in lockstep: after each sensor message
it waits for the answer to it (matched by ``time_usec``: older answers are dropped and
counted in ``stale``) and the plant advances one step with those outputs held. An autopilot
that never connects (``connect_timeout``), never answers (``boot_timeout``), breaks the link
before it answered, sends a corrupt frame, non-finite outputs or a stamp from another flight
ends the run with :class:`BridgeTimeout`. One that closes the link or falls silent for
``reply_timeout`` seconds *after it answered* ends the flight: :class:`AutopilotDone` (a
:class:`BridgeTimeout`; ``quadlab sitl`` treats it as the normal end and writes the flight).

**Frames**: MAVLink is NED (world) and FRD (body); a scenario in ENU is converted at this
edge (:mod:`quadlab.frames`). Positions go out as latitude, longitude and altitude about a
home point by the azimuthal equidistant projection PX4 uses (:func:`ned_to_geodetic`).

**Actuators**: outputs (0..1) map thrust-linearly to rotor speeds, ``w^2 = w_min^2 + c
(w_max^2 - w_min^2)``. Without ``airframe`` output k drives quadlab motor k; with
``airframe="px4-quad-x"`` or ``"px4-quad-plus"`` PX4's output order
(:data:`quadlab.mixer.PX4_AIRFRAMES`) is mapped onto quadlab's motors by position and spin
(:func:`quadlab.mixer.px4_airframe_motors`), and a vehicle
whose layout does not match is refused. :func:`px4_params` gives the PX4 parameters of the
vehicle (``CA_ROTOR*``, the thrust model).

**Sensors** (:mod:`quadlab.sensors`, seeded): the kernels of the estimation models through
:class:`quadlab.sensors.SensorSim`. The accelerometer reads the plant's specific force at the
sample, ``R^T (a - g)`` with ``a`` the model's acceleration (:func:`quadlab.model.dynamics`)
under the thrust of the last step's outputs; on the ground at rest the contact force holds
the vehicle, ``a = 0``, so it reads ``+g`` up (the plant's ground contact is a constraint of
the integrator, not a force of the model, so the sensor law adds it: the compiled loop's,
:meth:`~quadlab.sensors.SensorSim.specific_force`). Not in the accelerometer:
the motor lag (the thrust is that of the commanded speeds; with ``[actuators] model =
"rotors"`` and a ``motor_tau`` the plant's lagged speeds are not visible to a controller),
aerodynamic drag, external forces and the ground effect. GPS ``eph``/``epv`` are the
GPS model's position noise (cm); the HIL_STATE airspeeds are the air-relative speed ``|v -
wind|``.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..controllers.px4 import allocator_geometry
from ..errors import ArgumentError, InfrastructureError
from ..frames import (
    IX,
    enu_to_ned_input,
    enu_to_ned_state,
    euler_rates_matrix,
    euler_to_quaternion,
    rotation_matrix,
)
from ..mixer import PX4_AIRFRAMES as AIRFRAMES
from ..mixer import mixing_matrix
from ..mixer import px4_airframe_motors as airframe_motors
from ..sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors, SensorSim
from ..vehicle import Vehicle

__all__ = ["MavlinkBridge", "BridgeTimeout", "AutopilotDone", "ned_to_geodetic",
           "geodetic_to_ned", "HOME", "outputs_to_rotor_speeds", "rotor_speeds_to_outputs",
           "AIRFRAMES", "airframe_motors", "px4_params", "bridge_sensors", "SENSOR_BITS",
           "sitl_scenario"]

#: Home point: latitude, longitude (deg) and altitude (m AMSL), PX4's default SITL site.
HOME = (47.397742, 8.545594, 488.0)
#: The longest connect or reply timeout, s (a day: longer means "never", and the socket
#: layer overflows on 1e300).
MAX_TIMEOUT = 86400.0
#: How far ahead of the step it answers an answer's ``time_usec`` may be, µs: lockstep
#: autopilots echo the sensors' time; a stamp beyond (2**63) answers no step of this flight.
MAX_AHEAD_USEC = 1_000_000
_R_EARTH = 6371000.0
#: HIL_SENSOR ``fields_updated`` bits (common.xml HIL_SENSOR_UPDATED_FLAGS): accelerometer
#: (x, y, z), gyroscope, magnetometer, barometer (abs_pressure, pressure_alt, temperature).
#: The differential pressure (bit 10) is never sent.
SENSOR_BITS = {"accel": 0x7, "gyro": 0x38, "mag": 0x1C0, "baro": 0x1A00}

class BridgeTimeout(InfrastructureError, RuntimeError):
    """The autopilot did not connect or stopped answering."""


class AutopilotDone(BridgeTimeout):
    """The autopilot closed the link or fell silent after it had answered: the end of the
    flight (``quadlab sitl`` writes it and exits 0). ``t`` is the time it ended at, s.
    """

    def __init__(self, message: str, t: float) -> None:
        super().__init__(message)
        self.t = t


def ned_to_geodetic(n: float, e: float, d: float, home: tuple[float, float, float] = HOME
                    ) -> tuple[float, float, float]:
    """Latitude, longitude (deg) and altitude (m) of a NED position about ``home``: the
    azimuthal equidistant projection on a sphere of radius 6371 km (the one PX4 uses for its
    local frame), so distances and bearings from home are kept exactly.
    """
    lat0, lon0, alt0 = (math.radians(home[0]), math.radians(home[1]), home[2])
    x, y = n / _R_EARTH, e / _R_EARTH
    c = math.hypot(x, y)
    if c == 0.0:
        return home[0], home[1], alt0 - d
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon), alt0 - d


def geodetic_to_ned(lat: float, lon: float, alt: float,
                    home: tuple[float, float, float] = HOME) -> tuple[float, float, float]:
    """The inverse of :func:`ned_to_geodetic`."""
    lat0, lon0 = math.radians(home[0]), math.radians(home[1])
    la, lo = math.radians(lat), math.radians(lon)
    arg = math.sin(lat0) * math.sin(la) + math.cos(lat0) * math.cos(la) * math.cos(lo - lon0)
    c = math.acos(max(-1.0, min(1.0, arg)))
    k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
    n = k * (math.cos(lat0) * math.sin(la) - math.sin(lat0) * math.cos(la) * math.cos(lo - lon0))
    e = k * math.cos(la) * math.sin(lo - lon0)
    return n * _R_EARTH, e * _R_EARTH, home[2] - alt


def outputs_to_rotor_speeds(c: ArrayLike, vehicle: Vehicle) -> NDArray[np.float64]:
    """Rotor speeds (rad/s) for normalised outputs ``c`` in 0..1 (thrust-linear)."""
    s: NDArray[np.float64] = np.clip(np.asarray(c, dtype=float)[:4], 0.0, 1.0)
    lo, hi = vehicle.w_min**2, vehicle.w_max**2
    with np.errstate(invalid="ignore"):  # 0 * inf at s = 0 of an unbounded w_max: w_min
        return np.sqrt(np.where(s > 0.0, lo + s * (hi - lo), lo))


def rotor_speeds_to_outputs(w: ArrayLike, vehicle: Vehicle) -> NDArray[np.float64]:
    """The inverse of :func:`outputs_to_rotor_speeds` (clipped to 0..1)."""
    w = np.asarray(w, dtype=float)
    lo, hi = vehicle.w_min**2, vehicle.w_max**2
    return np.clip((w * w - lo) / (hi - lo), 0.0, 1.0)


def px4_params(vehicle: Vehicle, airframe: str) -> list[tuple[str, float | int, str]]:
    """PX4's control-allocation parameters of ``vehicle`` flown as ``airframe``: (name,
    value, what), from the vehicle's numbers. Rotor n (0-based) is PX4's output n + 1.

    The bridge's thrust model is linear in the output (``w^2 = w_min^2 + c (w_max^2 -
    w_min^2)``): ``THR_MDL_FAC = 0`` and ``CA_ROTORn_CT`` the thrust of full output above
    that of zero output (N); ``CA_ROTORn_KM`` is the drag-to-thrust ratio ``d / b`` (m),
    positive for a counter-clockwise rotor (PX4's sign); ``MPC_THR_HOVER`` the output of
    hover.
    """
    b, lo, hi = vehicle.b, vehicle.w_min**2, vehicle.w_max**2
    if not math.isfinite(hi):
        raise ArgumentError(f"vehicle '{vehicle.name}': PX4's thrust model needs a finite "
                            "w_max", "w_max")
    ct = b * (hi - lo)
    rows = allocator_geometry(vehicle, airframe, ct, "N at full output above zero output")
    rows += [(f"PWM_MAIN_FUNC{n + 1}", 101 + n, f"output {n + 1}: Motor {n + 1}")
             for n in range(4)]
    rows += [("THR_MDL_FAC", 0.0, "thrust linear in the output"),
             ("MPC_THR_HOVER", round((vehicle.m * vehicle.g / 4 - b * lo) / ct, 4),
              "hover output")]
    return rows


def sitl_scenario(scenario: Any, imu_hz: float, duration: float) -> tuple[Any, float, str]:
    """The scenario a SITL flight flies: stepped at ``imu_hz`` (its physics at a whole
    multiple of it, the nearest to its own rate), for ``duration`` seconds, starting level and
    at rest on the ground (one is added at the start height when the scenario has none), on
    the true state (no estimator: the autopilot estimates), with the distance limit at the
    position limit (the autopilot, not the scenario's references, decides where it flies).
    Returns the scenario, the ground's height (m along the world up axis) and a note ("" or
    what was added).
    """
    cfg = scenario.config
    sigma = 1.0 if scenario.frame == "ENU" else -1.0
    ground, note = cfg.ground_height, ""
    if ground is None:
        ground = float(sigma * scenario.x0[4])
        note = (f"experiment '{scenario.name}' has no ground: added one at the start height "
                f"({ground:g} m)")
    x0 = np.array(scenario.x0, dtype=float)
    x0[4] = sigma * ground
    x0[[1, 3, 5, 6, 7, 8, 9, 11]] = 0.0  # level, at rest
    n_sub = max(1, round(cfg.physics_hz / imu_hz))
    config = dataclasses.replace(cfg, control_hz=imu_hz, physics_hz=n_sub * imu_hz,
                                 duration=duration, ground_height=ground,
                                 max_distance=cfg.max_position)
    return dataclasses.replace(scenario, config=config, x0=x0, estimation=None), ground, note


def bridge_sensors(imu_hz: float) -> Sensors:
    """The bridge's default sensors: :mod:`quadlab.sensors`' defaults with the IMU at
    ``imu_hz`` (GPS 10 Hz, barometer and magnetometer 50 Hz).
    """
    return Sensors(imu=ImuModel(rate_hz=imu_hz), gps=GpsModel(), baro=BaroModel(),
                   mag=MagModel())


def _isa_pressure_hpa(alt_m: float) -> float:
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


def _i16(v: float) -> int:
    return int(np.clip(round(v), -32768, 32767))


@dataclass
class MavlinkBridge:
    """A quadlab Controller that is the MAVLink simulator end of a lockstep link.

    Fly it with :func:`quadlab.simulate` (``controller=``; the scenario's control rate must
    be ``imu_hz``) or ``quadlab sitl``: each ``step()`` sends the sensors of the current
    state and returns the command of the autopilot's answer (as ``U`` through the mixer, so
    the scenario's actuators apply). ``ground`` is the ground's height along the world up
    axis (m), for the contact force the accelerometer reads; ``wind`` the scenario's wind
    (m/s, scenario frame) for the airspeed. ``stream_until_answer=False`` waits for an
    answer from the first message on (an autopilot that answers at once, like the example).
    """

    vehicle: Vehicle
    frame: str = "ENU"
    host: str = "127.0.0.1"
    port: int = 4560
    connect_timeout: float = 60.0
    reply_timeout: float = 10.0
    boot_timeout: float = 120.0
    boot_pace: float = 1.0
    imu_hz: float = 250.0
    sensors: Sensors | None = None
    seed: int = 0
    airframe: str | None = None
    ground: float | None = None
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stream_until_answer: bool = True
    home: tuple[float, float, float] = HOME
    log: Any = None  # callable(str) for progress messages

    def __post_init__(self) -> None:
        from .._args import instance, number, vector

        instance(self.vehicle, Vehicle, "vehicle", "a quadlab.Vehicle")
        instance(self.host, str, "host", "an address (a string)")
        if isinstance(self.port, bool) or not isinstance(self.port, int) \
                or not 0 <= self.port <= 65535:
            raise ArgumentError(f"port must be a whole number 0..65535, got {self.port!r}",
                                "port")
        self.imu_hz = number(self.imu_hz, "imu_hz", lo=1.0, hi=1e5, unit="Hz")
        self.boot_pace = number(self.boot_pace, "boot_pace", lo=0.0, hi=1e6)
        if self.sensors is None:
            self.sensors = bridge_sensors(self.imu_hz)
        instance(self.sensors, Sensors, "sensors", "a quadlab.sensors.Sensors")
        s = self.sensors
        if s.imu is None or s.gps is None or s.baro is None or s.mag is None:
            raise ArgumentError("sensors: the bridge sends an IMU, GPS, barometer and "
                                "magnetometer; give all four", "sensors")
        for name, m in (("gps", s.gps), ("baro", s.baro), ("mag", s.mag)):
            if m.rate_hz > self.imu_hz:
                raise ArgumentError(f"sensors.{name}.rate_hz ({m.rate_hz:g} Hz) must not "
                                    f"exceed the IMU rate ({self.imu_hz:g} Hz)", f"sensors.{name}")
        if abs(s.imu.rate_hz - self.imu_hz) > 1e-9 * self.imu_hz:
            raise ArgumentError(f"sensors.imu.rate_hz ({s.imu.rate_hz:g} Hz) must be the "
                                f"bridge's imu_hz ({self.imu_hz:g} Hz)", "sensors.imu")
        vector(self.home, "home", 3, bound=1e7)
        if abs(self.home[0]) > 90 or abs(self.home[1]) > 180:
            raise ArgumentError(f"home must be (latitude within 90 deg, longitude within 180 "
                                f"deg, altitude m), got {tuple(self.home)!r}", "home")
        vector(self.wind, "wind", 3, bound=1e3, unit="m/s")
        for name in ("connect_timeout", "reply_timeout", "boot_timeout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    0 < v <= MAX_TIMEOUT):
                raise ArgumentError(f"{name} must be a number of seconds in (0, "
                                    f"{MAX_TIMEOUT:g}], got {v!r}", name)
        if not (math.isfinite(self.vehicle.w_max) and self.vehicle.w_max > self.vehicle.w_min):
            raise ArgumentError(
                f"vehicle '{self.vehicle.name}': the bridge maps the autopilot's outputs 0..1 "
                f"to w_min..w_max, so w_max must be finite and above w_min, got w_max = "
                f"{self.vehicle.w_max:g} rad/s (w_min = {self.vehicle.w_min:g})", "w_max")
        self._motors = (airframe_motors(self.vehicle, self.airframe)
                        if self.airframe is not None else (0, 1, 2, 3))
        from pymavlink.dialects.v20 import common as mavlink

        self._mav_mod = mavlink
        self._server: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._mav: Any = None
        self._buf: list[Any] = []
        self._M = mixing_matrix(self.vehicle, self.frame)
        self._every = {n: max(1, round(self.imu_hz / getattr(s, n).rate_hz))
                       for n in ("gps", "baro", "mag")}
        self.outputs: list[NDArray[np.float64]] = []
        self.log_rows: list[NDArray[np.float64]] = []  # t, state (scenario frame), outputs
        self.stale = 0  # answers to earlier steps that arrived late, dropped
        self.answering_from: int | None = None  # the step of the first answer
        self.answers = 0  # answers used (one per lockstep step)
        self._start()

    def _start(self) -> None:
        s = self.sensors
        assert s is not None and s.imu is not None
        self._sim = SensorSim(dataclasses.replace(s, imu=dataclasses.replace(s.imu,
                                                                             rate_hz=self.imu_hz)),
                              "NED", seed=self.seed, physics_hz=self.imu_hz,
                              ground_height=self.ground, g=self.vehicle.g)
        self._k = 0
        self._t = 0.0
        # U over the last step (scenario frame); at the start the plant's rotors turn at hover
        self._u = np.array([self.vehicle.m * self.vehicle.g, 0.0, 0.0, 0.0])
        self._wall0: float | None = None
        self._baro_alt = self.home[2]
        self._mag = np.zeros(3)

    # ------------------------------------------------------------ connection
    def listen(self) -> int:
        """Bind the TCP server; returns the port (useful with ``port=0``)."""
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind((self.host, self.port))
        self._server.listen(1)
        self.port = self._server.getsockname()[1]
        return self.port

    def _accept(self) -> None:
        if self._server is None:
            self.listen()
        assert self._server is not None
        if self.log:
            self.log(f"waiting for an autopilot on tcp://{self.host}:{self.port} "
                     f"(timeout {self.connect_timeout:g} s)")
        self._server.settimeout(self.connect_timeout)
        try:
            conn, addr = self._server.accept()
        except TimeoutError:
            raise BridgeTimeout(f"no autopilot connected to tcp://{self.host}:{self.port} "
                                f"within {self.connect_timeout:g} s") from None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(self.reply_timeout)
        self._conn = conn
        self._mav = self._mav_mod.MAVLink(None, srcSystem=1, srcComponent=1)
        if self.log:
            self.log(f"autopilot connected from {addr[0]}:{addr[1]}")

    def close(self) -> None:
        """Close the link and the server."""
        for s in (self._conn, self._server):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._conn = self._server = None

    def _send(self, msg: Any) -> None:
        assert self._conn is not None and self._mav is not None
        try:
            self._conn.sendall(msg.pack(self._mav))
        except OSError as exc:
            self._ended(f"the autopilot's link broke: {exc}")

    def _ended(self, what: str) -> None:
        """The link ended: the end of the flight once the autopilot answered, else an error."""
        if self.answers:
            raise AutopilotDone(f"{what} at t = {self._t:g} s", self._t)
        raise BridgeTimeout(what)

    def _receive(self, timeout: float | None) -> bool:
        """Read what has arrived into the buffer, waiting up to ``timeout`` s (None: do not
        wait); False when nothing came within it.
        """
        assert self._conn is not None and self._mav is not None
        try:
            self._conn.settimeout(timeout if timeout is not None else 0.0)
            data = self._conn.recv(65536)
        except (TimeoutError, BlockingIOError):
            return False
        except OSError as exc:
            self._ended(f"the autopilot's link broke: {exc}")
        if not data:
            self._ended("the autopilot closed the connection")
        try:
            msgs = self._mav.parse_buffer(data)
        except self._mav_mod.MAVError as exc:
            raise BridgeTimeout(f"the autopilot sent a corrupt MAVLink frame: {exc}") from None
        if msgs:
            self._buf.extend(msgs)
        return True

    def _answer(self, usec: int) -> Any:
        """The buffered HIL_ACTUATOR_CONTROLS that answers the sensors of ``usec`` (its
        ``time_usec`` not older; older ones answer earlier steps: counted in ``stale``), or
        None.
        """
        while self._buf:
            msg = self._buf.pop(0)
            if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
                continue
            if msg.time_usec < usec:
                self.stale += 1
                continue
            if msg.time_usec > usec + MAX_AHEAD_USEC:
                raise BridgeTimeout(
                    f"the autopilot answered the step of time_usec {usec} with "
                    f"time_usec {msg.time_usec}, {(msg.time_usec - usec) / 1e6:.3g} s "
                    "ahead: not an answer to this flight (lockstep echoes the "
                    "sensors' time)")
            return msg
        return None

    def _wait_controls(self, usec: int) -> Any:
        """Lockstep: the answer to the sensors of ``usec``, waiting up to ``reply_timeout``."""
        deadline = time.monotonic() + self.reply_timeout
        while True:
            msg = self._answer(usec)
            if msg is not None:
                self.answers += 1
                return msg
            left = deadline - time.monotonic()
            if left <= 0 or not self._receive(left):
                self._ended(f"the autopilot stopped answering (no HIL_ACTUATOR_CONTROLS "
                            f"within {self.reply_timeout:g} s)")

    def _boot_controls(self, usec: int) -> Any:
        """Before the first answer: no waiting (paced at ``boot_pace`` times real time); the
        first HIL_ACTUATOR_CONTROLS starts the lockstep (this step waits for its answer).
        """
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0 = now
        if now - self._wall0 > self.boot_timeout:
            raise BridgeTimeout(f"the autopilot sent no HIL_ACTUATOR_CONTROLS within "
                                f"{self.boot_timeout:g} s of streaming sensors (it stopped "
                                "answering, or never booted)")
        due = self._wall0 + (self._t / self.boot_pace if self.boot_pace > 0 else 0.0)
        answered = False
        while not answered:  # read until the sample is due (other messages do not cut it)
            left = due - time.monotonic()
            if not self._receive(left if left > 0 else None):
                break
            answered = any(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in self._buf)
        if answered:
            self.answering_from = self._k
            if self.log:
                self.log(f"the autopilot answers from step {self._k} (t = {self._t:g} s): "
                         "lockstep")
            return self._wait_controls(usec)
        return None

    # ------------------------------------------------------------ controller protocol
    def reset(self) -> None:
        """Connect (at the start of a run) and forget the previous state."""
        if self._conn is None:
            self._accept()
        self._start()
        self.outputs = []
        self.log_rows = []
        self.answering_from = None if self.stream_until_answer else 0
        self.answers = 0

    def step(self, t: float, x: ArrayLike, reference: ArrayLike,
             omega: ArrayLike | None = None) -> NDArray[np.float64]:
        """Send the sensors of state ``x`` at time ``t``; return ``U`` from the answer."""
        x = np.asarray(x, dtype=float)
        if self._k == 1 and abs(t - self._t - 1.0 / self.imu_hz) > 1e-9:
            raise ArgumentError(f"the bridge is stepped every {t - self._t:g} s but its IMU "
                                f"runs at imu_hz = {self.imu_hz:g} Hz: fly it at a control "
                                "rate of imu_hz ([simulation] control_hz)", "imu_hz")
        self._t = t
        xn = enu_to_ned_state(x) if self.frame == "ENU" else x
        usec = int(round(t * 1e6)) + 1  # every message newer than the last (lockstep)
        self._send_sensors(t, usec, x, xn)
        if self.answering_from is None:
            msg = self._boot_controls(usec)
        else:
            msg = self._wait_controls(usec)
        c = np.zeros(4) if msg is None else np.asarray(msg.controls[:4], dtype=float)
        if not np.all(np.isfinite(c)):
            raise BridgeTimeout("the autopilot sent non-finite actuator controls "
                                f"[{', '.join(f'{v:g}' for v in c)}] at t = {t:g} s")
        self.outputs.append(c)
        self.log_rows.append(np.concatenate([[t], x, c]))
        w = np.empty(4)
        w[list(self._motors)] = outputs_to_rotor_speeds(c, self.vehicle)
        self._u = self._M @ (w * w)
        self._k += 1
        return self._u

    # ------------------------------------------------------------ sensors
    def specific_force(self, x: NDArray, xn: NDArray) -> NDArray[np.float64]:
        """The specific force (world NED, m/s^2) at the state: the plant model's acceleration
        under the last step's thrust minus gravity, or, resting on the ground (at its height,
        at rest, the thrust not lifting it), the contact force's ``-g`` (``+g`` up): the
        compiled loop's law (:meth:`quadlab.sensors.SensorSim.specific_force`).
        """
        from ..model import dynamics

        a = dynamics(xn, self._u_ned(), self.vehicle, "NED")[[1, 3, 5]]
        return self._sim.specific_force(a, -xn[IX.z], not np.any(xn[[1, 3, 5, 7, 9, 11]]))

    def _u_ned(self) -> NDArray[np.float64]:
        return enu_to_ned_input(self._u) if self.frame == "ENU" else self._u

    def _send_sensors(self, t: float, usec: int, x: NDArray, xn: NDArray) -> None:
        m, sim, s = self._mav_mod, self._sim, self.sensors
        assert s is not None and s.gps is not None
        phi, theta, psi = xn[IX.phi], xn[IX.theta], xn[IX.psi]
        q = euler_to_quaternion(phi, theta, psi)  # body FRD -> NED
        omega = euler_rates_matrix(phi, theta) @ xn[[7, 9, 11]]
        f_ned = self.specific_force(x, xn)
        if self._k > 0:
            sim.walk(1.0 / self.imu_hz)
        gyro, accel = sim.imu(q, omega, f_ned)
        bits = SENSOR_BITS["accel"] | SENSOR_BITS["gyro"]
        if self._k % self._every["mag"] == 0:
            self._mag = sim.mag(q) / 100.0  # uT -> gauss
            bits |= SENSOR_BITS["mag"]
        if self._k % self._every["baro"] == 0:
            self._baro_alt = self.home[2] + sim.baro(-xn[IX.z])
            bits |= SENSOR_BITS["baro"]
        self._send(m.MAVLink_hil_sensor_message(
            usec, *(float(v) for v in accel), *(float(v) for v in gyro),
            *(float(v) for v in self._mag), float(_isa_pressure_hpa(self._baro_alt)), 0.0,
            float(self._baro_alt), 15.0, bits, 0))
        vn = xn[[1, 3, 5]]
        if self._k % self._every["gps"] == 0:
            fix = sim.gps(xn[[0, 2, 4]], vn)
            pn, gv = fix[:3], fix[3:]
            lat, lon, galt = ned_to_geodetic(pn[0], pn[1], pn[2], home=self.home)
            speed = math.hypot(gv[0], gv[1])
            cog = (math.degrees(math.atan2(gv[1], gv[0])) % 360.0) * 100.0
            eph = int(min(round(s.gps.position_std * 100), 65535))
            self._send(m.MAVLink_hil_gps_message(
                usec, 3, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(galt * 1e3)),
                eph, eph, int(min(round(speed * 100), 65535)), *(_i16(c * 100) for c in gv),
                int(round(cog)) % 36000, 10))
        lat, lon, talt = ned_to_geodetic(xn[0], xn[2], xn[4], home=self.home)
        wind = np.asarray(self.wind, dtype=float)
        wind_ned = np.array([wind[1], wind[0], -wind[2]]) if self.frame == "ENU" else wind
        air = int(min(round(np.linalg.norm(vn - wind_ned) * 100), 65535))
        R = rotation_matrix(phi, theta, psi)
        acc_mg = (R.T @ f_ned) / 9.80665 * 1000.0
        self._send(m.MAVLink_hil_state_quaternion_message(
            usec, [float(c) for c in q], float(omega[0]), float(omega[1]), float(omega[2]),
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(talt * 1e3)),
            *(_i16(c * 100) for c in vn), air, air, *(_i16(c) for c in acc_mg)))
