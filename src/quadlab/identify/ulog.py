"""PX4 ULog flight logs for :func:`quadlab.identify.vehicle.identify_vehicle` (the ``ulog``
extra: ``pyulog``).

Topics read: the body rates from ``sensor_combined`` (``gyro_rad``, the raw gyro) or else
``vehicle_angular_velocity`` (``xyz``); the specific force from ``sensor_combined``
(``accelerometer_m_s2``) or else ``vehicle_acceleration``; the rotor speeds from
``esc_status`` (``esc[i].esc_rpm``). PX4's body frame is FRD. The motor order is the
airframe's: from the control-allocation parameters ``CA_ROTORi_PX``, ``CA_ROTORi_PY`` (the
rotor's position, FRD) and the sign of ``CA_ROTORi_KM`` (positive: counter-clockwise seen
from above), each PX4 rotor is matched to the quadlab motor at its azimuth with its spin;
without those parameters, PX4's quad-x order (1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW) is taken for an "x" base vehicle. Every signal is
interpolated onto the gyro's timestamps (uniform after resampling at the gyro's median
rate).

A log is refused, with a message naming what it lacks, when a topic is missing, when the
rotor speeds are logged too slowly for the torques (below :data:`MIN_SPEED_RATE`), when only
``actuator_outputs`` is there (PWM, which needs the ESC's command-to-speed map: identify it
on a stand with ``quadlab identify motor``), or when the airframe's rotors do not match the
base vehicle's layout and spins.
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

__all__ = ["read_ulog", "MIN_SPEED_RATE", "PX4_QUAD_X"]

#: The slowest rotor-speed log usable, Hz: the torques change at the control loop's pace.
MIN_SPEED_RATE = 50.0
#: PX4 quad-x: quadlab motor k (1..4, "x" layout) is PX4 motor PX4_QUAD_X[k - 1] (1-based).
PX4_QUAD_X = (3, 2, 4, 1)


def _topic(ulog: Any, name: str) -> Any:
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d
    return None


def _rate(t: NDArray) -> float:
    return 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 0.0


def motor_order(params: dict, base: Vehicle, source: str) -> tuple[list[int], str]:
    """The PX4 rotor index (0-based) of each quadlab motor, and how it was found."""
    from ..mixer import SPIN, rotor_positions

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
    return [k - 1 for k in PX4_QUAD_X], ("PX4 quad-x order (no CA_ROTORi parameters): quadlab "
                                         "motors 1..4 are PX4 motors 3, 2, 4, 1")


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
    esc = _topic(ulog, "esc_status")
    if esc is None:
        has_out = _topic(ulog, "actuator_outputs") is not None
        raise IdentificationError(
            f"{source}: lacks esc_status (the rotor speeds)" + (
                "; actuator_outputs holds ESC commands (PWM), which need the ESC's command-to-"
                "speed map and its lag: identify them on a stand (quadlab identify motor) or "
                "log the ESC telemetry (DShot/UAVCAN esc_status)" if has_out else ""))
    order, how = motor_order(ulog.initial_parameters, base, source)
    notes.append(f"motor order: {how}")
    t_w = esc.data["timestamp"] * 1e-6
    rate_w = _rate(t_w)
    if rate_w < MIN_SPEED_RATE:
        raise IdentificationError(
            f"{source}: esc_status (the rotor speeds) is logged at {rate_w:.3g} Hz: the fit "
            f"needs the speeds at {MIN_SPEED_RATE:g} Hz or more (the torques change at the "
            "control loop's pace); log esc_status at full rate (SDLOG_PROFILE: high rate, or "
            "a logger topics file)")
    w = np.column_stack([esc.data[f"esc[{i}].esc_rpm"] for i in order]) * (2 * math.pi / 60)
    w = np.abs(w)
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
        raise IdentificationError(f"{source}: the gyro, accelerometer and esc_status do not "
                                  "overlap in time")

    def on_grid(tt: NDArray, v: NDArray) -> NDArray:
        return np.column_stack([np.interp(grid, tt, v[:, j]) for j in range(v.shape[1])])

    notes.append(f"resampled onto {grid.size} samples at {1 / dt:.4g} Hz")
    w_grid = check_speeds(on_grid(t_w, w), [f"esc[{i}].esc_rpm" for i in order], source, notes)
    return VehicleLog(grid - grid[0], on_grid(t, omega), on_grid(t_acc, acc), w_grid, None,
                      "FRD", source, tuple(notes))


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
                                  "left the ground while the sensors and esc_status were "
                                  "logged: nothing to identify")
    return best
