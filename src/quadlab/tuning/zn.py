"""Ziegler-Nichols tuning done honestly (thesis section 4.3.1.1, Table 4.3).

The ultimate gain ``Ku`` (the proportional gain at which the loop oscillates
steadily) and the ultimate period ``Pu`` are found three ways:

* :func:`ultimate_point` - analytically, from the loop's transfer function:
  a scan of the closed-loop poles over the gain diagnoses the loop (is there an
  ultimate point at all?) and python-control's gain margin and phase-crossover
  frequency give ``Ku = GM`` and ``Pu = 2 pi / w180``;
* :func:`ultimate_point_by_simulation` - experimentally: raise ``Kp`` until the
  response neither decays nor grows, by bisection on the ratio of successive
  peaks;
* :func:`relay_experiment` - the Astrom-Hagglund relay: a relay of amplitude
  ``d`` in the loop makes it oscillate with amplitude ``a``;
  ``Ku ~ 4 d / (pi a)`` (describing function) and ``Pu`` is the period.

The thesis's loops are double integrators (``k / s^2``): under P control the
continuous loop oscillates for **every** gain (no unique ultimate gain) and,
sampled with a zero-order hold (or with any actuator lag), it is unstable for
every positive gain (ultimate gain 0). :class:`NoUltimatePoint` says so in
words. The procedure that works (:func:`rate_loop_plant`): close an inner rate
loop ``u = v - Kv D(z) y`` first, find the ultimate point of the outer loop and
apply the rule to it; :func:`combine_with_rate_loop` folds the result back into
one PID (derivative partly on the error, partly on the measurement).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..controllers.pid import PIDGains
from ..errors import InputError

__all__ = [
    "NoUltimatePoint",
    "UltimatePoint",
    "TuningRule",
    "RULES",
    "ultimate_point",
    "ultimate_point_by_simulation",
    "relay_experiment",
    "apply_rule",
    "double_integrator_plant",
    "rate_loop_plant",
    "combine_with_rate_loop",
    "oscillation_decay",
]


class NoUltimatePoint(InputError):
    """The loop has no finite, positive ultimate gain; the message explains why."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        # "always-oscillates", "never-stable", "always-stable" or "inconclusive"
        self.kind = kind


@dataclass(frozen=True)
class UltimatePoint:
    """Ultimate gain ``ku`` and period ``pu`` (s) of a loop under P control."""

    ku: float
    pu: float
    method: str
    note: str = ""


@dataclass(frozen=True)
class TuningRule:
    """A tuning rule on (Ku, Pu): Kp = kp*Ku, Ti = ti*Pu, Td = td*Pu (None: term absent)."""

    name: str
    kp: float
    ti: float | None
    td: float | None
    source: str


#: The rules quadlab knows, by name.
RULES: dict[str, TuningRule] = {
    r.name: r
    for r in (
        TuningRule("zn-p", 0.5, None, None, "Ziegler and Nichols (1942); thesis Table 4.3"),
        TuningRule("zn-pi", 0.45, 1 / 1.2, None, "Ziegler and Nichols (1942); thesis Table 4.3"),
        TuningRule("zn-classic", 0.6, 0.5, 0.125, "Ziegler and Nichols (1942): Td = Pu/8"),
        TuningRule("zn-thesis", 0.6, 0.5, 0.12,
                   "thesis Table 4.3 as printed (Td = 0.12 Pu; errata 14: classic is Pu/8)"),
        TuningRule("zn-some-overshoot", 1 / 3, 0.5, 1 / 3,
                   "modified Ziegler-Nichols, 'some overshoot' (Seborg, Edgar and Mellichamp)"),
        TuningRule("zn-no-overshoot", 0.2, 0.5, 1 / 3,
                   "modified Ziegler-Nichols, 'no overshoot' (Seborg, Edgar and Mellichamp)"),
        TuningRule("tyreus-luyben-pi", 1 / 3.2, 2.2, None, "Tyreus and Luyben (1992)"),
        TuningRule("tyreus-luyben-pid", 1 / 2.2, 2.2, 1 / 6.3, "Tyreus and Luyben (1992)"),
    )
}


def apply_rule(rule: str | TuningRule, point: UltimatePoint, **pid_options: Any) -> PIDGains:
    """Gains (parallel form) from a rule and an ultimate point.

    The standard form is ``PIDGains.to_standard()`` of the result.
    """
    if isinstance(rule, str):
        if rule not in RULES:
            raise ValueError(f"unknown tuning rule {rule!r}; rules: {', '.join(RULES)}")
        rule = RULES[rule]
    kp = rule.kp * point.ku
    ti = math.inf if rule.ti is None else rule.ti * point.pu
    td = 0.0 if rule.td is None else rule.td * point.pu
    return PIDGains.from_standard(kp, ti, td, **pid_options)


# ----------------------------------------------------------------- analytic
def _tf_parts(L: Any) -> tuple[np.ndarray, np.ndarray, float | None]:
    num = np.atleast_1d(np.squeeze(np.asarray(L.num[0][0], dtype=float)))
    den = np.atleast_1d(np.squeeze(np.asarray(L.den[0][0], dtype=float)))
    dt = L.dt if (L.dt not in (None, 0) and L.dt is not True) else None
    return num, den, dt


def _cl_poles(num: np.ndarray, den: np.ndarray, k: float) -> np.ndarray:
    return np.roots(np.polyadd(den, k * num))


def _stable(poles: np.ndarray, dt: float | None, tol: float = 1e-9) -> int:
    """+1 strictly stable, 0 marginal (on the boundary within tol), -1 unstable."""
    m = np.abs(poles) if dt else poles.real
    limit = 1.0 if dt else 0.0
    worst = float(np.max(m)) if m.size else -np.inf
    if worst < limit - tol:
        return 1
    if worst <= limit + tol:
        return 0
    return -1


def ultimate_point(L: Any, k_min: float = 1e-6, k_max: float = 1e6) -> UltimatePoint:
    """Ultimate gain and period of the loop ``L`` (a SISO ``control.TransferFunction``).

    ``L`` is the loop with unit proportional gain (plant times anything fixed in the
    loop), continuous or discrete. The closed loop ``L K / (1 + L K)`` is scanned over
    ``K`` in ``[k_min, k_max]`` (log grid, then bisection) to diagnose it; ``Ku`` is the
    first gain at which it loses stability, ``Pu = 2 pi / w`` with ``w`` the frequency of
    the poles that cross (continuous: ``|Im p|``; discrete: ``|arg z| / dt``). The value is
    checked against python-control's gain margin where that is defined.

    Raises
    ------
    NoUltimatePoint
        When the loop oscillates for every gain, is unstable for every positive gain,
        or is stable for every gain in the range.
    """
    import control

    num, den, dt = _tf_parts(L)
    ks = np.logspace(math.log10(k_min), math.log10(k_max), 241)
    states = [_stable(_cl_poles(num, den, k), dt) for k in ks]
    if all(s == 0 for s in states):
        raise NoUltimatePoint(
            "the loop oscillates for every gain under P control (closed-loop poles on the "
            "stability boundary for all K): there is no unique ultimate gain. A continuous "
            "double integrator k/s^2 behaves like this. Close an inner rate loop first "
            "(quadlab.tuning.rate_loop_plant) and tune the outer loop.",
            "always-oscillates",
        )
    if all(s <= 0 for s in states):
        raise NoUltimatePoint(
            "the loop is unstable for every positive gain under P control (ultimate gain 0): "
            "a double integrator with sampling or an actuator lag behaves like this, so the "
            "Ziegler-Nichols ultimate-gain method cannot be applied. Close an inner rate loop "
            "first (quadlab.tuning.rate_loop_plant) and tune the outer loop.",
            "never-stable",
        )
    first_stable = next(i for i, s in enumerate(states) if s == 1)
    lost = next((i for i in range(first_stable, len(ks)) if states[i] <= 0), None)
    if lost is None:
        raise NoUltimatePoint(
            f"the loop stays stable for every gain up to {k_max:g} under P control: it never "
            "oscillates, so there is no ultimate point (a plant of relative degree <= 2 without "
            "delay behaves like this); use another tuning method (for example 'optimize')",
            "always-stable",
        )
    lo, hi = ks[lost - 1], ks[lost]
    for _ in range(80):
        mid = math.sqrt(lo * hi)
        if _stable(_cl_poles(num, den, mid), dt) == 1:
            lo = mid
        else:
            hi = mid
    ku = math.sqrt(lo * hi)
    poles = _cl_poles(num, den, ku)
    if dt:
        crit = poles[np.argmax(np.abs(poles))]
        w = abs(np.angle(crit)) / dt
    else:
        crit = poles[np.argmax(poles.real)]
        w = abs(crit.imag)
    if w <= 0:
        raise NoUltimatePoint(
            "the loop loses stability through a real pole (no oscillation) at K = "
            f"{ku:.4g}: there is no ultimate period",
            "always-stable",
        )
    note = ""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, _, wg, _ = control.margin(L)
        if np.isfinite(gm) and abs(gm - ku) > 1e-3 * ku:
            note = f"python-control gain margin {gm:.6g} differs from the pole scan"
    except Exception as exc:  # pragma: no cover - python-control edge cases
        note = f"python-control margin unavailable: {exc}"
    return UltimatePoint(float(ku), float(2 * math.pi / w), "analytic", note)


def double_integrator_plant(gain: float, h: float | None = None) -> Any:
    """``gain / s^2``, or its zero-order-hold discretisation with sample time ``h``."""
    import control

    G = control.tf([gain], [1.0, 0.0, 0.0])
    return control.c2d(G, h, method="zoh") if h else G


def rate_loop_plant(gain: float, kv: float, h: float) -> Any:
    """The outer-loop plant after closing an inner rate loop on ``gain / s^2``.

    Sampled with a zero-order hold (``h``), with ``u = v - kv D(z) y`` and the
    backward-difference derivative ``D(z) = (z - 1) / (h z)`` (what the default PID's
    derivative with ``N h = 1`` computes). Returns ``y / v``.
    """
    import control

    G = double_integrator_plant(gain, h)
    z = control.tf([1.0, 0.0], [1.0], h)
    D = (z - 1) / (h * z)
    return control.minreal(control.feedback(G, kv * D), verbose=False)


def combine_with_rate_loop(outer: PIDGains, kv: float) -> PIDGains:
    """One PID equal to the outer PID plus the inner rate feedback ``-kv y'``.

    ``u = Kp e + Ki I e + Kd e' - kv y'`` is the quadlab PID with ``kd' = Kd + kv`` and
    set-point weight ``c = Kd / (Kd + kv)`` on the derivative.
    """
    kd = outer.kd + kv
    c = outer.kd / kd if kd != 0 else 1.0
    return replace(outer, kd=kd, c=c)


# ----------------------------------------------------------------- experiments
def oscillation_decay(t: np.ndarray, y: np.ndarray, skip: float = 0.3) -> tuple[float, float]:
    """Ratio of successive peak amplitudes and mean period of an oscillating signal.

    Peaks of ``|y - mean|`` after the first ``skip`` fraction of the record. Returns
    ``(ratio, period)``; ratio > 1 grows, < 1 decays; NaN when fewer than 3 peaks.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    k0 = int(skip * len(t))
    yy = y[k0:] - np.mean(y[k0:])
    tt = t[k0:]
    idx = np.nonzero((yy[1:-1] > yy[:-2]) & (yy[1:-1] >= yy[2:]) & (yy[1:-1] > 0))[0] + 1
    if idx.size < 3:
        return math.nan, math.nan
    amps = yy[idx]
    ratios = amps[1:] / amps[:-1]
    return float(np.exp(np.mean(np.log(np.abs(ratios))))), float(np.mean(np.diff(tt[idx])))


def ultimate_point_by_simulation(
    respond: Callable[[float], tuple[np.ndarray, np.ndarray]
                      | tuple[np.ndarray, np.ndarray, bool]],
    k_lo: float,
    k_hi: float,
    rtol: float = 1e-3,
    max_iter: int = 60,
) -> UltimatePoint:
    """Find ``Ku`` by bisection on simulated responses.

    ``respond(kp)`` simulates the loop under P control (with a small disturbance or a
    step to excite it) and returns ``(t, y)`` or ``(t, y, completed)``. A response whose
    peaks decay is below ``Ku``; one whose peaks grow, or that diverges (NaN, huge, or a
    simulation that stopped early: ``completed`` False), is above.

    Raises
    ------
    NoUltimatePoint
        If the response grows already at ``k_lo`` (ultimate gain below the range, 0
        for a sampled double integrator) or still decays at ``k_hi``.
    """

    def grows(k: float) -> tuple[bool, float]:
        out = respond(k)
        t, y = out[0], out[1]
        completed = bool(out[2]) if len(out) > 2 else True
        if not completed or not np.all(np.isfinite(y)):
            return True, math.nan
        ratio, period = oscillation_decay(t, y)
        if math.isnan(ratio):
            # no oscillation to measure: settled (decays), running away (grows), or unknown
            n = len(y)
            span = float(np.ptp(y)) or 1.0
            tail = y[3 * n // 4:]
            if float(np.ptp(tail)) < 1e-3 * span:
                return False, period
            if np.abs(y).max() > 1e6 or abs(y[-1] - y[n // 2]) > 10 * abs(y[n // 2] - y[0]):
                return True, period
            raise NoUltimatePoint(
                f"inconclusive at Kp = {k:g}: fewer than 3 oscillation peaks in the record; "
                "simulate longer or start the search at a higher gain",
                "inconclusive",
            )
        return ratio > 1.0, period

    g_lo, _ = grows(k_lo)
    if g_lo:
        raise NoUltimatePoint(
            f"the simulated loop already grows at Kp = {k_lo:g}, the smallest gain tried: the "
            "ultimate gain is 0 (or below the range); a sampled double integrator behaves like "
            "this. Close an inner rate loop first.",
            "never-stable",
        )
    g_hi, _ = grows(k_hi)
    if not g_hi:
        raise NoUltimatePoint(
            f"the simulated loop still decays at Kp = {k_hi:g}: no ultimate point in range",
            "always-stable",
        )
    lo, hi = k_lo, k_hi
    for _ in range(max_iter):
        mid = math.sqrt(lo * hi)
        if grows(mid)[0]:
            hi = mid
        else:
            lo = mid
        if hi / lo - 1 < rtol:
            break
    ku = math.sqrt(lo * hi)
    out = respond(ku)
    ratio, period = oscillation_decay(out[0], out[1])
    return UltimatePoint(ku, period, "simulation", f"peak ratio at Ku: {ratio:.4f}")


def relay_experiment(
    run_relay: Callable[[float], tuple[np.ndarray, np.ndarray]], d: float
) -> UltimatePoint:
    """Astrom-Hagglund relay experiment.

    ``run_relay(d)`` simulates the loop with the relay ``u = d sign(r - y)`` and returns
    ``(t, y)``; the second half of the record is taken as the limit cycle. ``Ku = 4 d /
    (pi a)`` with ``a`` the oscillation amplitude (half the peak-to-peak), ``Pu`` its
    period (mean time between upward crossings of the mean).

    Raises
    ------
    NoUltimatePoint
        If no limit cycle develops.
    """
    t, y = run_relay(d)
    k0 = len(t) // 2
    tt, yy = t[k0:], y[k0:]
    a = 0.5 * (yy.max() - yy.min())
    mean = 0.5 * (yy.max() + yy.min())
    s = yy - mean
    up = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    if a <= 0 or up.size < 3:
        raise NoUltimatePoint("the relay experiment did not produce a limit cycle",
                              "always-stable")
    # interpolate the crossing times
    tc = tt[up] + (0 - s[up]) / (s[up + 1] - s[up]) * (tt[up + 1] - tt[up])
    pu = float(np.mean(np.diff(tc)))
    return UltimatePoint(float(4 * d / (math.pi * a)), pu, "relay",
                         f"relay amplitude d = {d:g}, oscillation amplitude a = {a:.4g}")
