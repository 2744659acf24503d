r"""MAVLink software/hardware-in-the-loop bridge: quadlab's plant, an autopilot's control.

:class:`MavlinkBridge` runs quadlab's plant in lockstep with an autopilot the way PX4's
simulator interface expects. quadlab is the TCP server (127.0.0.1, port 4560 by default)
and the autopilot connects to it. Every control period quadlab sends ``HIL_SENSOR``
(accelerometer, gyroscope, magnetometer, barometer with ``pressure_alt``), ``HIL_GPS``
(at ``gps_hz``) and ``HIL_STATE_QUATERNION`` (the true state, for logging and tests), each
with a newer ``time_usec``; then it waits for one ``HIL_ACTUATOR_CONTROLS`` and advances
its physics by one control period with those outputs held. Nothing moves until the
autopilot answers (lockstep): an answer is matched to its step by ``time_usec`` (answers to
earlier steps are dropped and counted in ``stale``). An autopilot that never connects, stops
answering, breaks the link or sends a corrupt frame ends the run with
:class:`BridgeTimeout` (after ``connect_timeout`` or ``reply_timeout`` seconds for the first
two). The sensors go out once per control period: set ``[simulation] control_hz`` to the IMU
rate the autopilot expects (PX4 usually runs its simulated IMU at 250 Hz).

**Frames**: MAVLink is NED (world) and FRD (body); a scenario in ENU is converted at this
edge (:mod:`quadlab.frames`). Positions go out as latitude, longitude and altitude about a
home point by the azimuthal equidistant projection PX4 uses (:func:`ned_to_geodetic`).

**Actuators**: the first four controls (0..1) drive quadlab's motors 1..4 (numbering and
spin in docs/conventions.md; configure the autopilot's rotor geometry to match) through a
thrust-linear map, ``w^2 = w_min^2 + c (w_max^2 - w_min^2)``: zero outputs give ``w_min``
(the vehicle sinks), full outputs ``w_max`` (it climbs); with ``[actuators] model =
"rotors"`` the motor lag and limits of the scenario apply as in any run.

**Sensor models** (seeded, :class:`SensorNoise`): accelerometer = the specific force in
the body frame, ``R^T (a - g)``, with ``a`` the velocity difference over the last control
period, plus white noise; gyroscope = the body rates plus white noise; magnetometer = a
fixed earth field (``mag_field``, gauss, NED) in the body frame plus noise; barometer =
ISA pressure at the altitude plus noise (hPa), ``pressure_alt`` the noisy altitude;
GPS = position and velocity plus noise, fix type 3.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ArgumentError, InfrastructureError
from ..frames import (
    IX,
    enu_to_ned_state,
    euler_rates_matrix,
    euler_to_quaternion,
    rotation_matrix,
)
from ..mixer import mixing_matrix
from ..vehicle import Vehicle

__all__ = ["MavlinkBridge", "BridgeTimeout", "SensorNoise", "ned_to_geodetic",
           "geodetic_to_ned", "HOME", "outputs_to_rotor_speeds", "rotor_speeds_to_outputs"]

#: Home point: latitude, longitude (deg) and altitude (m AMSL), PX4's default SITL site.
HOME = (47.397742, 8.545594, 488.0)
#: The longest connect or reply timeout, s (a day: longer means "never", and the socket
#: layer overflows on 1e300).
MAX_TIMEOUT = 86400.0
#: How far ahead of the step it answers an answer's ``time_usec`` may be, µs: lockstep
#: autopilots echo the sensors' time; a stamp beyond (2**63) answers no step of this flight.
MAX_AHEAD_USEC = 1_000_000
_R_EARTH = 6371000.0


class BridgeTimeout(InfrastructureError, RuntimeError):
    """The autopilot did not connect or stopped answering."""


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


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the simulated sensors (white, seeded)."""

    accel: float = 0.05  # m/s^2
    gyro: float = 0.005  # rad/s
    mag: float = 0.005  # gauss
    baro: float = 0.05  # hPa (about 0.4 m)
    gps_position: float = 0.05  # m
    gps_velocity: float = 0.05  # m/s
    seed: int = 0


def _isa_pressure_hpa(alt_m: float) -> float:
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


@dataclass
class MavlinkBridge:
    """A quadlab Controller that is the MAVLink simulator end of a lockstep link.

    Fly it with :func:`quadlab.simulate` (``controller=``) or ``quadlab sitl``: each
    ``step()`` sends the sensors of the current state and returns the command of the
    autopilot's answer (as ``U`` through the mixer, so the scenario's actuators apply).
    """

    vehicle: Vehicle
    frame: str = "ENU"
    host: str = "127.0.0.1"
    port: int = 4560
    connect_timeout: float = 60.0
    reply_timeout: float = 10.0
    gps_hz: float = 10.0
    noise: SensorNoise = field(default_factory=SensorNoise)
    mag_field: tuple[float, float, float] = (0.21523, 0.00771, 0.42741)  # gauss, NED (Zurich)
    home: tuple[float, float, float] = HOME
    log: Any = None  # callable(str) for progress messages

    def __post_init__(self) -> None:
        from .._args import instance, number, vector

        instance(self.vehicle, Vehicle, "vehicle", "a quadlab.Vehicle")
        instance(self.noise, SensorNoise, "noise", "a quadlab.deploy.sitl.SensorNoise")
        instance(self.host, str, "host", "an address (a string)")
        if isinstance(self.port, bool) or not isinstance(self.port, int) \
                or not 0 <= self.port <= 65535:
            raise ArgumentError(f"port must be a whole number 0..65535, got {self.port!r}",
                                "port")
        self.gps_hz = number(self.gps_hz, "gps_hz", lo=0.0, hi=1e4, lo_open=True, unit="Hz")
        for f in ("accel", "gyro", "mag", "baro", "gps_position", "gps_velocity"):
            number(getattr(self.noise, f), f"noise.{f}", lo=0.0, hi=1e6)
        vector(self.home, "home", 3, bound=1e7)
        if abs(self.home[0]) > 90 or abs(self.home[1]) > 180:
            raise ArgumentError(f"home must be (latitude within 90 deg, longitude within 180 "
                                f"deg, altitude m), got {tuple(self.home)!r}", "home")
        vector(self.mag_field, "mag_field", 3, bound=10.0, unit="gauss")
        for name in ("connect_timeout", "reply_timeout"):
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
        from pymavlink.dialects.v20 import common as mavlink

        self._mav_mod = mavlink
        self._server: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._mav: Any = None
        self._buf: list[Any] = []
        self._M = mixing_matrix(self.vehicle, self.frame)
        self._rng = np.random.default_rng(self.noise.seed)
        self._prev_v: NDArray | None = None
        self._t_prev = 0.0
        self._last_gps = -math.inf
        self.outputs: list[NDArray[np.float64]] = []
        self.stale = 0  # answers to earlier steps that arrived late, dropped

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
            raise BridgeTimeout(f"the autopilot's link broke: {exc}") from None

    def _wait_controls(self, usec: int) -> Any:
        """The first HIL_ACTUATOR_CONTROLS that answers the sensors of ``usec``: its
        ``time_usec`` is not older (older ones answer earlier steps: counted in ``stale`` and
        dropped, so an autopilot that answers twice cannot fall behind).
        """
        assert self._conn is not None and self._mav is not None
        deadline = time.monotonic() + self.reply_timeout
        while True:
            while self._buf:
                msg = self._buf.pop(0)
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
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
            if time.monotonic() > deadline:
                raise BridgeTimeout(f"the autopilot sent no HIL_ACTUATOR_CONTROLS within "
                                    f"{self.reply_timeout:g} s")
            try:
                data = self._conn.recv(4096)
            except TimeoutError:
                raise BridgeTimeout(f"the autopilot stopped answering (no HIL_ACTUATOR_CONTROLS "
                                    f"within {self.reply_timeout:g} s)") from None
            except OSError as exc:
                raise BridgeTimeout(f"the autopilot's link broke: {exc}") from None
            if not data:
                raise BridgeTimeout("the autopilot closed the connection")
            try:
                msgs = self._mav.parse_buffer(data)
            except self._mav_mod.MAVError as exc:
                raise BridgeTimeout(f"the autopilot sent a corrupt MAVLink frame: {exc}") from None
            if msgs:
                self._buf.extend(msgs)

    # ------------------------------------------------------------ controller protocol
    def reset(self) -> None:
        """Connect (at the start of a run) and forget the previous state."""
        if self._conn is None:
            self._accept()
        self._prev_v = None
        self._last_gps = -math.inf
        self.outputs = []

    def step(self, t: float, x: ArrayLike, reference: ArrayLike,
             omega: ArrayLike | None = None) -> NDArray[np.float64]:
        """Send the sensors of state ``x`` at time ``t``; return ``U`` from the answer."""
        x = np.asarray(x, dtype=float)
        xn = enu_to_ned_state(x) if self.frame == "ENU" else x
        usec = int(round(t * 1e6)) + 1  # every message newer than the last (lockstep)
        self._send_sensors(t, usec, xn)
        msg = self._wait_controls(usec)
        c = np.asarray(msg.controls[:4], dtype=float)
        if not np.all(np.isfinite(c)):
            raise BridgeTimeout("the autopilot sent non-finite actuator controls "
                                f"[{', '.join(f'{v:g}' for v in c)}] at t = {t:g} s")
        self.outputs.append(c)
        w = outputs_to_rotor_speeds(c, self.vehicle)
        return self._M @ (w * w)

    def _send_sensors(self, t: float, usec: int, xn: NDArray) -> None:
        m, nz = self._mav_mod, self.noise
        rng = self._rng
        phi, theta, psi = xn[IX.phi], xn[IX.theta], xn[IX.psi]
        R = rotation_matrix(phi, theta, psi)  # body FRD -> NED
        v = xn[[1, 3, 5]]
        dt = t - self._t_prev
        a = (v - self._prev_v) / dt if self._prev_v is not None and dt > 0 else np.zeros(3)
        self._prev_v, self._t_prev = v.copy(), t
        g = np.array([0.0, 0.0, self.vehicle.g])
        f_body = R.T @ (a - g) + nz.accel * rng.standard_normal(3)
        omega = euler_rates_matrix(phi, theta) @ xn[[7, 9, 11]]
        gyro = omega + nz.gyro * rng.standard_normal(3)
        mag = R.T @ np.asarray(self.mag_field) + nz.mag * rng.standard_normal(3)
        alt = self.home[2] - xn[IX.z]
        p = _isa_pressure_hpa(alt) + nz.baro * rng.standard_normal()
        p_alt = alt + nz.baro * 8.3 * rng.standard_normal()  # about 8.3 m per hPa at sea level
        self._send(m.MAVLink_hil_sensor_message(
            usec, *(float(v) for v in f_body), *(float(v) for v in gyro),
            *(float(v) for v in mag), float(p), 0.0, float(p_alt), 15.0, 0x1FFF, 0))
        if t - self._last_gps >= 1.0 / self.gps_hz - 1e-9:
            self._last_gps = t
            pn = xn[[0, 2, 4]] + nz.gps_position * rng.standard_normal(3)
            vn = v + nz.gps_velocity * rng.standard_normal(3)
            lat, lon, galt = ned_to_geodetic(pn[0], pn[1], pn[2], home=self.home)
            speed = math.hypot(vn[0], vn[1])
            cog = (math.degrees(math.atan2(vn[1], vn[0])) % 360.0) * 100.0
            self._send(m.MAVLink_hil_gps_message(
                usec, 3, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(galt * 1e3)),
                30, 40, int(min(round(speed * 100), 65535)), *(
                    int(np.clip(round(c * 100), -32768, 32767)) for c in vn),
                int(round(cog)) % 36000, 10))
        q = euler_to_quaternion(phi, theta, psi)
        lat, lon, talt = ned_to_geodetic(xn[0], xn[2], xn[4], home=self.home)
        acc_mg = (R.T @ (a - g)) / 9.80665 * 1000.0
        self._send(m.MAVLink_hil_state_quaternion_message(
            usec, [float(c) for c in q], float(omega[0]), float(omega[1]), float(omega[2]),
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(talt * 1e3)),
            int(np.clip(round(v[0] * 100), -32768, 32767)),
            int(np.clip(round(v[1] * 100), -32768, 32767)),
            int(np.clip(round(v[2] * 100), -32768, 32767)),
            int(min(round(np.linalg.norm(v) * 100), 65535)),
            int(min(round(np.linalg.norm(v) * 100), 65535)),
            *(int(np.clip(round(c), -32768, 32767)) for c in acc_mg)))
