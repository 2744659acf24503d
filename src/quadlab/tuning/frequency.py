r"""Frequency-domain view of one sampled loop: the loop model, margins, sensitivity.

The loop of a tunable axis (z, roll, pitch, yaw) at hover is::

    L(z) = C(z) z^-d P(z),    P(z) = ZOH{ k / (s^2 (tau s + 1)) }

``C(z)`` is the discrete PID from the error to the command
(:func:`quadlab.controllers.pid.pid_polynomials`: its filter and discretisation;
the set-point weights ``b``, ``c`` shape the reference response, not the loop),
``d`` the scenario's control delay in samples, ``k`` the hover loop gain
(:func:`quadlab.linear.loop_gain`) and ``tau`` the first-order motor lag (with
``actuators = "rotors"``; the linearised thrust and torques follow the rotor speed
with the same time constant). Without a lag ``P(z) = k h^2 (z + 1) / (2 (z - 1)^2)``.

From the frequency response on ``z = exp(j w h)``, ``0 < w < pi/h``:

* **gain margin**: the factor by which the loop gain can grow before the closed
  loop goes unstable, ``1/|L|`` at the phase crossovers (phase = -180 deg); the
  smallest value above 1 (a PID on a double integrator is conditionally stable, so
  crossovers below 1, where lowering the gain destabilises, are not margins);
  infinite when there is none;
* **phase margin**: ``180 deg + arg L`` at each gain crossover (``|L| = 1``), the
  smallest one;
* **delay margin**: the extra continuous-time delay the loop tolerates,
  ``PM_i / w_i`` (radians over rad/s) at each gain crossover, the smallest;
* **peak sensitivity** ``Ms = max |1 / (1 + L)|``: the inverse of the distance
  from the Nyquist curve to -1.

Stability is decided by the closed-loop poles (roots of ``den_C den_P z^d +
num_C num_P``), not by the margins. Everything is vectorised over a list of gain
sets, so the optimiser can score a whole population at once; the tests compare
the margins with python-control's ``stability_margins``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import cont2discrete

from ..controllers.pid import PIDGains, pid_polynomials
from ..linear import loop_gain
from ..simulation import Disturbances, SimConfig
from ..vehicle import Vehicle

__all__ = ["LoopModel", "Margins", "loop_model", "margins", "margins_many",
           "frequency_response", "MARGIN_NAMES", "complementary_peak", "scenario_loops",
           "bode_phase_deg"]

#: Fields of :class:`Margins` that are numbers, in report order.
MARGIN_NAMES = ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "peak_sensitivity",
                "gain_crossover_rad_s", "phase_crossover_rad_s")


@dataclass(frozen=True)
class LoopModel:
    """The sampled plant of one loop: ``z^-delay ZOH{k / (s^2 (tau s + 1))}``.

    Attributes
    ----------
    loop : str
    k : float
        Hover loop gain (signed), 1/kg (z), 1/(kg m) (roll, pitch), 1/(kg m^2) (yaw).
    h : float
        Sample time, s.
    motor_tau : float
        First-order actuator lag, s (0: none).
    delay : int
        Control delay, samples.
    """

    loop: str
    k: float
    h: float
    motor_tau: float = 0.0
    delay: int = 0

    def polynomials(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Numerator and denominator of ``P(z) z^-delay`` in powers of z, highest first."""
        num, den = _plant_polynomials(self.k, self.h, self.motor_tau, self.delay)
        return num.copy(), den.copy()

    def describe(self) -> str:
        """One line: what the loop model contains."""
        parts = [f"{self.k:.4g}/s^2", f"zero-order hold h = {self.h:g} s"]
        if self.motor_tau > 0:
            parts.append(f"motor lag {self.motor_tau:g} s")
        if self.delay:
            parts.append(f"control delay {self.delay} sample(s)")
        return ", ".join(parts)


@functools.lru_cache(maxsize=256)
def _plant_polynomials(k: float, h: float, tau: float, delay: int
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:meth:`LoopModel.polynomials` (cached: the tuner asks for the same few models at
    every generation).
    """
    if tau > 0:
        num, den, _ = cont2discrete(([k], np.polymul([tau, 1.0], [1.0, 0.0, 0.0])), h,
                                    method="zoh")
        num = np.trim_zeros(np.atleast_1d(np.squeeze(num)), "f")
        den = np.asarray(den, dtype=float)
    else:
        num = np.array([k * h * h / 2, k * h * h / 2])
        den = np.array([1.0, -2.0, 1.0])
    den = np.concatenate([den, np.zeros(delay)])
    return np.asarray(num, dtype=float), den


def loop_model(vehicle: Vehicle, loop: str, frame: str, h: float,
               config: SimConfig | None = None,
               disturbances: Disturbances | None = None) -> LoopModel:
    """The :class:`LoopModel` of ``loop`` for a vehicle, its actuators and control delay."""
    tau = 0.0
    if config is not None and config.actuators == "rotors":
        tau = float(config.motor_tau if config.motor_tau is not None else vehicle.motor_tau)
    delay = disturbances.control_delay if disturbances is not None else 0
    return LoopModel(loop, float(loop_gain(vehicle, loop, frame)), float(h), tau, int(delay))


@dataclass(frozen=True)
class Margins:
    """Stability margins of one sampled loop (see the module docstring).

    ``None`` where a quantity does not exist (no crossover). ``stable`` is from the
    closed-loop poles; ``max_pole`` is their largest modulus.
    """

    stable: bool
    max_pole: float
    gain_margin: float | None
    gain_margin_db: float | None
    phase_margin_deg: float | None
    delay_margin_s: float | None
    peak_sensitivity: float
    gain_crossover_rad_s: float | None
    phase_crossover_rad_s: float | None

    def to_dict(self) -> dict[str, float | bool | None]:
        """Plain numbers (JSON-ready)."""
        return {f: getattr(self, f) for f in self.__dataclass_fields__}


def _grid(h: float, n: int = 1200) -> NDArray[np.float64]:
    return np.logspace(math.log10(1e-3 / h), math.log10(math.pi / h * (1 - 1e-6)), n)


def frequency_response(gains: PIDGains, model: LoopModel,
                       w: NDArray[np.float64] | None = None
                       ) -> tuple[NDArray[np.float64], NDArray[np.complex128]]:
    """``(w, L(exp(j w h)))`` of the loop (default grid: 1e-3/h .. pi/h rad/s)."""
    w = _grid(model.h) if w is None else np.asarray(w, dtype=float)
    num_c, den_c = pid_polynomials(gains)
    num_p, den_p = model.polynomials()
    z = np.exp(1j * w * model.h)
    L = np.asarray(np.polyval(num_c, z) * np.polyval(num_p, z)
                   / (np.polyval(den_c, z) * np.polyval(den_p, z)), dtype=np.complex128)
    return w, L


def _first_per_row(rows: NDArray[np.intp], key: NDArray[np.float64], n: int
                   ) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
    """For each of ``n`` rows: whether it has an entry, and the index of its smallest key."""
    order = np.lexsort((key, rows))
    first = np.ones(order.size, dtype=bool)
    first[1:] = rows[order][1:] != rows[order][:-1]
    has = np.zeros(n, dtype=bool)
    pick = np.zeros(n, dtype=np.intp)
    has[rows[order][first]] = True
    pick[rows[order][first]] = order[first]
    return has, pick


def _margins_rows(w: NDArray[np.float64], L: NDArray[np.complex128], rho: NDArray[np.float64]
                  ) -> list[Margins]:
    """Margins of each row of ``L`` (candidates x frequencies), vectorised.

    Crossings are found between grid samples and interpolated linearly (in log w, and in
    the complex value of L, so no phase unwrapping is needed).
    """
    n = L.shape[0]
    logw = np.log(w)
    lm = 0.5 * np.log(np.maximum(L.real**2 + L.imag**2, 1e-300))  # log |L|
    # gain crossovers (|L| = 1): phase margin, its frequency, delay margin
    r, c = np.nonzero(lm[:, :-1] * lm[:, 1:] <= 0)
    d = lm[r, c + 1] - lm[r, c]
    frac = np.where(d != 0, -lm[r, c] / np.where(d != 0, d, 1.0), 0.0)
    wc = np.exp(logw[c] + frac * (logw[c + 1] - logw[c]))
    pms = np.angle(-(L[r, c] + frac * (L[r, c + 1] - L[r, c])))  # 180 deg + arg L
    has_gc, j = _first_per_row(r, pms, n)
    pm = np.where(has_gc, pms[j] if pms.size else 0.0, np.nan)
    wgc = np.where(has_gc, wc[j] if wc.size else 0.0, np.nan)
    dms = np.where(pms > 0, pms / wc, 0.0)
    has_dm, jd = _first_per_row(r, dms, n)
    dm = np.where(has_dm, dms[jd] if dms.size else 0.0, np.nan)
    # phase crossovers (arg L = -180 deg, i.e. arg(-L) = 0): gain margins above 1
    f = np.angle(-L)
    r, c = np.nonzero((f[:, :-1] * f[:, 1:] <= 0) & (np.abs(f[:, 1:] - f[:, :-1]) < math.pi))
    d = f[r, c + 1] - f[r, c]
    frac = np.where(d != 0, -f[r, c] / np.where(d != 0, d, 1.0), 0.0)
    gms = np.exp(-(lm[r, c] + frac * (lm[r, c + 1] - lm[r, c])))
    wp = np.exp(logw[c] + frac * (logw[c + 1] - logw[c]))
    keep = gms > 1.0
    has_gm, jp = _first_per_row(r[keep], gms[keep], n)
    gm = np.where(has_gm, gms[keep][jp] if keep.any() else 0.0, np.nan)
    wpc = np.where(has_gm, wp[keep][jp] if keep.any() else 0.0, np.nan)
    # peak sensitivity, refined by the vertex of a parabola through the largest sample
    s = 1.0 / np.abs(1.0 + L)
    rows = np.arange(n)
    k = np.clip(np.argmax(s, axis=1), 1, s.shape[1] - 2)
    y0, y1, y2 = s[rows, k - 1], s[rows, k], s[rows, k + 1]
    curv = y0 - 2 * y1 + y2
    vertex = np.where(curv < 0, y1 - (y0 - y2) ** 2 / (8 * np.where(curv < 0, curv, -1.0)), y1)
    ms = np.maximum(vertex, s.max(axis=1))

    def num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    out = []
    for i in range(n):
        g = num(gm[i])
        out.append(Margins(
            stable=bool(rho[i] < 1.0), max_pole=float(rho[i]),
            gain_margin=g, gain_margin_db=20 * math.log10(g) if g is not None else None,
            phase_margin_deg=num(math.degrees(pm[i])), delay_margin_s=num(dm[i]),
            peak_sensitivity=float(ms[i]), gain_crossover_rad_s=num(wgc[i]),
            phase_crossover_rad_s=num(wpc[i]),
        ))
    return out


def _horner(coeffs: NDArray[np.float64], z: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Each row's polynomial (highest power first) at every ``z``."""
    acc = np.broadcast_to(coeffs[:, :1], (coeffs.shape[0], z.size)).astype(complex)
    for k in range(1, coeffs.shape[1]):
        acc = acc * z + coeffs[:, k:k + 1]
    return acc


def _max_poles(chars: NDArray[np.float64]) -> NDArray[np.float64]:
    """Largest |root| of each row's polynomial (companion-matrix eigenvalues, batched)."""
    lead = chars[:, 0]
    if np.any(lead == 0):  # a degenerate leading coefficient: one at a time
        return np.array([_max_pole(c) for c in chars])
    d = chars.shape[1] - 1
    if d < 1:
        return np.zeros(chars.shape[0])
    comp = np.zeros((chars.shape[0], d, d))
    comp[:, 0, :] = -chars[:, 1:] / lead[:, None]
    comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
    return np.max(np.abs(np.linalg.eigvals(comp)), axis=1)


def _max_pole(char: NDArray[np.float64]) -> float:
    char = np.trim_zeros(char, "f")
    if char.size <= 1:
        return 0.0
    return float(np.max(np.abs(np.roots(char))))


def margins(gains: PIDGains, model: LoopModel) -> Margins:
    """The :class:`Margins` of the PID ``gains`` on the loop ``model``."""
    return margins_many([gains], model)[0]


def margins_many(gains: Sequence[PIDGains], model: LoopModel,
                 w: NDArray[np.float64] | None = None, *,
                 stability_only: bool = False) -> list[Margins]:
    """:func:`margins` for many gain sets on one loop model, vectorised over them.

    ``stability_only``: only the closed-loop poles (the margins are None, Ms NaN).
    """
    num_p, den_p = model.polynomials()
    w = _grid(model.h) if w is None else np.asarray(w, dtype=float)
    z = np.exp(1j * w * model.h)
    P = np.polyval(num_p, z) / np.polyval(den_p, z)
    polys = [pid_polynomials(g) for g in gains]
    out: list[Margins | None] = [None] * len(polys)
    # candidates grouped by the degrees of their PID polynomials: one array each
    by_degree: dict[tuple[int, int], list[int]] = {}
    for i, (num_c, den_c) in enumerate(polys):
        by_degree.setdefault((num_c.size, den_c.size), []).append(i)
    for idx in by_degree.values():
        num = np.array([polys[i][0] for i in idx])
        den = np.array([polys[i][1] for i in idx])
        chars = np.array([np.polyadd(np.convolve(polys[i][1], den_p),
                                      np.convolve(polys[i][0], num_p))
                          for i in idx])
        rho = _max_poles(chars)
        if stability_only:
            rows = [Margins(bool(r < 1.0), float(r), None, None, None, None, math.nan, None, None)
                    for r in rho]
        else:
            L = _horner(num, z) / _horner(den, z) * P
            rows = _margins_rows(w, L, rho)
        for i, m in zip(idx, rows):
            out[i] = m
    return [m for m in out if m is not None]


def bode_phase_deg(L: NDArray[np.complex128], gains: PIDGains, model: LoopModel
                   ) -> NDArray[np.float64]:
    """Unwrapped phase of ``L`` in degrees, on the branch where it starts near ``-90 n``
    (``n`` the loop's integrators: its poles at z = 1), as Bode plots draw it.
    """
    num_c, den_c = pid_polynomials(gains)
    den = np.convolve(den_c, model.polynomials()[1])
    n_int = int(np.sum(np.abs(np.roots(den) - 1.0) < 1e-4))
    phase = np.degrees(np.unwrap(np.angle(L)))
    return phase + 360.0 * np.round((-90.0 * n_int - phase[0]) / 360.0)


def complementary_peak(gains: PIDGains, model: LoopModel) -> float:
    """``Mt = max |L / (1 + L)|`` on the frequency grid (the resonance peak of the loop)."""
    _, L = frequency_response(gains, model)
    return float(np.max(np.abs(L / (1.0 + L))))


def scenario_loops(scenario: object, loops: Sequence[str] | None = None) -> list[dict]:
    """Margins, Ms and Mt of each attitude/altitude PID loop of a scenario, on its loop
    model (the scenario's actuators, motor lag and control delay): the numbers
    ``quadlab analyze SCENARIO --loops`` prints and the tuner constrains.
    """
    from ..controllers.cascade import CascadeGains

    gains = getattr(scenario, "controller", None)
    if getattr(scenario, "controller_type", "pid") != "pid" or not isinstance(gains,
                                                                             CascadeGains):
        raise ValueError("loop frequency responses are those of the PID cascade's loops; "
                         f"scenario '{getattr(scenario, 'name', '?')}' uses another controller")
    chosen = [lp for lp in (loops or ("z", "roll", "pitch", "yaw")) if lp in gains.loops]
    if not chosen:
        raise ValueError("none of the loops z, roll, pitch, yaw is active in the scenario")
    rows = []
    for lp in chosen:
        g = gains.loop(lp)
        model = loop_model(scenario.vehicle, lp, scenario.frame, g.h,  # type: ignore[attr-defined]
                           scenario.config, scenario.disturbances)  # type: ignore[attr-defined]
        m = margins(g, model)
        row: dict[str, Any] = m.to_dict()
        row.update({"loop": lp, "loop_model": model.describe(),
                    "peak_complementary_sensitivity": complementary_peak(g, model),
                    "_gains": g, "_model": model})
        rows.append(row)
    return rows
