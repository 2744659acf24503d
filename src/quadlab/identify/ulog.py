"""PX4 ULog flight logs for :func:`quadlab.identify.vehicle.identify_vehicle` (the ``ulog``
extra: ``pyulog``).

Topics read: the body rates from ``sensor_combined`` (``gyro_rad``, the raw gyro) or else
``vehicle_angular_velocity`` (``xyz``); the specific force from ``sensor_combined``
(``accelerometer_m_s2``) or else ``vehicle_acceleration``; the rotors from, in this order of
preference, ``esc_status`` (``esc[i].esc_rpm``, measured speeds), ``actuator_motors``
(``control[i]``, the allocator's normalised thrust of each rotor in [0, 1]; PX4 inverts its
thrust model ``THR_MDL_FAC`` after it, on the way to the outputs) or ``actuator_outputs``
(PWM: ``u = (pwm - min) / (max - min)`` over the output's ``PWM_MAIN_MINn`` /
``PWM_MAIN_MAXn``, or the global ``PWM_MAIN_MIN`` / ``PWM_MAIN_MAX`` or ``PWM_MIN`` /
``PWM_MAX`` of older firmware, the channel from ``PWM_MAIN_FUNCn``; the thrust share
``(1 - f) u + f u^2``, ``f = THR_MDL_FAC``, 0 when absent). From commands the thrust is known
up to each rotor's full thrust ``T_max = b w_max^2``: the speeds are taken as
``w_max sqrt(share)`` with the base vehicle's ``w_max``, held between the commands' samples
and passed through the base vehicle's motor lag (``motor_tau``, not identifiable without
measured speeds); the fit then identifies ``T_max``, and ``b`` for that ``w_max``. PX4's body
frame is FRD. The motor order is the
airframe's: from the control-allocation parameters ``CA_ROTORi_PX``, ``CA_ROTORi_PY`` (the
rotor's position, FRD) and the sign of ``CA_ROTORi_KM`` (positive: counter-clockwise seen
from above), each PX4 rotor is matched to the quadlab motor at its azimuth with its spin;
without those parameters, PX4's quad-x order (1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW) is taken for an "x" base vehicle. Every signal is
interpolated onto the gyro's timestamps (uniform after resampling at the gyro's median
rate).

A log is refused, with a message naming what it lacks, when a topic is missing, when none
of the rotor topics is logged fast enough for the torques (:data:`MIN_SPEED_RATE`), when
PWM outputs come without their range parameters, when commands come with a base vehicle
without ``w_max``, or when the airframe's rotors do not match the base vehicle's layout and
spins.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..vehicle import Vehicle
from . import IdentificationError
from .vehicle import VehicleLog, check_speeds

__all__ = ["read_ulog", "MIN_SPEED_RATE", "pwm_range", "pwm_thrust"]

#: The slowest rotor-speed log usable, Hz: the torques change at the control loop's pace.
MIN_SPEED_RATE = 50.0


def _topic(ulog: Any, name: str) -> Any:
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d
    return None


def _rate(t: NDArray) -> float:
    return 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 0.0


def motor_order(params: dict, base: Vehicle, source: str) -> tuple[list[int], str]:
    """The PX4 rotor index (0-based) of each quadlab motor, and how it was found."""
    from ..mixer import SPIN, px4_airframe_motors, rotor_positions

    keys = [f"CA_ROTOR{i}_{c}" for i in range(4) for c in ("PX", "PY", "KM")]
    if all(k in params for k in keys):
        count = int(params.get("CA_ROTOR_COUNT", 4))
        if count != 4:
            raise IdentificationError(f"{source}: the airframe has {count} rotors "
                                      "(CA_ROTOR_COUNT); quadlab identifies quadrotors")
        pos = rotor_positions(base)
        az_q = np.arctan2(pos[:, 1], pos[:, 0])
        order = []
        for k in range(4):
            best = None
            for i in range(4):
                px, py = params[f"CA_ROTOR{i}_PX"], -params[f"CA_ROTOR{i}_PY"]  # FRD -> FLU
                diff = abs(math.remainder(math.atan2(py, px) - az_q[k], 2 * math.pi))
                if best is None or diff < best[0]:
                    best = (diff, i)
            assert best is not None
            diff, i = best
            spin = 1 if params[f"CA_ROTOR{i}_KM"] > 0 else -1
            if diff > math.radians(20) or spin != SPIN[k]:
                raise IdentificationError(
                    f"{source}: the airframe's rotors (CA_ROTORi_PX/PY/KM) do not match the "
                    f"base vehicle's {base.layout!r} layout: quadlab motor {k + 1} has no PX4 "
                    "rotor at its azimuth with its spin; give a base vehicle of the airframe's "
                    "layout")
            order.append(i)
        arms = [math.hypot(params[f"CA_ROTOR{i}_PX"], params[f"CA_ROTOR{i}_PY"])
                for i in order]
        how = ("from CA_ROTORi_PX/PY/KM: quadlab motors 1..4 are PX4 rotors "
               f"{', '.join(str(i + 1) for i in order)} (arms {', '.join(f'{a:.3g}' for a in arms)}"
               f" m; the base vehicle's l = {base.l:.3g} m)")
        return order, how
    if base.layout != "x":
        raise IdentificationError(f"{source}: no CA_ROTORi parameters, and PX4's default "
                                  "quad-x order needs an 'x' base vehicle")
    outputs = px4_airframe_motors(base, "px4-quad-x")  # the quadlab motor of each PX4 output
    order = [outputs.index(k) for k in range(4)]
    return order, ("PX4 quad-x order (no CA_ROTORi parameters): quadlab motors 1..4 are PX4 "
                   f"motors {', '.join(str(i + 1) for i in order)}")


def read_ulog(path: str | Path, base: Vehicle) -> VehicleLog:
    """Read a PX4 ULog into a :class:`VehicleLog` (FRD body, quadlab's motor numbering).

    Raises
    ------
    IdentificationError
        pyulog missing, a file that is not a ULog, or a log that lacks what the fit needs
        (the message names it).
    """
    try:
        from pyulog import ULog  # type: ignore[import-untyped,import-not-found,unused-ignore]
    except ImportError:
        from .._extras import install_hint

        raise IdentificationError(f"reading a PX4 ULog needs pyulog: {install_hint('ulog')}"
                                  ) from None
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise IdentificationError(f"log file not found: {path}")
    try:
        ulog = ULog(str(path))
    except Exception as exc:  # pyulog raises bare exceptions on a corrupt file
        raise IdentificationError(f"{source}: not a readable ULog file ({exc})") from None
    notes = []
    sc = _topic(ulog, "sensor_combined")
    if sc is not None:
        t = sc.data["timestamp"] * 1e-6
        omega = np.column_stack([sc.data[f"gyro_rad[{i}]"] for i in range(3)])
        t_acc = t + sc.data["accelerometer_timestamp_relative"] * 1e-6
        acc = np.column_stack([sc.data[f"accelerometer_m_s2[{i}]"] for i in range(3)])
        notes.append(f"rates and specific force: sensor_combined ({_rate(t):.4g} Hz)")
    else:
        av, va = _topic(ulog, "vehicle_angular_velocity"), _topic(ulog, "vehicle_acceleration")
        missing = [n for n, d in (("vehicle_angular_velocity", av),
                                  ("vehicle_acceleration", va)) if d is None]
        if missing:
            raise IdentificationError(f"{source}: lacks sensor_combined and "
                                      f"{' and '.join(missing)}: no body rates or specific "
                                      "force to fit")
        t = av.data["timestamp_sample"] * 1e-6
        omega = np.column_stack([av.data[f"xyz[{i}]"] for i in range(3)])
        t_acc = va.data["timestamp_sample"] * 1e-6
        acc = np.column_stack([va.data[f"xyz[{i}]"] for i in range(3)])
        notes.append("rates: vehicle_angular_velocity; specific force: vehicle_acceleration")
    params = ulog.initial_parameters
    order, how = motor_order(params, base, source)
    notes.append(f"motor order: {how}")
    t_w, w, kind, names = _rotor_signal(ulog, params, order, base, source, notes)
    if kind != "speeds" and not math.isfinite(base.w_max):
        raise IdentificationError(
            f"{source}: the log gives motor commands ({names[0].split('.')[0]}), not rotor "
            "speeds: their thrust is known up to the full thrust b w_max^2, and the base "
            "vehicle has no w_max (inf); give the base vehicle the rotors' top speed w_max")
    # one uniform grid at the gyro's rate over the span every signal covers, airborne
    lo = max(t[0], t_acc[0], t_w[0])
    hi = min(t[-1], t_acc[-1], t_w[-1])
    land = _topic(ulog, "vehicle_land_detected")
    if land is not None:
        lo, hi = _airborne(land.data["timestamp"] * 1e-6, land.data["landed"], lo, hi, source)
        notes.append(f"airborne span (vehicle_land_detected): {lo - t[0]:.4g}..{hi - t[0]:.4g} s "
                     "of the log")
    else:
        notes.append("no vehicle_land_detected: the whole log is taken as airborne")
    dt = 1.0 / _rate(t)
    grid = np.arange(lo, hi, dt)
    if grid.size < 2:
        raise IdentificationError(f"{source}: the gyro, accelerometer and the rotor signal "
                                  "do not overlap in time")

    def on_grid(tt: NDArray, v: NDArray) -> NDArray:
        return np.column_stack([np.interp(grid, tt, v[:, j]) for j in range(v.shape[1])])

    notes.append(f"resampled onto {grid.size} samples at {1 / dt:.4g} Hz")
    if kind == "speeds":
        w_grid = on_grid(t_w, w)
    else:
        w_grid = _lagged_speeds(grid, t_w, w, base, notes)
    w_grid = check_speeds(w_grid, names, source, notes)
    return VehicleLog(grid - grid[0], on_grid(t, omega), on_grid(t_acc, acc), w_grid, None,
                      "FRD", source, tuple(notes), speeds_from_commands=kind != "speeds")


def _too_slow(name: str, rate: float) -> str | None:
    if rate < MIN_SPEED_RATE:
        return f"{name} is logged at {rate:.3g} Hz"
    return None


def _rotor_signal(ulog: Any, params: dict, order: list[int], base: Vehicle, source: str,
                  notes: list[str]) -> tuple[NDArray, NDArray, str, list[str]]:
    """The rotor signal of quadlab motors 1..4: ``(t, values, kind, names)``, ``kind``
    ``"speeds"`` (``esc_status``, rad/s) or ``"thrust"`` (each rotor's share of its full
    thrust, in [0, 1], from ``actuator_motors`` or else ``actuator_outputs``). The first
    usable of the three is taken; none usable is an error naming why each is not.
    """
    why: list[str] = []
    esc = _topic(ulog, "esc_status")
    if esc is not None:
        t_w = esc.data["timestamp"] * 1e-6
        w = np.abs(np.column_stack([esc.data[f"esc[{i}].esc_rpm"] for i in order])
                   * (2 * math.pi / 60))
        slow = _too_slow("esc_status (the rotor speeds)", _rate(t_w))
        if slow:
            why.append(slow)
        elif not np.any(w > 0):
            why.append("esc_status's esc_rpm is zero throughout (no ESC speed telemetry)")
        else:
            notes.append(f"rotor speeds: esc_status ({_rate(t_w):.4g} Hz)")
            return t_w, w, "speeds", [f"esc[{i}].esc_rpm" for i in order]
    else:
        why.append("there is no esc_status (the rotor speeds)")
    found = False
    for name, what in (("actuator_motors", "the allocator's normalised thrusts"),
                       ("actuator_outputs", "the motor outputs")):
        topic = _topic(ulog, name)
        if topic is None:
            continue
        found = True
        t_c = topic.data["timestamp"] * 1e-6
        slow = _too_slow(f"{name} ({what})", _rate(t_c))
        if slow:
            why.append(slow)
            continue
        if name == "actuator_motors":
            rel = np.column_stack([topic.data[f"control[{i}]"] for i in order])
            rel = np.clip(np.nan_to_num(rel, nan=0.0), 0.0, 1.0)  # NaN: a stopped motor
            names = [f"actuator_motors.control[{i}]" for i in order]
            how = ("the allocator's normalised thrust of each rotor, taken as its share of "
                   "the full thrust (PX4 applies THR_MDL_FAC after it, on the way to the "
                   "outputs)")
        else:
            rel, names, how = pwm_thrust(topic.data, params, order, source)
        notes.append(f"motor commands: {name} ({_rate(t_c):.4g} Hz), {how}")
        return t_c, rel, "thrust", names
    if not found:
        why.append("there is no actuator_motors or actuator_outputs (the motor commands)")
    raise IdentificationError(
        f"{source}: no usable rotor speeds or motor commands: {'; '.join(why)}. The fit "
        f"needs esc_status, actuator_motors or actuator_outputs at {MIN_SPEED_RATE:g} Hz or "
        "more (the torques change at the control loop's pace): log them at full rate "
        "(SDLOG_PROFILE: high rate, or a logger topics file)")


#: PX4's output function of motor i (0-based) is MOTOR1_FUNCTION + i (PWM_MAIN_FUNCn).
MOTOR1_FUNCTION = 101


def pwm_range(params: dict, channel: int) -> tuple[float, float] | None:
    """The PWM range (min, max, microseconds) of output ``channel`` (1-based): PX4's
    per-output ``PWM_MAIN_MINn`` / ``PWM_MAIN_MAXn`` (PX4 1.13 and later; -1 in older
    firmware: not set), else the global ``PWM_MAIN_MIN`` / ``PWM_MAIN_MAX``, else the older
    ``PWM_MIN`` / ``PWM_MAX``; None without any.
    """
    out = []
    for end in ("MIN", "MAX"):
        value = None
        for key in (f"PWM_MAIN_{end}{channel}", f"PWM_MAIN_{end}", f"PWM_{end}"):
            v = params.get(key)
            if v is not None and v >= 0:
                value = float(v)
                break
        if value is None:
            return None
        out.append(value)
    return out[0], out[1]


def pwm_thrust(data: dict, params: dict, order: list[int], source: str
               ) -> tuple[NDArray, list[str], str]:
    """Each quadlab motor's share of its full thrust from ``actuator_outputs`` (PWM):
    ``u = (pwm - min) / (max - min)`` on the motor's output channel (``PWM_MAIN_FUNCn`` =
    101 + PX4 motor index; channel n = motor n without those parameters), then PX4's thrust
    model ``(1 - f) u + f u^2``, ``f = THR_MDL_FAC`` (0 when not in the log).
    """
    funcs = {int(v): int(k[len("PWM_MAIN_FUNC"):]) for k, v in params.items()
             if k.startswith("PWM_MAIN_FUNC") and k[len("PWM_MAIN_FUNC"):].isdigit()}
    fac = float(params.get("THR_MDL_FAC", 0.0))
    if not 0.0 <= fac <= 1.0:
        raise IdentificationError(f"{source}: THR_MDL_FAC = {fac:g} is outside [0, 1]")
    cols, names = [], []
    for i in order:
        channel = funcs.get(MOTOR1_FUNCTION + i, i + 1) if funcs else i + 1
        if funcs and MOTOR1_FUNCTION + i not in funcs:
            raise IdentificationError(
                f"{source}: no PWM_MAIN_FUNCn = {MOTOR1_FUNCTION + i} (PX4 motor {i + 1}): "
                "its output channel in actuator_outputs is unknown (a motor on another "
                "output driver: log actuator_motors)")
        rng = pwm_range(params, channel)
        if rng is None:
            raise IdentificationError(
                f"{source}: actuator_outputs needs the PWM range of output {channel} (PX4 "
                f"motor {i + 1}): no PWM_MAIN_MIN{channel}/PWM_MAIN_MAX{channel}, "
                "PWM_MAIN_MIN/PWM_MAIN_MAX or PWM_MIN/PWM_MAX in the log's parameters")
        lo, hi = rng
        if not hi > lo:
            raise IdentificationError(f"{source}: the PWM range of output {channel} is "
                                      f"{lo:g}..{hi:g}: empty")
        name = f"actuator_outputs.output[{channel - 1}]"
        u = np.clip((data[f"output[{channel - 1}]"] - lo) / (hi - lo), 0.0, 1.0)
        cols.append((1.0 - fac) * u + fac * u * u)
        names.append(name)
    what = (f"PWM over each output's range (PWM_MAIN_MINn/MAXn or the global PWM_MAIN_MIN/MAX)"
            f", through PX4's thrust model (1 - f) u + f u^2 with THR_MDL_FAC f = {fac:g}"
            + ("" if "THR_MDL_FAC" in params else " (not in the log: PX4's default)"))
    return np.column_stack(cols), names, what


def _lagged_speeds(grid: NDArray, t_c: NDArray, rel: NDArray, base: Vehicle,
                   notes: list[str]) -> NDArray:
    """The rotor speeds the commands give: each rotor's thrust share ``rel`` held between
    its samples (commands are), the speed ``w_max sqrt(rel)`` of that thrust, through the
    base vehicle's first-order motor lag (exact for a held command).
    """
    idx = np.clip(np.searchsorted(t_c, grid, side="right") - 1, 0, t_c.size - 1)
    w_cmd = base.w_max * np.sqrt(rel[idx])
    tau = base.motor_tau
    if tau > 0:
        dt = float(np.median(np.diff(grid)))
        a = math.exp(-dt / tau)
        w = np.empty_like(w_cmd)
        w[0] = w_cmd[0]
        for k in range(1, grid.size):
            w[k] = w_cmd[k - 1] + a * (w[k - 1] - w_cmd[k - 1])
    else:
        w = w_cmd
    notes.append(
        f"rotor speeds from the commands: w = w_max sqrt(T / T_max), w_max = {base.w_max:.6g} "
        f"rad/s from the base vehicle, through its motor lag (motor_tau = {tau:.4g} s)")
    return w


def _airborne(t: NDArray, landed: NDArray, lo: float, hi: float, source: str
              ) -> tuple[float, float]:
    """The longest span within ``[lo, hi]`` where ``landed`` is 0 (held between samples)."""
    best: tuple[float, float] | None = None
    start = None
    edges = list(zip(t, landed)) + [(hi, 1)]
    for ti, li in edges:
        if not li and start is None:
            start = max(ti, lo)
        elif li and start is not None:
            end = min(ti, hi)
            if end > start and (best is None or end - start > best[1] - best[0]):
                best = (start, end)
            start = None
    if best is None:
        raise IdentificationError(f"{source}: vehicle_land_detected says the vehicle never "
                                  "left the ground while the sensors and the rotor signal "
                                  "were logged: nothing to identify")
    return best
