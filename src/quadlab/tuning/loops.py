"""The quadrotor's SISO loops as objects to tune: plants, experiments, reports.

Each attitude/altitude loop of the hover linearisation is a double integrator
``k / s^2`` with ``k = sigma/m`` (z), ``l/Ixx`` (roll), ``l/Iyy`` (pitch),
``1/Izz`` (yaw). A single-axis step from hover keeps the other axes at rest, where
the nonlinear model is exactly that double integrator, so the analytic results
and the simulated experiments on the nonlinear model agree (the tests check it).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..controllers.base import LOOP_TABLE
from ..controllers.cascade import CascadeGains, CascadePID
from ..controllers.pid import PIDGains, pid_polynomials, pid_transfer_function
from ..linear import loop_gain
from ..simulation import ReferenceSchedule, SimConfig, SimResult, simulate_loop
from ..vehicle import Vehicle
from .zn import (
    NoUltimatePoint,
    UltimatePoint,
    apply_rule,
    combine_with_rate_loop,
    double_integrator_plant,
    rate_loop_plant,
    relay_experiment,
    ultimate_point,
    ultimate_point_by_simulation,
)

__all__ = [
    "TUNABLE_LOOPS",
    "loop_gain",
    "LoopController",
    "ZNResult",
    "zn_tune",
    "loop_margins",
    "DEFAULT_STEP",
]

#: The loops that drive an input directly (z, roll, pitch, yaw): rows of the one loop table.
TUNABLE_LOOPS = {name: lp for name, lp in LOOP_TABLE.items() if lp.command is not None}
#: Step size used to excite each loop (m or rad), as in the thesis's experiments.
DEFAULT_STEP = {"z": 1.0, "roll": 0.1, "pitch": 0.1, "yaw": 0.1}


class LoopController:
    """The cascade on every loop but one, whose command comes from ``law``.

    ``law(e, dy) -> u`` gets the loop's error and the backward difference of its
    measurement divided by ``h``; its output replaces the loop's command (plus
    ``m g`` for z). A :class:`~quadlab.controllers.base.Controller`.
    """

    def __init__(self, base: CascadeGains, vehicle: Vehicle, frame: str, loop: str,
                 law: Callable[[float, float], float]) -> None:
        self.inner = CascadePID(base, vehicle, frame)
        self.loop = loop
        self.law = law
        row = TUNABLE_LOOPS[loop]
        self.col, self.inp, self.ref_index = row.state, row.command, row.reference
        self.h = base.h
        self.hover = vehicle.m * vehicle.g
        self.prev = 0.0
        self.attitude_reference = self.inner.attitude_reference

    def reset(self) -> None:
        """Back to rest."""
        self.inner.reset()
        self.prev = 0.0

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """The cascade's command with the tuned loop's channel replaced."""
        u = self.inner.step(t, x, reference)
        y = x[self.col]
        dy = (y - self.prev) / self.h if t > 0 else 0.0
        self.prev = y
        v = self.law(reference[self.ref_index] - y, dy)
        u[self.inp] = v + (self.hover if self.loop == "z" else 0.0)
        return u


@dataclass(frozen=True)
class ZNResult:
    """Outcome of Ziegler-Nichols tuning of one loop."""

    loop: str
    gains: PIDGains
    point: UltimatePoint
    kv: float
    rule: str
    explanation: str


def _excite(loop: str) -> ReferenceSchedule:
    """A small step (0.01 m or rad) that starts the oscillation."""
    return ReferenceSchedule(steps={TUNABLE_LOOPS[loop].channel: [(0.0, 0.01)]})


def zn_tune(
    vehicle: Vehicle,
    loop: str,
    base: CascadeGains,
    *,
    frame: str = "ENU",
    rule: str = "zn-classic",
    method: str = "analytic",
    rate_bandwidth: float = 10.0,
    relay_amplitude: float | None = None,
) -> ZNResult:
    """Ziegler-Nichols tuning of one quadrotor loop, the way that works.

    The bare loop is a double integrator, which has no usable ultimate point
    (:class:`~quadlab.tuning.zn.NoUltimatePoint` explains why). So an inner rate loop
    ``u = v - kv y'`` is closed first with ``kv = rate_bandwidth / |k|`` (its pole at
    ``-rate_bandwidth`` rad/s), the ultimate point of the outer loop is found
    (``method``: "analytic", "simulation" on the nonlinear model, or "relay"), the rule
    is applied to it and the result folded into one PID (:func:`combine_with_rate_loop`).
    """
    k = loop_gain(vehicle, loop, frame)
    sign = math.copysign(1.0, k)
    h = base.h
    options = {o: getattr(base.loop(loop), o) for o in ("n", "integrator", "filter_method",
                                                        "anti_windup")}
    options["h"] = h
    if options["n"] is not None and abs(options["n"] * h - 1.0) > 1e-12:
        warnings.warn(
            "the rate-loop design assumes the derivative is the backward difference "
            "(filter n = 1/h); with another n the implemented loop differs slightly",
            stacklevel=2,
        )
    if not rate_bandwidth > 0:
        raise ValueError(f"rate_bandwidth must be > 0 rad/s, got {rate_bandwidth!r}")
    kv = rate_bandwidth / abs(k)
    if method == "analytic":
        point = ultimate_point(rate_loop_plant(abs(k), kv, h))
    elif method == "simulation":
        def respond(kp: float) -> tuple[np.ndarray, np.ndarray, bool]:
            res = _run_law(vehicle, base, frame, loop,
                           lambda e, dy: sign * (kp * e - kv * dy), 2.0)
            return res.t, res.x[:, TUNABLE_LOOPS[loop].state], res.ok

        guess = ultimate_point(rate_loop_plant(abs(k), kv, h)).ku
        point = ultimate_point_by_simulation(respond, guess / 10, guess * 10)
    elif method == "relay":
        d = relay_amplitude if relay_amplitude is not None else 0.01 * abs(1.0 / k) * 10

        def run_relay(amp: float) -> tuple[np.ndarray, np.ndarray]:
            res = _run_law(vehicle, base, frame, loop,
                           lambda e, dy: sign * (amp * math.copysign(1.0, e) - kv * dy), 4.0)
            return res.t, res.x[:, TUNABLE_LOOPS[loop].state]

        point = relay_experiment(run_relay, d)
    else:
        raise ValueError(f"unknown method {method!r}; use analytic, simulation or relay")
    outer = apply_rule(rule, point, **options)
    gains = combine_with_rate_loop(outer, kv)
    if sign < 0:
        gains = gains.with_gains(-gains.kp, -gains.ki, -gains.kd)
    explanation = (
        f"{loop}: the bare loop {abs(k):.4g}/s^2 has no ultimate point (sampled double "
        f"integrator: unstable for every P gain). Inner rate loop kv = {kv:.4g} "
        f"(pole at -{rate_bandwidth:g} rad/s); outer loop Ku = {point.ku:.4g}, "
        f"Pu = {point.pu:.4g} s ({point.method}); rule {rule}."
    )
    return ZNResult(loop, gains, point, kv, rule, explanation)


def bare_loop_diagnosis(vehicle: Vehicle, loop: str, frame: str, h: float) -> str:
    """Why the ultimate-gain method fails on the bare loop, continuous and sampled."""
    k = abs(loop_gain(vehicle, loop, frame))
    lines = []
    for label, plant in (("continuous", double_integrator_plant(k)),
                         (f"sampled (h = {h:g} s)", double_integrator_plant(k, h))):
        try:
            ultimate_point(plant)
            lines.append(f"{label}: has an ultimate point")
        except NoUltimatePoint as exc:
            lines.append(f"{label}: {exc}")
    return "\n".join(lines)


def _run_law(vehicle: Vehicle, base: CascadeGains, frame: str, loop: str,
             law: Callable[[float, float], float], duration: float) -> SimResult:
    ctrl = LoopController(base, vehicle, frame, loop, law)
    return simulate_loop(vehicle, ctrl, _excite(loop), frame=frame,
                         config=SimConfig(duration=duration, control_hz=1.0 / base.h,
                                          max_rate=1e4, max_speed=1e4),
                         name=f"{loop}-experiment")


def sampled_loop_poles(vehicle: Vehicle, loop: str, gains: PIDGains, frame: str = "ENU"
                       ) -> np.ndarray:
    """Closed-loop poles (z-plane) of the PID on the ZOH-sampled hover plant ``k/s^2``.

    ``G(z) = k h^2 (z + 1) / (2 (z - 1)^2)``; the poles are the roots of
    ``den_C den_G + num_C num_G``. Cheap (no python-control objects).
    """
    k = loop_gain(vehicle, loop, frame)
    h = gains.h
    num_c, den_c = pid_polynomials(gains)
    num_g = np.array([k * h * h / 2, k * h * h / 2])
    den_g = np.array([1.0, -2.0, 1.0])
    return np.roots(np.polyadd(np.polymul(den_c, den_g), np.polymul(num_c, num_g)))


def loop_margins(vehicle: Vehicle, loop: str, gains: PIDGains, frame: str = "ENU") -> dict:
    """Gain and phase margins, crossovers and closed-loop poles of one sampled loop.

    The loop is ``C(z) G(z)``: the PID's z-transfer function and the zero-order-hold
    double integrator of the hover linearisation. Margins from python-control
    (``stability_margins``); poles of ``1 + C G``, also as ``s = ln(z)/h``.
    """
    import control

    k = loop_gain(vehicle, loop, frame)
    G = double_integrator_plant(k, gains.h)
    L = pid_transfer_function(gains) * G
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    T = control.feedback(L, 1)
    zpoles = np.asarray(T.poles())
    with np.errstate(divide="ignore"):
        spoles = np.log(zpoles.astype(complex)) / gains.h
    stable = bool(np.all(np.abs(zpoles) < 1.0))

    def clean(v: Any) -> float | None:
        v = float(v)
        return v if math.isfinite(v) else None

    return {
        "loop": loop,
        "gain_margin": clean(gm),
        "gain_margin_db": clean(20 * math.log10(gm)) if gm and math.isfinite(gm) and gm > 0
        else None,
        "phase_margin_deg": clean(pm),
        "phase_crossover_rad_s": clean(wpc),
        "gain_crossover_rad_s": clean(wgc),
        "stable": stable,
        "poles_z": [[float(p.real), float(p.imag)] for p in zpoles],
        "poles_s": [[float(p.real), float(p.imag)] for p in spoles],
    }


__all__ += ["bare_loop_diagnosis", "sampled_loop_poles"]
