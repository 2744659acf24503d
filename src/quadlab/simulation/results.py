"""How a run ended and what it recorded: SimStatus, the outcome messages, SimResult.

A flight that does not complete stops early and says so in
:attr:`SimResult.status` (a :class:`SimStatus`) and :attr:`SimResult.message` (the
time and the cause); it never raises from inside the compiled loop. The outcomes,
checked in single runs and in every batch member alike:

* **crashed**: with a ground (``SimConfig.ground_height``), contact faster than
  ``crash_speed`` (|velocity| at the physics step that reaches the ground);
* **lost control**: the tilt (the angle between the body's and the world's vertical
  axes) beyond ``max_tilt`` for longer than ``tilt_dwell``, or the body angular rate
  ``|omega|`` beyond ``max_body_rate`` (checked at the end of every control period);
* **out of bounds**: the position further than ``max_distance`` from the reference
  position (checked every control period), or ``|x|, |y|, |z|`` beyond ``max_position``;
* **battery empty**: with a battery (``SimConfig.battery``), its charge ran out, its terminal
  voltage fell under the cutoff or it cannot give the rotors' power (every physics step);
* **diverged**: a NaN or an infinity in the state, a speed beyond ``max_speed`` or a body
  rate (Euler-angle plants: an Euler rate) beyond ``max_rate`` (checked every physics
  step), with the Euler-angle plants the pitch at +-90 deg where they are singular, or a
  Python controller's non-finite command.

The defaults let a recoverable upset through (a 25 rad/s spin, a 90 deg tilt corrected
within a second: ``tests/test_outcomes.py``).

The ground (``ground_height``, m along the world up axis; None: no ground) is a rigid,
inelastic contact without sliding: after each physics step, a vehicle below the ground
is put back on it with zero velocity and zero Euler rates (its angles unchanged), so
that it rests while its thrust does not lift it and takes off when it does.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._engine import layout
from ..controllers.base import LOOP_TABLE, REFERENCE_NAMES
from ..frames import INPUT_NAMES, STATE_NAMES
from ..mixer import input_range
from ..vehicle import Vehicle

if TYPE_CHECKING:  # annotations only
    from .inputs import SimConfig


_OK, _CTRL = layout.OK, layout.CTRL


class SimStatus(enum.Enum):
    """How a simulation (or a batch member) ended: the one status of single and batch runs."""

    COMPLETED = "completed"
    CRASHED = "crashed"
    LOST_CONTROL = "lost control"
    OUT_OF_BOUNDS = "out of bounds"
    DIVERGED = "diverged"
    BATTERY_EMPTY = "battery empty"


#: Status code of the compiled core -> (status, cause). The one table behind single runs,
#: batch members and studies.
OUTCOMES: dict[int, tuple[SimStatus, str]] = {
    layout.OK: (SimStatus.COMPLETED, ""),
    layout.NAN: (SimStatus.DIVERGED, "the state became NaN or infinite"),
    layout.DIVERGED: (SimStatus.DIVERGED, "a speed or an Euler rate exceeded its limit"),
    layout.OUT: (SimStatus.OUT_OF_BOUNDS, "the position left the bounds"),
    layout.GIMBAL: (SimStatus.DIVERGED,
                  "the pitch reached +-90 deg, where the Euler-angle plant is singular"),
    layout.CTRL: (SimStatus.DIVERGED, "the controller returned a non-finite command"),
    layout.CRASH: (SimStatus.CRASHED, "hit the ground too fast"),
    layout.TILT: (SimStatus.LOST_CONTROL, "tilted beyond the limit for too long"),
    layout.SPIN: (SimStatus.LOST_CONTROL, "the body rate exceeded its limit"),
    layout.FAR: (SimStatus.OUT_OF_BOUNDS, "too far from the reference position"),
    layout.BATTERY: (SimStatus.BATTERY_EMPTY, "the battery's charge ran out"),
    layout.BATTERY_CUTOFF: (SimStatus.BATTERY_EMPTY,
                            "the battery's voltage under load fell below its cutoff"),
    layout.BATTERY_POWER: (SimStatus.BATTERY_EMPTY,
                           "the battery cannot give the power the rotors draw"),
}


def status_of(code: int) -> SimStatus:
    """The :class:`SimStatus` of a status code of the compiled core."""
    return OUTCOMES[int(code)][0]


def _tilt_deg(x: NDArray[np.float64]) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[8])))))


def _body_rate(x: NDArray[np.float64]) -> float:
    sphi, cphi, sth, cth = math.sin(x[6]), math.cos(x[6]), math.sin(x[8]), math.cos(x[8])
    wx = x[7] - sth * x[11]
    wy = cphi * x[9] + cth * sphi * x[11]
    wz = -sphi * x[9] + cth * cphi * x[11]
    return math.sqrt(wx * wx + wy * wy + wz * wz)


def outcome_message(code: int, t_stop: float, x: NDArray[np.float64], config: SimConfig,
                    faults: Any = ()) -> str:
    """The message of an outcome: the time and the cause, with the values that tripped it.

    ``t_stop`` is the time of the state ``x`` (thesis order) where the run stopped;
    ``faults`` the run's rotor faults (:class:`quadlab.faults.RotorFault`), named when
    one had started ("crashed at t = 4.2 s, 1.2 s after rotor 1 fell to 0 %: ...").
    """
    from ..faults import fault_note

    code = int(code)
    if code == _OK:
        done = [f"{f.describe()} at {f.time:g} s" for f in faults
                if f.time <= config.duration + 1e-9]
        return f"completed {config.duration:g} s" + (f" ({', '.join(done)})" if done else "")
    status, cause = OUTCOMES[code]
    if code == layout.CRASH:
        cause = (f"hit the ground at {math.sqrt(x[1]**2 + x[3]**2 + x[5]**2):.3g} m/s "
                 f"(crash_speed {config.crash_speed:g} m/s)")
    elif code == layout.TILT:
        cause = (f"tilted {_tilt_deg(x):.0f} deg, beyond max_tilt "
                 f"{math.degrees(config.max_tilt):g} deg for more than tilt_dwell "
                 f"{config.tilt_dwell:g} s")
    elif code == layout.SPIN:
        cause = (f"body rate {_body_rate(x):.3g} rad/s beyond max_body_rate "
                 f"{config.max_body_rate:g} rad/s")
    elif code == layout.FAR:
        cause = f"more than max_distance {config.max_distance:g} m from the reference position"
    note = fault_note(faults, t_stop)
    msg = f"{status.value} at t = {t_stop:.4g} s{', ' + note if note else ''}: {cause}"
    if status is SimStatus.DIVERGED and not note:
        msg += "; the closed loop is probably unstable (check the gains and their signs)"
    return msg


@dataclass
class SimResult:
    """The outcome of one simulation, sampled at the physics rate.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Time, s.
    x : numpy.ndarray, shape (n, 12)
        State, thesis order (:data:`quadlab.STATE_NAMES`).
    u : numpy.ndarray, shape (n, 4)
        Inputs applied to the model over ``[t_k, t_k+1)``: U1 N, U2 N, U3 N, U4 N m.
    u_cmd : numpy.ndarray, shape (n, 4)
        Controller commands (held between control instants).
    w : numpy.ndarray, shape (n, 4)
        Rotor speeds, rad/s (with ideal actuators: the speeds the mixer would need,
        floored at 0).
    saturated : numpy.ndarray of bool, shape (n, 4)
        Rotors clipped (``"rotors"``) or that would be (``"ideal"``).
    reference : numpy.ndarray, shape (n, 6)
        References ``[x, y, z, phi, theta, psi]`` in force; phi/theta are the
        set-points actually used (from the position loop when it is on).
    status : SimStatus
    message : str
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    u_cmd: NDArray[np.float64]
    w: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    reference: NDArray[np.float64]
    status: SimStatus
    message: str
    vehicle: Vehicle
    frame: str
    config: SimConfig
    name: str = "simulation"
    position_loop: bool = False
    notes: list[str] = field(default_factory=list)
    trajectory: Any = None
    #: the estimator's estimate (n x 12, thesis order; held over each control period; the
    #: controllers read it through the output filter, ``output_tau``) and its one-sigma (NaN
    #: without a covariance); None when it flew on the truth
    estimate: NDArray[np.float64] | None = None
    estimate_std: NDArray[np.float64] | None = None
    estimator: str = "truth"
    #: the estimate at the control instants: t, x, estimate, std, nees, converge_time
    estimation_trace: dict[str, Any] | None = None

    def estimation_metrics(self) -> dict[str, Any] | None:
        """RMS error per state after convergence, mean NEES, chi-square band and two-sigma
        coverage (:func:`quadlab.estimation.estimation_metrics`); None on the truth.
        """
        tr = self.estimation_trace
        if tr is None:
            return None
        from ..estimation import estimation_metrics

        out = estimation_metrics(tr["t"], tr["x"], tr["estimate"], tr["std"], tr["nees"],
                                 tr["converge_time"])
        out["estimator"] = self.estimator
        return out

    def tracking(self, skip: float = 0.0) -> dict[str, float] | None:
        """RMS/maximum position error and RMS heading error against the trajectory (None
        without one); see :func:`quadlab.simulation.trajectory.tracking_metrics`.
        """
        if self.trajectory is None:
            return None
        from .trajectory import tracking_metrics

        return tracking_metrics(self.t, self.x[:, [0, 2, 4]], self.x[:, 10], self.trajectory,
                                skip=skip)

    @property
    def ok(self) -> bool:
        """True if the run completed."""
        return self.status is SimStatus.COMPLETED

    #: loop name -> (reference column, state column), from the one loop table
    LOOP_CHANNELS = {name: (lp.reference, lp.state) for name, lp in LOOP_TABLE.items()}

    def metrics(self) -> dict[str, Any]:
        """Step metrics per loop (``x, y, z, roll, pitch, yaw``), from the last reference step.

        Loops whose reference never changes get NaN for the relative criteria.
        """
        from ..metrics import StepMetrics, step_metrics

        out = {}
        for loop, (rc, sc) in self.LOOP_CHANNELS.items():
            r = self.reference[:, rc]
            y = self.x[:, sc]
            changes = np.nonzero(np.abs(np.diff(r)) > 0)[0]
            if changes.size == 0 or (loop in ("roll", "pitch") and self.position_loop):
                k0 = 0  # a set-point that moves continuously is measured from t = 0
            else:
                k0 = int(changes[-1] + 1)
            initial = float(y[k0]) if k0 < y.size else math.nan
            n = y.size - k0
            if n < 2 or not (math.isfinite(initial) and math.isfinite(float(r[-1]))):
                # a run that stopped at its first step (or before the last reference step)
                nan = math.nan
                out[loop] = StepMetrics(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                                        reason=f"the run stopped after {max(n, 0)} sample(s) "
                                        "of this step: no response to measure")
                continue
            out[loop] = step_metrics(self.t[k0:] - self.t[k0], y[k0:], float(r[-1]),
                                     initial=initial)
        return out

    def peak_commands(self) -> dict[str, dict[str, float]]:
        """Largest |command| per input next to what the rotors can deliver."""
        lower, upper = input_range(self.vehicle, self.frame)
        out = {}
        for i, name in enumerate(INPUT_NAMES):
            out[name] = {
                "peak_abs": float(np.max(np.abs(self.u_cmd[:, i]))) if len(self.t) else 0.0,
                "rotor_max": float(upper[i]),
                "rotor_min": float(lower[i]),
            }
        return out

    def saturation_fraction(self) -> float:
        """Fraction of samples with at least one rotor saturated (or needing to be)."""
        return float(np.mean(self.saturated.any(axis=1))) if len(self.t) else 0.0

    def columns(self) -> tuple[list[str], NDArray[np.float64]]:
        """Column names and the 2-D array behind :meth:`to_csv` / :meth:`to_dataframe`."""
        names = (
            ["t"] + list(STATE_NAMES) + list(INPUT_NAMES)
            + [f"{n}_cmd" for n in INPUT_NAMES] + [f"w{k}" for k in range(1, 5)]
            + [f"sat{k}" for k in range(1, 5)] + [f"ref_{n}" for n in REFERENCE_NAMES]
        )  # fmt: skip
        data = np.column_stack(
            [self.t, self.x, self.u, self.u_cmd, self.w, self.saturated.astype(float),
             self.reference]
        )
        if self.estimate is not None and self.estimate_std is not None:  # an estimator on
            names += [f"est_{n}" for n in STATE_NAMES] + [f"std_{n}" for n in STATE_NAMES]
            data = np.column_stack([data, self.estimate, self.estimate_std])
        return names, data

    def to_csv(self, path: str | Path) -> Path:
        """Write the time series as CSV (SI units; header names the columns)."""
        names, data = self.columns()
        path = Path(path)
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
        return path

    def to_dataframe(self) -> Any:
        """The time series as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe() needs pandas: pip install pandas") from exc
        names, data = self.columns()
        return pd.DataFrame(data, columns=names)


