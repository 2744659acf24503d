r"""Discrete PID controller: a pure step function with explicit state.

Form (parallel, "ideal parallel" in Simulink terms)::

                   +-----------+
      r --(b)--+-->|    Kp     |----------------------+
               |   +-----------+                      |
      y ---(-)-+                                      v
                   +-----------+                   +-----+    +-------+
      r ------(-y)>| Ki * I(z) |------------------>|  +  |--->| clamp |---> u
                   +-----------+                   +-----+    +-------+
                   +-----------------------------+    ^   (u_min, u_max, anti-windup)
      r --(c)--+-->| Kd * N / (1 + N * I(z))     |----+
      y ---(-)-+   +-----------------------------+

    u = Kp (b r - y) + Ki I(z) (r - y) + Kd N / (1 + N I(z)) (c r - y)

``I(z)`` is the discrete integrator chosen by ``integrator`` (for the I term)
and ``filter_method`` (for the derivative filter)::

    forward Euler   I(z) = h / (z - 1)
    backward Euler  I(z) = h z / (z - 1)
    Tustin          I(z) = (h / 2) (z + 1) / (z - 1)

The derivative filter ``N`` (rad/s) approximates ``Kd s`` by
``Kd N s / (s + N)``; ``N = None`` (or inf) gives the unfiltered backward
difference ``Kd (e_d[k] - e_d[k-1]) / h``. The setpoint weights are ``b`` for P
and ``c`` for D: ``c = 1`` is the derivative on the error (the Simulink
default, the setpoint step passes through D: a "derivative kick"), ``c = 0`` the
derivative on the measurement.

Output limits ``u_min``/``u_max`` clamp ``u``; the integrator is protected by
``anti_windup = "clamping"`` (stop integrating while the output is saturated
and the error drives it further) or ``"back-calculation"`` (feed
``kb * (u_sat - u)`` back into the integrator), or ``"none"``.

The defaults reproduce the Simulink Discrete PID Controller block: parallel
form, derivative on the error, ``N = 100``, forward Euler for both the
integrator and the filter, sample time ``h = 0.01`` s, no limits. The output is
held (zero-order hold) between samples by the simulator.

Standard (ISA) form: ``Kp (e + 1/(Ti s) e + Td s e)``, so ``Ki = Kp / Ti`` and
``Kd = Kp Td`` (:meth:`PIDGains.to_standard`, :meth:`PIDGains.from_standard`).

State: :class:`PIDState` ``(s_i, s_d, e_prev)``: the integrator state, the derivative
filter state and the previous derivative input (for the unfiltered derivative).
:class:`PIDState()` is the zero start (Simulink's); :func:`pid_start` the bumpless start,
the equilibrium at the first measurement ``y0``: ``s_i = u_trim - Kp (b - 1) y0`` (the
integrator holds the trim minus what the set-point-weighted P term gives at ``r = y0``),
``s_d = Kd (c - 1) y0`` and ``e_prev = (c - 1) y0`` (the derivative has already seen
``c r - y`` at ``r = y0``), so that a loop that starts at its reference commands exactly
``u_trim`` (zero for every loop of the cascade: its hover thrust ``m g`` is a feed-forward).
:func:`pid_step` is a pure function: it returns the command and the new state. The law is
written once, in the compiled engine's kernel (``quadlab._engine.ctrl_cascade.pid_kernel``,
on the row :func:`quadlab._engine.layout.pack_pid` packs); :func:`pid_step`,
:func:`pid_start` and :class:`PID` call it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .._engine.ctrl_cascade import pid_kernel, pid_start_kernel
from .._engine.layout import N_PIDS, PID_CD, PID_CI, pack_pid
from ..errors import ArgumentError, ArgumentTypeError

__all__ = [
    "PIDGains",
    "PID",
    "pid_step",
    "pid_start",
    "METHODS",
    "ANTI_WINDUP",
    "PIDState",
    "pid_transfer_function",
    "pid_polynomials",
]

#: Discretisation methods for the integrator and the derivative filter.
METHODS = ("forward-euler", "backward-euler", "tustin")
#: Anti-windup schemes.
ANTI_WINDUP = ("none", "clamping", "back-calculation")


@dataclass(frozen=True)
class PIDGains:
    """Gains and options of one discrete PID loop (parallel form).

    Attributes
    ----------
    kp, ki, kd : float
        Proportional (unit of u per unit of e), integral (per second) and
        derivative (times seconds) gains.
    n : float or None
        Derivative filter coefficient, rad/s; None for no filter.
    b, c : float
        Setpoint weights of P and D (c = 0: derivative on measurement).
    u_min, u_max : float
        Output limits (-inf, inf: none).
    anti_windup : str
        "none", "clamping" or "back-calculation".
    kb : float or None
        Back-calculation gain, 1/s (None: the default of :meth:`back_gain`).
    integrator, filter_method : str
        "forward-euler", "backward-euler" or "tustin".
    h : float
        Sample time, s.
    """

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    n: float | None = 100.0
    b: float = 1.0
    c: float = 1.0
    u_min: float = -math.inf
    u_max: float = math.inf
    anti_windup: str = "clamping"
    kb: float | None = None
    integrator: str = "forward-euler"
    filter_method: str = "forward-euler"
    h: float = 0.01
    extra: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "b", "c", "h"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ArgumentTypeError(f"PIDGains field '{name}' must be a number, got "
                                        f"{value!r}", name)
            if not math.isfinite(value):
                raise ArgumentError(f"PIDGains field '{name}' must be finite, got {value!r}",
                                    name)
        if self.h <= 0:
            raise ArgumentError(f"PIDGains field 'h' (the sample time) must be > 0 s, got "
                                f"{self.h!r}", "h")
        if self.n is not None:
            if isinstance(self.n, bool) or not isinstance(self.n, (int, float)):
                raise ArgumentTypeError(f"PIDGains field 'n' must be a number or None, got "
                                        f"{self.n!r}", "n")
            if not self.n > 0 or math.isnan(self.n):
                raise ArgumentError(f"PIDGains field 'n' (the derivative filter) must be > 0 "
                                    f"rad/s or None, got {self.n!r}", "n")
        if self.n is not None and math.isinf(self.n):
            object.__setattr__(self, "n", None)
        for name in ("u_min", "u_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ArgumentTypeError(f"PIDGains field '{name}' must be a number, got "
                                        f"{value!r}", name)
        if math.isnan(self.u_min) or math.isnan(self.u_max) or not self.u_min < self.u_max:
            bad = "u_max" if math.isnan(self.u_max) and not math.isnan(self.u_min) else "u_min"
            raise ArgumentError(f"PIDGains fields 'u_min', 'u_max': the limits need u_min < "
                                f"u_max, got u_min={self.u_min!r}, u_max={self.u_max!r}", bad)
        if self.anti_windup not in ANTI_WINDUP:
            raise ArgumentError(f"PIDGains field 'anti_windup' must be one of "
                                f"{', '.join(ANTI_WINDUP)}, got {self.anti_windup!r}",
                                "anti_windup")
        for name in ("integrator", "filter_method"):
            if getattr(self, name) not in METHODS:
                raise ArgumentError(f"PIDGains field '{name}' must be one of "
                                    f"{', '.join(METHODS)}, got {getattr(self, name)!r}", name)
        if self.kb is not None and (isinstance(self.kb, bool)
                                    or not isinstance(self.kb, (int, float))
                                    or not (math.isfinite(self.kb) and self.kb >= 0)):
            raise ArgumentError(f"PIDGains field 'kb' must be a finite number >= 0 or None, "
                                f"got {self.kb!r}", "kb")
        if (
            self.n is not None
            and self.filter_method == "forward-euler"
            and self.n * self.h >= 2.0
        ):
            raise ArgumentError(
                f"PIDGains field 'n': the derivative filter is unstable with forward Euler: "
                f"n*h = {self.n * self.h:g} >= 2 (lower n, shorten h, or use "
                f"backward-euler/tustin)", "n")

    # ------------------------------------------------------------ conversions
    @classmethod
    def from_standard(cls, kp: float, ti: float, td: float, **options: Any) -> PIDGains:
        """From standard form ``Kp (1 + 1/(Ti s) + Td s)``; ``ti = inf`` means no I."""
        if ti <= 0:
            raise ArgumentError(f"PIDGains.from_standard: 'ti' must be > 0 s (inf for no "
                                f"integral action), got {ti!r}", "ti")
        ki = 0.0 if math.isinf(ti) else kp / ti
        return cls(kp=kp, ki=ki, kd=kp * td, **options)

    def to_standard(self) -> tuple[float, float, float]:
        """``(Kp, Ti, Td)``; ``Ti = inf`` without integral action.

        Raises
        ------
        quadlab.errors.ArgumentError
            If ``kp = 0`` (the standard form needs a proportional gain); a ``ValueError``.
        """
        if self.kp == 0:
            raise ArgumentError("PIDGains.to_standard: the standard form needs field 'kp' != 0",
                                "kp")
        ti = math.inf if self.ki == 0 else self.kp / self.ki
        return self.kp, ti, self.kd / self.kp

    def with_gains(self, kp: float, ki: float, kd: float) -> PIDGains:
        """A copy with other gains and the same options."""
        return replace(self, kp=kp, ki=ki, kd=kd)

    def back_gain(self) -> float:
        """Back-calculation gain used: ``kb`` or, by default, ``1/Tt`` with
        ``Tt = sqrt(Ti Td)`` (Astrom and Hagglund), else ``Ki/Kp``, else ``1/h``.
        """
        if self.kb is not None:
            return self.kb
        if self.ki != 0 and self.kd != 0 and self.kp != 0:
            tt = math.sqrt(abs(self.kp / self.ki) * abs(self.kd / self.kp))
            return 1.0 / tt
        if self.ki != 0 and self.kp != 0:
            return abs(self.ki / self.kp)
        return 1.0 / self.h


class PIDState(NamedTuple):
    """The state of one PID: integrator ``s_i``, derivative filter ``s_d`` and the previous
    derivative input ``e_prev`` (for the unfiltered derivative); zeros at rest.
    """

    s_i: float = 0.0
    s_d: float = 0.0
    e_prev: float = 0.0


#: the packed rows of :func:`pid_step` and :func:`pid_start` (the frozen gains as the key;
#: the kernels only read them)
_packed = lru_cache(maxsize=64)(pack_pid)


def pid_start(g: PIDGains, y: float) -> PIDState:
    """The bumpless start at the measurement ``y``: the state in which the PID, given
    ``r = y``, commands zero, whatever its set-point weights (the module docstring), from the
    engine's kernel ``quadlab._engine.ctrl_cascade.pid_start_kernel``.

    Examples
    --------
    >>> g = PIDGains(kp=2.0, ki=1.0, kd=0.5, b=0.5, c=0.0)
    >>> pid_step(g, pid_start(g, 3.0), 3.0, 3.0)[0]
    0.0
    >>> pid_step(g, PIDState(), 3.0, 3.0)[0]  # the zero start kicks
    -153.0
    """
    Z = np.zeros(N_PIDS)
    pid_start_kernel(_packed(g), 0, Z, 0, float(y))
    return PIDState(*Z.tolist())


def pid_step(g: PIDGains, state: PIDState, r: float, y: float) -> tuple[float, float, PIDState]:
    """One PID sample: ``(u_sat, u_unsat, new_state)`` for reference ``r`` and measurement
    ``y``, by the engine's kernel (``quadlab._engine.ctrl_cascade.pid_kernel``, the law the
    simulator runs).
    """
    Z = np.array(state, dtype=np.float64)
    u_sat, u = pid_kernel(_packed(g), 0, Z, 0, float(r), float(y))
    return u_sat, u, PIDState(*Z.tolist())


def _poly_sum(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sum of two polynomials (coefficients highest power first)."""
    if a.size < b.size:
        a, b = b, a
    out: NDArray[np.float64] = a.copy()
    out[a.size - b.size:] += b
    return out


def pid_polynomials(g: PIDGains) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Numerator and denominator (in powers of z, highest first) of the PID's feedback part.

    ``C(z) = Kp + Ki I_i(z) + Kd N / (1 + N I_d(z))`` (or ``Kd (z - 1)/(h z)`` without a
    filter), from the error to ``u``, ignoring limits; the set-point weights ``b`` and
    ``c`` change the response to the reference but not the closed-loop poles. Each
    integrator is ``I(z) = h (a z + (1 - a)) / (z - 1)`` with ``a`` = 0 (forward Euler),
    1 (backward Euler) or 1/2 (Tustin).
    """
    h = g.h
    row = pack_pid(g)  # the weight a of each integrator: row[PID_CI], row[PID_CD]

    def integ(a: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return np.array([h * a, h * (1.0 - a)]), np.array([1.0, -1.0])

    num, den = np.array([g.kp]), np.array([1.0])

    # n1/d1 + n2/d2 (np.convolve: polymul without poly1d objects)
    def add(n1: NDArray[np.float64], d1: NDArray[np.float64], n2: NDArray[np.float64],
            d2: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return (_poly_sum(np.convolve(n1, d2), np.convolve(n2, d1)), np.convolve(d1, d2))

    if g.ki != 0:
        ni, di = integ(row[PID_CI])
        num, den = add(num, den, g.ki * ni, di)
    if g.kd != 0:
        if g.n is None:
            nd, dd = g.kd * np.array([1.0, -1.0]) / h, np.array([1.0, 0.0])
        else:
            nf, df = integ(row[PID_CD])
            nd, dd = g.kd * g.n * df, np.polyadd(df, g.n * nf)
        num, den = add(num, den, nd, dd)
    return num, den


def pid_transfer_function(g: PIDGains) -> Any:
    """:func:`pid_polynomials` as a discrete ``control.TransferFunction`` (dt = h)."""
    import control

    num, den = pid_polynomials(g)
    return control.tf(num, den, g.h)


class PID:
    """A stateful convenience wrapper around :func:`pid_step` for one loop.

    Examples
    --------
    >>> pid = PID(PIDGains(kp=2.0, ki=1.0, kd=0.0))
    >>> pid.step(1.0, 0.0)  # the forward-Euler integrator contributes from the next sample
    2.0
    >>> round(pid.step(1.0, 0.0), 6)
    2.01
    """

    def __init__(self, gains: PIDGains) -> None:
        self.gains = gains
        self.state = PIDState()

    def reset(self) -> None:
        """Back to rest: zero integrator, filter and previous error."""
        self.state = PIDState()

    def step(self, r: float, y: float) -> float:
        """One sample with reference ``r`` and measurement ``y``; returns the command."""
        u, _, self.state = pid_step(self.gains, self.state, float(r), float(y))
        return float(u)
