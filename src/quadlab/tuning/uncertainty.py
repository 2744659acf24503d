"""The standard uncertainty set of tuned gains, and how they fly on it.

Gains tuned on the model they are tuned on can still fail on a real vehicle: real motors
lag (20-50 ms), a flight controller adds a sample of delay, the mass and the inertia are
known to 20 %. :class:`Uncertainty` is that set, one deviation at a time from the
nominal plant, each case flown on the nonlinear plant (quaternion attitude) through the
rotor layer (the rotors' speed limits, the motor lag), the controller keeping its nominal
model (the hover feed-forward ``m g``):

* ``nominal``: the vehicle as it is, through the rotor layer;
* ``motor lag T ms`` for each of ``motor_lags`` (default 10, 20, 40 ms);
* ``delay +d``: ``extra_delay`` more control periods of delay (default 1);
* ``mass, inertia +X %`` and ``-X %`` (``mass_inertia``, default 20 %): ``m``, ``Ixx``,
  ``Iyy``, ``Izz`` scaled together.

:func:`robustness_table` flies each loop's step experiment on every case (one batch per
loop) and gives, per case and loop, the status, the overshoot, the 2 % settling time and
whether every rotor stayed within its range; :func:`table_ok` checks the limits
(``quadlab tune`` prints the table and writes it beside the gains file).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..controllers.cascade import CascadeGains
from ..simulation import BatchMember, SimConfig, simulate_batch
from ..vehicle import Vehicle

if TYPE_CHECKING:
    from .optimize import LoopExperiment

__all__ = ["Uncertainty", "UncertainCase", "robustness_table", "table_ok", "format_table",
           "table_toml", "STANDARD"]


@dataclass(frozen=True)
class UncertainCase:
    """One plant of the set: the vehicle flown, its extra delay, the controller's model."""

    name: str
    vehicle: Vehicle
    extra_delay: int = 0


@dataclass(frozen=True)
class Uncertainty:
    """The uncertainty set (module docstring); the defaults are the standard set.

    Attributes
    ----------
    motor_lags : tuple of float
        Motor time constants flown, s (each > 0; the nominal case has the vehicle's own).
    extra_delay : int
        Extra control periods of delay (0: no delay case).
    mass_inertia : float
        Relative deviation of the mass and inertia, flown as ``+X`` and ``-X`` (0: none).
    max_overshoot : float
        Overshoot limit of every loop on every case, percent.
    """

    motor_lags: tuple[float, ...] = (0.01, 0.02, 0.04)
    extra_delay: int = 1
    mass_inertia: float = 0.2
    max_overshoot: float = 15.0

    def __post_init__(self) -> None:
        lags = tuple(self.motor_lags)
        object.__setattr__(self, "motor_lags", lags)
        for lag in lags:
            if isinstance(lag, bool) or not isinstance(lag, (int, float)) \
                    or not (math.isfinite(lag) and 0 < lag <= 1.0):
                raise ValueError(f"uncertainty motor_lags: each lag must be within (0, 1] s, "
                                 f"got {lag!r}")
        if isinstance(self.extra_delay, bool) or not isinstance(self.extra_delay, int) \
                or not 0 <= self.extra_delay <= 100:
            raise ValueError(f"uncertainty extra_delay must be a whole number of control "
                             f"periods within 0..100, got {self.extra_delay!r}")
        mi = self.mass_inertia
        if isinstance(mi, bool) or not isinstance(mi, (int, float)) \
                or not (math.isfinite(mi) and 0 <= mi < 1):
            raise ValueError(f"uncertainty mass_inertia must be a fraction within [0, 1), "
                             f"got {mi!r}")
        mo = self.max_overshoot
        if isinstance(mo, bool) or not isinstance(mo, (int, float)) \
                or not (math.isfinite(mo) and mo >= 0):
            raise ValueError(f"uncertainty max_overshoot must be a percentage >= 0, got {mo!r}")

    @classmethod
    def parse(cls, text: str) -> Uncertainty:
        """From ``"lag=10,20,40;delay=1;mass=20;overshoot=15"`` (lags in ms, mass and
        overshoot in percent; omitted keys keep the standard values; ``none`` for no
        deviation at all).
        """
        text = text.strip()
        if text.lower() == "none":
            return cls((), 0, 0.0)
        out: dict[str, Any] = {}
        keys = {"lag": "motor_lags", "delay": "extra_delay", "mass": "mass_inertia",
                "overshoot": "max_overshoot"}
        for part in filter(None, (p.strip() for p in text.split(";"))):
            key, sep, value = part.partition("=")
            key = key.strip()
            if not sep or key not in keys:
                raise ValueError(f"uncertainty: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(keys)}, got {part!r}")
            try:
                if key == "lag":
                    vals = [v.strip() for v in value.split(",") if v.strip()]
                    out["motor_lags"] = tuple(float(v) / 1000.0 for v in vals
                                              if v.lower() != "none")
                elif key == "delay":
                    out["extra_delay"] = int(value)
                elif key == "mass":
                    out["mass_inertia"] = float(value) / 100.0
                else:
                    out["max_overshoot"] = float(value)
            except ValueError:
                raise ValueError(f"uncertainty {key}: not a number: {value!r}") from None
        return cls(**out)

    def describe(self) -> str:
        """The set in one line."""
        parts = ["nominal"]
        if self.motor_lags:
            parts.append("motor lag " + ", ".join(f"{1000 * t:g}" for t in self.motor_lags)
                         + " ms")
        if self.extra_delay:
            parts.append(f"delay +{self.extra_delay} control period(s)")
        if self.mass_inertia:
            parts.append(f"mass and inertia +-{100 * self.mass_inertia:g} %")
        return ("; ".join(parts) + f" (rotor layer, nonlinear plant; every loop completed, "
                f"overshoot <= {self.max_overshoot:g} %)")

    def cases(self, vehicle: Vehicle) -> list[UncertainCase]:
        """The plants of the set for the nominal ``vehicle``."""
        out = [UncertainCase("nominal", vehicle)]
        for lag in self.motor_lags:
            out.append(UncertainCase(f"motor lag {1000 * lag:g} ms",
                                     vehicle.replace(motor_tau=float(lag))))
        if self.extra_delay:
            out.append(UncertainCase(f"delay +{self.extra_delay}", vehicle, self.extra_delay))
        if self.mass_inertia:
            for sign in (1.0, -1.0):
                s = 1.0 + sign * self.mass_inertia
                out.append(UncertainCase(
                    f"mass, inertia {'+' if sign > 0 else '-'}{100 * self.mass_inertia:g} %",
                    vehicle.replace(m=vehicle.m * s, Ixx=vehicle.Ixx * s, Iyy=vehicle.Iyy * s,
                                    Izz=vehicle.Izz * s)))
        return out


    @property
    def empty(self) -> bool:
        """True if the set has the nominal case only."""
        return not (self.motor_lags or self.extra_delay or self.mass_inertia)

    def search_cases(self, vehicle: Vehicle) -> list[UncertainCase]:
        """The cases the tuner's search flies beside the nominal plant: the extreme of each
        deviation (the largest motor lag, the extra delay, the mass and inertia + and -);
        the table (:func:`robustness_table`) flies every case.
        """
        out = [c for c in self.cases(vehicle)[1:] if not c.name.startswith("motor lag")]
        if self.motor_lags:
            lag = max(self.motor_lags)
            out.insert(0, UncertainCase(f"motor lag {1000 * lag:g} ms",
                                        vehicle.replace(motor_tau=float(lag))))
        return out

    def config(self, config: SimConfig) -> SimConfig:
        """The simulation settings of the cases: ``config`` through the rotor layer, each
        case's vehicle's own motor lag.
        """
        return replace(config, actuators="rotors", motor_tau=None)


#: The standard set: motor lag 10, 20, 40 ms, one extra control period, mass and inertia
#: +-20 %, each loop within 15 % overshoot.
STANDARD = Uncertainty()


def robustness_table(vehicle: Vehicle, frame: str, gains: CascadeGains | Any,
                     experiments: Mapping[str, LoopExperiment],
                     uncertainty: Uncertainty = STANDARD) -> list[dict[str, Any]]:
    """Each loop's step experiment flown on every case of ``uncertainty``: one row per case
    and loop with ``case``, ``loop`` (the key of ``experiments``), ``status``, ``completed``,
    ``overshoot_pct``, ``settling_time_2pct`` (s; NaN: not settled), ``within_rotor_limits``
    and ``ok`` (completed, settled, overshoot within the set's limit).

    ``gains``: the PID cascade's gains, or a built-in controller with a compiled kernel
    (``simulate_batch``'s members), designed for the nominal ``vehicle``; the metrics of a
    row are those of the experiment's loop ``exp.loop``. Experiments that share their
    references, initial state, settings and disturbances (a controller that follows several
    stepped channels in one flight) are flown once.
    """
    cases = uncertainty.cases(vehicle)
    rows = []
    flown: dict[tuple[int, ...], Any] = {}
    for loop, exp in experiments.items():
        key = tuple(id(v) for v in (exp.references, exp.x0, exp.config, exp.disturbances))
        if key not in flown:
            config = uncertainty.config(exp.config)
            members = []
            for case in cases:
                dist = exp.disturbances
                if case.extra_delay:
                    dist = replace(dist, control_delay=dist.control_delay + case.extra_delay)
                members.append(BatchMember(case.vehicle, gains, exp.references, exp.x0, dist,
                                           vehicle))
            flown[key] = simulate_batch(members, frame=frame, config=config)
        res = flown[key]
        names = res.status_names()
        done = res.completed
        for k, case in enumerate(cases):
            mets = res.metrics[exp.loop]
            over = float(mets["overshoot_pct"][k])
            settle = float(mets["settling_time_2pct"][k])
            within = bool(res.saturation_fraction[k] == 0.0)
            completed = bool(done[k])
            ok = (completed and math.isfinite(settle)
                  and not over > uncertainty.max_overshoot)
            rows.append({"case": case.name, "loop": loop, "status": names[k],
                         "completed": completed,
                         "overshoot_pct": over if completed else math.nan,
                         "settling_time_2pct": settle if completed else math.nan,
                         "within_rotor_limits": within, "ok": ok})
    return rows


def table_ok(rows: Sequence[Mapping[str, Any]]) -> bool:
    """True if every row of :func:`robustness_table` is within the set's limits."""
    return all(r["ok"] for r in rows)


def _cell(r: Mapping[str, Any]) -> str:
    if not r["completed"]:
        return f"LOST ({r['status']})"
    over, settle = r["overshoot_pct"], r["settling_time_2pct"]
    s = f"{over:.1f} %, " + (f"{settle:.2f} s" if math.isfinite(settle) else "not settled")
    if not r["within_rotor_limits"]:
        s += ", rotors beyond"
    return s + ("" if r["ok"] else " FAIL")


def format_table(rows: Sequence[Mapping[str, Any]], uncertainty: Uncertainty = STANDARD,
                 title: str = "robustness of the tuned gains") -> str:
    """The table as text: one line per case, one column per loop (overshoot, settling)."""
    loops = list(dict.fromkeys(r["loop"] for r in rows))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    cell = {(r["case"], r["loop"]): _cell(r) for r in rows}
    width = max([len(c) for c in cases] + [4])
    cols = [max([len(lp)] + [len(cell[c, lp]) for c in cases]) for lp in loops]
    lines = [f"{title}: {uncertainty.describe()}",
             "  " + "case".ljust(width) + "  " + "  ".join(lp.ljust(w) for lp, w in
                                                        zip(loops, cols))]
    for c in cases:
        lines.append("  " + c.ljust(width) + "  "
                     + "  ".join(cell[c, lp].ljust(w) for lp, w in zip(loops, cols)))
    lines.append("  every case within the limits" if table_ok(rows)
                 else "  NOT ROBUST: " + ", ".join(f"{r['case']} / {r['loop']}"
                                                   for r in rows if not r["ok"]))
    return "\n".join(lines)


def table_toml(rows: Sequence[Mapping[str, Any]], uncertainty: Uncertainty = STANDARD) -> str:
    """The table as TOML (``[[case]]`` rows; NaN as the string "nan")."""
    from ..config.gains import toml_number

    out = [f"# {uncertainty.describe()}",
           f"all_ok = {'true' if table_ok(rows) else 'false'}",
           f"motor_lags_s = [{', '.join(toml_number(t) for t in uncertainty.motor_lags)}]",
           f"extra_delay = {uncertainty.extra_delay}",
           f"mass_inertia = {toml_number(uncertainty.mass_inertia)}",
           f"max_overshoot_pct = {toml_number(uncertainty.max_overshoot)}"]
    for r in rows:
        out += ["", "[[case]]", f'name = "{r["case"]}"', f'loop = "{r["loop"]}"',
                f'status = "{r["status"]}"',
                f"ok = {'true' if r['ok'] else 'false'}"]
        for key in ("overshoot_pct", "settling_time_2pct"):
            v = r[key]
            out.append(f"{key} = " + (toml_number(v) if np.isfinite(v) else '"nan"'))
        out.append(f"within_rotor_limits = {'true' if r['within_rotor_limits'] else 'false'}")
    return "\n".join(out) + "\n"
