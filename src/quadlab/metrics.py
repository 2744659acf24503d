"""Step-response criteria (thesis section 4.3.1.2).

Definitions, for a step from ``initial`` to ``reference`` (``delta = reference -
initial``), with the time measured from the step:

* **rise time**: from the first crossing of ``initial + 0.1 delta`` to the first
  crossing of ``initial + 0.9 delta`` (10-90 %), crossings found by linear
  interpolation between samples;
* **dead time** ("tempo morto"): the first time the response reaches half of
  the step, ``initial + 0.5 delta``;
* **overshoot**: ``100 * max(0, (peak - reference) / delta)`` percent, the peak
  taken in the direction of the step; **peak time** is when it occurs;
* **settling time** (2 % and 5 %): the time after which the response stays
  within ``+-p |delta|`` of the reference, to the end of the record: the time of
  the last sample outside the band, interpolated to the band edge. NaN when the
  last sample is outside the band (the response has not settled);
* **steady-state error**: ``reference - y_final`` (last sample);
* **IAE, ISE, ITAE**: integrals of ``|e|``, ``e^2`` and ``t |e|`` with
  ``e = reference - y``, by the trapezoidal rule over the record.

Criteria that are undefined (a zero step, a level never reached) are NaN, never
a made-up number. A response that is not a step response (a ramp, an oscillation, a
drift: no final value, which here means it does not end within the 5 % band of the
reference) has NaN for rise time, overshoot, settling times, dead time and peak time,
and :attr:`StepMetrics.reason` says why (the 900 % "overshoot" of a ramp is not an
overshoot); the steady-state error and the integrals stay defined. These follow the
thesis and the usual textbook (Ogata) definitions; ``control.step_info`` differs in
that it measures everything relative to the final value of the response (``yfinal =
y[-1]``) rather than the reference, unless that is passed; the tests compare both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError

__all__ = ["StepMetrics", "step_metrics", "METRIC_NAMES", "total_variation",
           "not_a_step_reason"]

#: Field names of :class:`StepMetrics`, in ``metrics.json`` order.
METRIC_NAMES = (
    "rise_time", "overshoot_pct", "settling_time_2pct", "settling_time_5pct", "dead_time",
    "peak_time", "steady_state_error", "iae", "ise", "itae",
)  # fmt: skip


@dataclass(frozen=True)
class StepMetrics:
    """Step-response criteria (s, %, the unit of the response). NaN where undefined.

    ``reason`` says why the step criteria are NaN ("" when they are defined, or when
    only a level was never reached); it is not one of :data:`METRIC_NAMES`.
    """

    rise_time: float
    overshoot_pct: float
    settling_time_2pct: float
    settling_time_5pct: float
    dead_time: float
    peak_time: float
    steady_state_error: float
    iae: float
    ise: float
    itae: float
    reason: str = field(default="", compare=False)

    def to_dict(self) -> dict[str, float | None]:
        """The criteria of :data:`METRIC_NAMES` as a dict, NaN written as None (JSON null)."""
        out = {}
        for k in METRIC_NAMES:
            v = getattr(self, k)
            out[k] = None if isinstance(v, float) and math.isnan(v) else v
        return out


def _first_crossing(t: np.ndarray, s: np.ndarray, level: float) -> float:
    """First time the normalised response ``s`` reaches ``level`` (interpolated)."""
    idx = np.nonzero(s >= level)[0]
    if idx.size == 0:
        return math.nan
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    s0, s1 = s[k - 1], s[k]
    frac = (level - s0) / (s1 - s0) if s1 != s0 else 1.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def _settling(t: np.ndarray, s: np.ndarray, band: float) -> float:
    """Settling time of the normalised response ``s`` (target 1) in a band."""
    dev = np.abs(s - 1.0)
    outside = np.nonzero(dev > band)[0]
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    if k == len(t) - 1:
        return math.nan
    d0, d1 = dev[k], dev[k + 1]
    frac = (d0 - band) / (d0 - d1) if d0 != d1 else 1.0
    return float(t[k] + frac * (t[k + 1] - t[k]))


def step_metrics(
    t: ArrayLike, y: ArrayLike, reference: float, initial: float = 0.0
) -> StepMetrics:
    """Step-response criteria of a sampled response.

    Parameters
    ----------
    t : array_like, shape (n,)
        Times, s, increasing, starting at the step (``t[0]`` is the step time).
    y : array_like, shape (n,)
        Response.
    reference : float
        Final set-point of the step.
    initial : float
        Value before the step.

    Returns
    -------
    StepMetrics

    Examples
    --------
    A first-order lag ``1 - exp(-t)``: rise time ``ln 9 = 2.197`` s, dead time
    ``ln 2``, 2 % settling ``ln 50``, no overshoot.

    >>> import numpy as np
    >>> t = np.linspace(0, 10, 100001)
    >>> m = step_metrics(t, 1 - np.exp(-t), 1.0)
    >>> round(m.rise_time, 4), round(m.dead_time, 4), round(m.settling_time_2pct, 4)
    (2.1972, 0.6931, 3.912)
    >>> m.overshoot_pct
    0.0
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.shape != t.shape:
        raise InputError(f"t and y must be 1-D of the same length, got {t.shape} and {y.shape}")
    if t.size < 2:
        raise InputError("a step response needs at least 2 samples")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise InputError("t and y must be finite")
    if np.any(np.diff(t) <= 0):
        raise InputError("t must be strictly increasing")
    if not (math.isfinite(reference) and math.isfinite(initial)):
        raise InputError("reference and initial must be finite")
    e = reference - y
    tau = t - t[0]
    iae = float(np.trapezoid(np.abs(e), t))
    ise = float(np.trapezoid(e * e, t))
    itae = float(np.trapezoid(tau * np.abs(e), t))
    sse = float(e[-1])
    delta = reference - initial
    nan = math.nan
    if delta == 0.0:
        return StepMetrics(nan, nan, nan, nan, nan, nan, sse, iae, ise, itae,
                           reason="no step: the reference equals the initial value")
    s = (y - initial) / delta  # normalised: 0 before, 1 at the set-point
    if abs(s[-1] - 1.0) > 0.05:
        return StepMetrics(nan, nan, nan, nan, nan, nan, sse, iae, ise, itae,
                           reason=not_a_step_reason(float(s[-1])))
    t10 = _first_crossing(tau, s, 0.1)
    t90 = _first_crossing(tau, s, 0.9)
    rise = t90 - t10 if not (math.isnan(t10) or math.isnan(t90)) else nan
    dead = _first_crossing(tau, s, 0.5)
    kpk = int(np.argmax(s))
    overshoot = max(0.0, float(s[kpk]) - 1.0) * 100.0
    peak_time = float(tau[kpk])
    return StepMetrics(
        rise_time=rise,
        overshoot_pct=overshoot,
        settling_time_2pct=_settling(tau, s, 0.02),
        settling_time_5pct=_settling(tau, s, 0.05),
        dead_time=dead,
        peak_time=peak_time,
        steady_state_error=sse,
        iae=iae,
        ise=ise,
        itae=itae,
    )


def not_a_step_reason(s_final: float) -> str:
    """Why the step criteria of a response ending at ``s_final`` (normalised) are NaN."""
    return (f"not a step response: it ends {100 * (s_final - 1.0):+.3g} % of the step from the "
            "reference, outside the 5 % band (no final value: a ramp, an oscillation or a "
            "drift), so rise, overshoot, settling, dead and peak times are undefined")


def total_variation(u: ArrayLike) -> NDArray[np.float64]:
    """Chattering measure: the total variation ``sum |u[k+1] - u[k]|`` of each column.

    For commands ``u`` of shape (n, m) (for example ``SimResult.u_cmd``) returns m values
    in the unit of the command.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    tv: NDArray[np.float64] = np.sum(np.abs(np.diff(u, axis=0)), axis=0)
    return tv
