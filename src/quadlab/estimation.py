"""State estimation in the loop: the estimator's settings and the statistics of its estimate.

``[estimator] type = "truth" | "complementary" | "ekf"`` (``docs/estimation.md``): the
controllers fly on the true state (the default, the thesis's set-up), on a complementary
(Mahony) attitude filter with fixed-gain GPS/barometer corrections of position and
velocity, or on an error-state (multiplicative quaternion) EKF of position, velocity,
attitude and the gyro and accelerometer biases (15 error states). The filters are the
numba kernels of :mod:`quadlab._engine.estimator`, run inside the compiled loop for single
runs and batches; the sensors are :mod:`quadlab.sensors`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .frames import STATE_NAMES
from .sensors import Sensors

ESTIMATORS = ("truth", "complementary", "ekf")


@dataclass(frozen=True)
class Estimator:
    """The estimator and its start.

    Attributes
    ----------
    type : {"truth", "complementary", "ekf"}
    initial_attitude_error : tuple of 3 floats
        The estimate's initial attitude error (rad, a rotation vector in the body frame).
    attitude_std, position_std, velocity_std, gyro_bias_std, accel_bias_std : float
        The EKF's initial one-sigma: rad, m, m/s, rad/s, m/s^2.
    converge_time : float
        s; the statistics (RMS error, NEES, coverage) count from this time on.
    kp, ki : float
        The complementary filter's attitude gains (1/s and 1/s^2).
    position_gain : float
        The complementary filter's fraction of a GPS/barometer residual applied per fix.
    output_tau : float
        s; the output filter's time constant: the controllers read the filter's estimate
        less the corrections of its updates (position, velocity, attitude) not yet let in,
        which decay as ``exp(-t / output_tau)`` (as PX4's EKF2 output predictor,
        ``EKF2_TAU_POS``/``EKF2_TAU_VEL``, 0.25 s): a GPS fix moves the controllers'
        position smoothly instead of in a step their derivative terms would turn into a tilt
        kick. 0: the controllers read the filter's estimate itself.
    """

    type: str = "truth"
    initial_attitude_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_std: float = 0.1
    position_std: float = 1.0
    velocity_std: float = 0.5
    gyro_bias_std: float = 0.01
    accel_bias_std: float = 0.2
    converge_time: float = 2.0
    kp: float = 1.0
    ki: float = 0.05
    position_gain: float = 0.1
    output_tau: float = 0.25

    def __post_init__(self) -> None:
        if self.type not in ESTIMATORS:
            raise InputError(f"estimator.type must be one of {', '.join(ESTIMATORS)}, got "
                             f"{self.type!r}")
        for name in ("attitude_std", "position_std", "velocity_std", "gyro_bias_std",
                     "accel_bias_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"estimator.{name} must be > 0, got {v!r}")
        for name in ("converge_time", "kp", "ki", "position_gain", "output_tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"estimator.{name} must be >= 0, got {v!r}")
        if not all(math.isfinite(v) for v in self.initial_attitude_error):
            raise InputError("estimator.initial_attitude_error must be finite")


@dataclass(frozen=True)
class Estimation:
    """The sensors and the estimator of a run (``simulate_loop(..., estimation=...)``)."""

    sensors: Sensors = field(default_factory=Sensors)
    estimator: Estimator = field(default_factory=Estimator)

    @property
    def active(self) -> bool:
        """True when the controller flies on an estimate (not the truth)."""
        return self.estimator.type != "truth"

    def check(self, model: str) -> None:
        """An InputError naming the key when the estimator lacks a sensor it needs, or the
        plant is not the quaternion plant (whose specific force the IMU reads).
        """
        if not self.active:
            if self.sensors.faults:
                raise InputError("faults.sensor needs [estimator] type = 'complementary' or "
                                 "'ekf' (on the truth the sensors feed nothing)")
            return
        kind = self.estimator.type
        for need in ("imu", "gps"):
            if getattr(self.sensors, need) is None:
                raise InputError(f"estimator.type = {kind!r} needs [sensors] {need} (the "
                                 f"{'attitude' if need == 'imu' else 'position'} it fuses)")
        if model != "quaternion":
            raise InputError(f"estimator.type = {kind!r} runs with simulation.model = "
                             f"'quaternion' (the IMU reads its specific force), got {model!r}")


def estimation_metrics(t: NDArray[np.float64], x: NDArray[np.float64],
                       estimate: NDArray[np.float64], std: NDArray[np.float64],
                       nees: NDArray[np.float64], converge_time: float) -> dict[str, Any]:
    """RMS error per state from ``converge_time`` on, the mean NEES (9 degrees of freedom:
    position, velocity, attitude), the fraction of NEES samples inside the two-sided 95 %
    chi-square band, and the two-sigma coverage per state (the EKF's; NaN without a
    covariance). The arrays are those of the control instants (``SimResult.estimation``).
    """
    from scipy.stats import chi2

    keep = t >= converge_time - 1e-9
    err = estimate[keep] - x[keep]
    for c in (6, 10):
        err[:, c] = (err[:, c] + math.pi) % (2 * math.pi) - math.pi
    rms = {name: float(np.sqrt(np.mean(err[:, i] ** 2))) if keep.any() else math.nan
           for i, name in enumerate(STATE_NAMES)}
    cover = {name: (float(np.mean(np.abs(err[:, i]) <= 2 * std[keep, i]))
                    if keep.any() and np.all(np.isfinite(std[keep, i])) else math.nan)
             for i, name in enumerate(STATE_NAMES)}
    n = nees[keep]
    lo, hi = chi2.ppf(0.025, 9), chi2.ppf(0.975, 9)
    ok = n.size > 0 and np.all(np.isfinite(n))
    return {
        "converge_time": converge_time,
        "samples": int(keep.sum()),
        "rms": rms,
        "rms_horizontal": float(math.hypot(rms["x"], rms["y"])),
        "nees_mean": float(n.mean()) if ok else math.nan,
        "nees_dof": 9,
        "nees_in_band": float(np.mean((n >= lo) & (n <= hi))) if ok else math.nan,
        "nees_band": [float(lo), float(hi)],
        "coverage_2sigma": cover,
    }


def flight_cost(flown: Any, truth: Any, after: float = 3.0) -> dict[str, float]:
    """What flying on an estimate costs a flight (``docs/estimation.md``): from ``after``
    seconds on (to 0.5 s before the end), the RMS of the true roll and pitch of ``flown``
    (a :class:`~quadlab.SimResult` flown on an estimator) less those of ``truth`` (the same
    flight flown on the true state), in degrees; their jitter, the same of the difference
    less its 0.5 s moving mean (what is faster than about 2 Hz); and the RMS difference of the
    roll and pitch commands ``U2``, ``U3`` (N).
    """
    if flown.x.shape != truth.x.shape:
        raise InputError(f"flight_cost: the flights have {len(flown.t)} and {len(truth.t)} "
                         "samples: compare two flights of the same scenario that completed")
    n = max(1, int(round(0.5 / flown.config.dt)))
    keep = (flown.t >= after - 1e-9) & (flown.t <= flown.t[-1] - 0.5 + 1e-9)
    if not keep.any():
        raise InputError(f"flight_cost: after = {after:g} s leaves no samples")
    d = np.degrees(flown.x[:, [6, 8]] - truth.x[:, [6, 8]])
    kernel = np.ones(n) / n
    fast = d - np.column_stack([np.convolve(d[:, j], kernel, mode="same") for j in (0, 1)])
    du = flown.u[:, 1:3] - truth.u[:, 1:3]

    def rms(a: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.sqrt(np.mean(a[keep] ** 2, axis=0))

    (roll, pitch), (jr, jp), (u2, u3) = rms(d), rms(fast), rms(du)
    return {"roll": float(roll), "pitch": float(pitch), "roll_jitter": float(jr),
            "pitch_jitter": float(jp), "u2": float(u2), "u3": float(u3)}
