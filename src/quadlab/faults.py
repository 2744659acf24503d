"""Rotor faults (a rotor that loses part or all of its effectiveness, or sticks at its speed)
and sensor faults (a sensor that drops out, is biased, sticks or gets noisier for a while).

A :class:`RotorFault` acts in the rotor layer (``docs/faults.md``). From its ``time`` on,
rotor ``k``'s thrust ``b w_k^2`` and drag torque ``d w_k^2`` are both scaled by its
``effectiveness`` ``e`` (0: the rotor is lost, 1: healthy): the input the model sees is

    U = M diag(e_1, e_2, e_3, e_4) w^2

with ``M`` the mixer (:func:`quadlab.mixer.mixing_matrix`) and ``w`` the rotor speeds,
while the controller still commands through the healthy mixer (it does not know). A
``stuck`` rotor keeps the speed it had at ``time``, whatever it is commanded. Several
faults may hit one rotor (the latest one started sets its effectiveness; stuck from the
first stuck fault on).

The faults need per-rotor thrusts: a run with ``actuators = "ideal"`` and a rotor fault flies
the rotor layer with ideal motors (no lag), its speeds clipped to ``[w_min, w_max]``
(:func:`quadlab._engine.layout.pack_faults`). The compiled engine applies them at every
physics step (:func:`quadlab._engine.loop.group_interval`).

A :class:`SensorFault` acts on one sensor of the estimation (``[sensors]``,
``docs/estimation.md``) from ``start`` to ``end`` (``[start, end)``), where its samples are
drawn in the compiled engine (:mod:`quadlab._engine.sensors`): ``dropout`` (no sample: the
estimator fuses nothing from it), ``stuck`` (it repeats its last sample before ``start``),
``bias`` (``value`` added, the sensor's units) or ``noise`` (its white noise scaled by
``value``). The faults of a run are those of its :class:`quadlab.sensors.Sensors`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .errors import InputError

__all__ = ["MAX_FAULTS", "MAX_SENSOR_FAULTS", "SENSOR_FAULT_KINDS", "FAULT_SENSORS",
           "RotorFault", "SensorFault", "check_faults", "check_sensor_faults",
           "effectiveness_at", "fault_note", "run_faults"]

#: At most this many rotor faults in one run (the engine's packed slots).
MAX_FAULTS = 4


@dataclass(frozen=True)
class RotorFault:
    """One rotor fault.

    Attributes
    ----------
    rotor : int
        The rotor, 1..4 (``docs/conventions.md``, motor numbering).
    time : float
        When it starts, s (>= 0).
    effectiveness : float or None
        Its thrust and drag torque are scaled by this from ``time`` on, in [0, 1] (0: lost).
        None: 1.0 for a ``stuck`` rotor (it keeps its thrust), else 0.0 (lost).
    stuck : bool
        The rotor keeps the speed it had at ``time``.
    """

    rotor: int
    time: float
    effectiveness: float | None = None
    stuck: bool = False

    def __post_init__(self) -> None:
        r = self.rotor
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= 4:
            raise InputError(f"rotor fault 'rotor' must be 1, 2, 3 or 4, got {r!r}")
        t = self.time
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) \
                or t < 0:
            raise InputError(f"rotor fault 'time' must be a finite number >= 0 s, got {t!r}")
        object.__setattr__(self, "time", float(t))
        if not isinstance(self.stuck, bool):
            raise InputError(f"rotor fault 'stuck' must be true or false, got {self.stuck!r}")
        e = self.effectiveness
        if e is None:
            e = 1.0 if self.stuck else 0.0
        if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0.0 <= e <= 1.0:
            raise InputError(f"rotor fault 'effectiveness' must be a number in [0, 1], got {e!r}")
        object.__setattr__(self, "effectiveness", float(e))

    @property
    def gain(self) -> float:
        """The effectiveness as a float (never None after construction)."""
        return float(self.effectiveness if self.effectiveness is not None else 0.0)

    def describe(self) -> str:
        """``rotor 1 fell to 50 %`` / ``rotor 1 stuck`` (the words of the outcome)."""
        what = f"rotor {self.rotor}"
        if self.stuck:
            what += " stuck" + ("" if self.gain == 1.0 else f" at {100 * self.gain:.0f} %")
            return what
        return f"{what} fell to {100 * self.gain:.0f} %"


def _checked(faults: Any, cls: type, what: str, limit: int, plural: str) -> tuple[Any, ...]:
    """A tuple of ``cls`` instances from one or a sequence of them (at most ``limit``)."""
    if isinstance(faults, cls):
        faults = (faults,)
    if not isinstance(faults, Sequence) or isinstance(faults, str):
        raise InputError(f"{what} must be a sequence of quadlab.{cls.__name__}, got "
                         f"{type(faults).__name__}")
    out = tuple(faults)
    for f in out:
        if not isinstance(f, cls):
            raise InputError(f"{what} entries must be quadlab.{cls.__name__}, got "
                             f"{type(f).__name__}")
    if len(out) > limit:
        raise InputError(f"at most {limit} {plural} in a run, got {len(out)}")
    return out


def check_faults(faults: Any) -> tuple[RotorFault, ...]:
    """A checked tuple of rotor faults (at most :data:`MAX_FAULTS`)."""
    return _checked(faults, RotorFault, "rotor_faults", MAX_FAULTS, "rotor faults")


def effectiveness_at(faults: Sequence[RotorFault], t: float) -> tuple[float, ...]:
    """The effectiveness of rotors 1..4 at time ``t``: the engine's own law
    (:func:`quadlab._engine.faults.fault_state` on the packed faults; the fault started last
    on a rotor sets it; faults that start together: the later in the list).
    """
    import numpy as np

    from ._engine.faults import fault_state
    from ._engine.layout import N_ACT, pack_faults

    act = pack_faults(np.zeros(N_ACT), list(faults))[None, :]
    work = np.zeros((12, 1))
    fault_state(act, 0, float(t), work, 0, 4, 8)
    return tuple(float(e) for e in work[0:4, 0])


def fault_note(faults: Sequence[RotorFault | SensorFault], t_stop: float) -> str:
    """``1.2 s after rotor 1 fell to 0 %``: the last fault (rotor or sensor) started before
    ``t_stop`` (empty if none had).
    """
    started = [f for f in faults if f.time <= t_stop + 1e-9]
    if not started:
        return ""
    last = max(started, key=lambda f: f.time)
    return f"{t_stop - last.time:.3g} s after {last.describe()}"


#: At most this many sensor faults in one run (an "imu" fault takes two of the engine's slots).
MAX_SENSOR_FAULTS = 4
#: the sensors a fault may name ("imu": gyro and accelerometer together)
FAULT_SENSORS = ("gps", "baro", "mag", "imu", "gyro", "accel")
SENSOR_FAULT_KINDS = ("dropout", "bias", "stuck", "noise")
#: the units of a bias (``value``) per sensor
BIAS_UNITS = {"gps": "m", "baro": "m", "mag": "uT", "gyro": "rad/s", "accel": "m/s^2"}


def _number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


@dataclass(frozen=True)
class SensorFault:
    """One sensor fault, over ``[start, end)``.

    Attributes
    ----------
    sensor : {"gps", "baro", "mag", "imu", "gyro", "accel"}
        The sensor ("imu": gyro and accelerometer; a bias needs "gyro" or "accel", their units
        differ). The IMU drives the estimator's propagation: it cannot drop out.
    start, end : float
        s, ``0 <= start < end``.
    kind : {"dropout", "bias", "stuck", "noise"}
        ``dropout``: no sample; ``stuck``: its last sample before ``start``, repeated;
        ``bias``: ``value`` added; ``noise``: its white noise times ``value``.
    value : float, tuple of 3 floats or None
        ``bias``: the sensor's units (GPS position m, barometer m, magnetometer uT, gyro rad/s,
        accelerometer m/s^2), a 3-vector or a scalar (every axis; the barometer: a scalar);
        ``noise``: the multiplier, >= 0. None (required absent) for dropout and stuck.
    """

    sensor: str
    start: float
    end: float
    kind: str
    value: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.sensor not in FAULT_SENSORS:
            raise InputError(f"sensor fault 'sensor' must be one of {', '.join(FAULT_SENSORS)}, "
                             f"got {self.sensor!r}")
        if self.kind not in SENSOR_FAULT_KINDS:
            raise InputError(f"sensor fault 'kind' must be one of "
                             f"{', '.join(SENSOR_FAULT_KINDS)}, got {self.kind!r}")
        for name in ("start", "end"):
            v = getattr(self, name)
            if not _number(v) or v < 0:
                raise InputError(f"sensor fault {name!r} must be a finite number >= 0 s, "
                                 f"got {v!r}")
            object.__setattr__(self, name, float(v))
        if not self.end > self.start:
            raise InputError(f"sensor fault 'end' ({self.end:g} s) must be after 'start' "
                             f"({self.start:g} s)")
        v = self.value
        if self.kind in ("dropout", "stuck"):
            if v is not None:
                raise InputError(f"sensor fault 'value' does not apply to kind = "
                                 f"{self.kind!r} (remove it), got {v!r}")
            if self.kind == "dropout" and self.sensor in ("imu", "gyro", "accel"):
                raise InputError(f"sensor fault 'kind' = 'dropout' does not apply to sensor = "
                                 f"{self.sensor!r}: the IMU drives the estimator's propagation "
                                 "(use 'stuck')")
            return
        if v is None:
            raise InputError(f"sensor fault 'value' is required for kind = {self.kind!r} ("
                             + ("the multiplier of the noise" if self.kind == "noise" else
                                "the bias, in the sensor's units") + ")")
        if self.kind == "noise":
            if isinstance(v, tuple) or not _number(v) or v < 0:
                raise InputError(f"sensor fault 'value' of kind = 'noise' must be a number "
                                 f">= 0 (the noise's multiplier), got {v!r}")
            object.__setattr__(self, "value", float(v))
            return
        if self.sensor == "imu":
            raise InputError("sensor fault 'sensor' = 'imu' with kind = 'bias': give 'gyro' "
                             "(rad/s) or 'accel' (m/s^2), their units differ")
        if _number(v):
            if self.sensor == "baro":
                object.__setattr__(self, "value", float(v))  # type: ignore[arg-type]
                return
            v = (v, v, v)
        elif self.sensor == "baro":
            raise InputError(f"sensor fault 'value' of a baro bias must be a number (m), got "
                             f"{v!r}")
        if isinstance(v, str) or not isinstance(v, Sequence) or len(v) != 3 \
                or not all(_number(x) for x in v):
            raise InputError(f"sensor fault 'value' of a {self.sensor} bias must be a number or "
                             f"3 numbers ({BIAS_UNITS[self.sensor]}), got {v!r}")
        object.__setattr__(self, "value", tuple(float(x) for x in v))

    @property
    def time(self) -> float:
        """The start (the time :func:`fault_note` counts from)."""
        return self.start

    def parts(self) -> tuple[str, ...]:
        """The sensors it acts on ("imu": gyro and accel)."""
        return ("gyro", "accel") if self.sensor == "imu" else (self.sensor,)

    def bias(self) -> tuple[float, float, float]:
        """The bias as 3 numbers (the barometer's in the first)."""
        v = self.value
        if self.kind != "bias" or v is None:
            return (0.0, 0.0, 0.0)
        if isinstance(v, tuple):
            return (v[0], v[1], v[2])
        return (float(v), 0.0, 0.0)

    def describe(self) -> str:
        """``gps dropped out`` / ``baro biased by +2 m`` (the words of the outcome)."""
        s = self.sensor
        if self.kind == "dropout":
            return f"{s} dropped out"
        if self.kind == "stuck":
            return f"{s} stuck"
        if self.kind == "noise":
            return f"{s} noise x{self.value:g}"
        v = self.value
        txt = f"{v:+g}" if not isinstance(v, tuple) else "[" + ", ".join(
            f"{x:+g}" for x in v) + "]"
        return f"{s} biased by {txt} {BIAS_UNITS[s]}"


def check_sensor_faults(faults: Any, sensors: Any) -> tuple[SensorFault, ...]:
    """A checked tuple of sensor faults (at most :data:`MAX_SENSOR_FAULTS`) on sensors that
    ``sensors`` (a :class:`quadlab.sensors.Sensors`) has.
    """
    out = _checked(faults, SensorFault, "sensor faults", MAX_SENSOR_FAULTS, "sensor faults")
    for j, f in enumerate(out):
        need = "imu" if f.sensor in ("imu", "gyro", "accel") else f.sensor
        if getattr(sensors, need) is None:
            raise InputError(f"faults.sensor.{j}: sensor fault 'sensor' = {f.sensor!r} needs "
                             f"[sensors] {need} (the scenario has no {need})")
    return out


def run_faults(disturbances: Any, estimation: Any = None) -> tuple[Any, ...]:
    """The faults an outcome names: the rotor faults of ``disturbances``, then the sensor faults
    of ``estimation`` (a :class:`quadlab.estimation.Estimation` or None).
    """
    rotor = tuple(getattr(disturbances, "rotor_faults", ()))
    if estimation is None:
        return rotor
    return rotor + tuple(estimation.sensors.faults)
