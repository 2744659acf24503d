"""Reference trajectories: waypoints with minimum-jerk or minimum-snap segments, circle,
helix and figure-eight, with velocity and acceleration feed-forward.

A trajectory gives, at any time ``t``, the position, velocity and acceleration of the
reference (world frame, SI) and a heading::

    traj = Circle(radius=1.0, period=8.0, z=1.0)
    p, v, a, psi = traj(2.0)

:meth:`Trajectory.schedule` samples it at the control instants into a
:class:`~quadlab.sim.ReferenceSchedule` (zero-order hold, what the built-in controllers
see); controllers that use feed-forward take the trajectory object itself.

Segment polynomials between waypoints ``p0 -> p1`` over ``T`` seconds, at rest at both
ends (``s = t/T``):

* minimum jerk (degree 5): ``p0 + (p1 - p0)(10 s^3 - 15 s^4 + 6 s^5)``;
* minimum snap (degree 7): ``p0 + (p1 - p0)(35 s^4 - 84 s^5 + 70 s^6 - 20 s^7)``.

(These are the optimal rest-to-rest profiles for each segment; a joint optimisation
through the waypoints without stops is not done.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Trajectory", "Waypoints", "Circle", "Helix", "FigureEight", "tracking_metrics"]

# coefficients of the rest-to-rest profiles in s = t/T
_PROFILES = {
    "min-jerk": np.array([0, 0, 0, 10, -15, 6], dtype=float),
    "min-snap": np.array([0, 0, 0, 0, 35, -84, 70, -20], dtype=float),
}


class Trajectory:
    """Base class: ``__call__(t) -> (position, velocity, acceleration, psi)``."""

    def __call__(self, t: float) -> tuple[NDArray, NDArray, NDArray, float]:  # pragma: no cover
        """Position, velocity, acceleration (world frame, SI) and heading at ``t``."""
        raise NotImplementedError

    def sample(self, times: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Position, velocity, acceleration (n x 3) and heading (n,) at ``times``."""
        out = [self(float(t)) for t in np.asarray(times, dtype=float)]
        return (np.array([o[0] for o in out]), np.array([o[1] for o in out]),
                np.array([o[2] for o in out]), np.array([o[3] for o in out]))

    def schedule(self, duration: float, h: float = 0.01):
        """The references at every control instant ``i h`` as a ReferenceSchedule."""
        from .sim import ReferenceSchedule

        n = int(round(duration / h))
        times = np.arange(n) * h
        p, _, _, psi = self.sample(times)
        steps = {"x": [], "y": [], "z": [], "psi": []}
        for i, t in enumerate(times):
            for c, name in enumerate(("x", "y", "z")):
                steps[name].append((t, p[i, c]))
            steps["psi"].append((t, psi[i]))
        p0 = p[0]
        return ReferenceSchedule(initial=(p0[0], p0[1], p0[2], 0.0, 0.0, psi[0]), steps=steps)


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """Rest-to-rest segments through waypoints ``[[t, x, y, z, psi], ...]`` (times increasing).

    Attributes
    ----------
    points : sequence of (t, x, y, z, psi)
    kind : {"min-jerk", "min-snap"}
    """

    points: tuple[tuple[float, float, float, float, float], ...]
    kind: str = "min-jerk"
    _t: NDArray = field(init=False, repr=False, compare=False)
    _q: NDArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 5 or pts.shape[0] < 2:
            raise ValueError("waypoints need at least 2 rows [t, x, y, z, psi]")
        if not np.all(np.isfinite(pts)) or np.any(np.diff(pts[:, 0]) <= 0):
            raise ValueError("waypoint times must be finite and strictly increasing")
        if self.kind not in _PROFILES:
            raise ValueError(f"kind must be one of {', '.join(_PROFILES)}, got {self.kind!r}")
        object.__setattr__(self, "_t", pts[:, 0])
        object.__setattr__(self, "_q", pts[:, 1:])

    def __call__(self, t: float) -> tuple[NDArray, NDArray, NDArray, float]:
        """The segment's polynomial at ``t`` (held at the first and last waypoint outside)."""
        ts, qs = self._t, self._q
        if t <= ts[0]:
            return qs[0, :3].copy(), np.zeros(3), np.zeros(3), float(qs[0, 3])
        if t >= ts[-1]:
            return qs[-1, :3].copy(), np.zeros(3), np.zeros(3), float(qs[-1, 3])
        k = int(np.searchsorted(ts, t, side="right") - 1)
        T = ts[k + 1] - ts[k]
        s = (t - ts[k]) / T
        c = _PROFILES[self.kind]
        powers = np.arange(c.size)
        f = float(np.sum(c * s**powers))
        df = float(np.sum(c[1:] * powers[1:] * s ** (powers[1:] - 1))) / T
        ddf = float(np.sum(c[2:] * powers[2:] * (powers[2:] - 1) * s ** (powers[2:] - 2))) / T**2
        d = qs[k + 1] - qs[k]
        return qs[k, :3] + d[:3] * f, d[:3] * df, d[:3] * ddf, float(qs[k, 3] + d[3] * f)


@dataclass(frozen=True)
class Circle(Trajectory):
    """A horizontal circle of ``radius`` about ``center`` at height ``z``, one lap per
    ``period`` seconds (counter-clockwise seen from +z), starting at ``center + (r, 0)``.
    The heading stays ``psi``. Starts at full speed: add a ramp (``ramp``, s) to ease in.
    """

    radius: float = 1.0
    period: float = 10.0
    z: float = 1.0
    center: tuple[float, float] = (0.0, 0.0)
    psi: float = 0.0
    ramp: float = 0.0

    def __post_init__(self) -> None:
        for name in ("radius", "period"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0")
        if not (math.isfinite(self.ramp) and self.ramp >= 0):
            raise ValueError("ramp must be >= 0 s")

    def _phase(self, t: float) -> tuple[float, float, float]:
        """Angle, angular rate and angular acceleration (a smooth ramp-up if ramp > 0)."""
        w = 2 * math.pi / self.period
        if self.ramp <= 0 or t >= self.ramp:
            t0 = 0.5 * self.ramp if self.ramp > 0 else 0.0
            return w * (t - t0), w, 0.0
        if t <= 0:
            return 0.0, 0.0, 0.0
        # rate ramps as w (3 s^2 - 2 s^3), s = t / ramp: angle is its integral
        s = t / self.ramp
        rate = w * (3 * s**2 - 2 * s**3)
        acc = w * (6 * s - 6 * s**2) / self.ramp
        ang = w * self.ramp * (s**3 - 0.5 * s**4)
        return ang, rate, acc

    def __call__(self, t: float) -> tuple[NDArray, NDArray, NDArray, float]:
        """The point on the circle at ``t``."""
        th, w, dw = self._phase(t)
        r = self.radius
        c, s = math.cos(th), math.sin(th)
        p = np.array([self.center[0] + r * c, self.center[1] + r * s, self.z])
        v = np.array([-r * s * w, r * c * w, 0.0])
        a = np.array([-r * c * w * w - r * s * dw, -r * s * w * w + r * c * dw, 0.0])
        return p, v, a, self.psi


@dataclass(frozen=True)
class Helix(Circle):
    """A :class:`Circle` climbing at ``climb_rate`` m/s from height ``z``."""

    climb_rate: float = 0.1

    def __call__(self, t: float) -> tuple[NDArray, NDArray, NDArray, float]:
        """The circle's point at ``t``, raised by the climb."""
        p, v, a, psi = super().__call__(t)
        p[2] = self.z + self.climb_rate * max(t, 0.0)
        v[2] = self.climb_rate if t > 0 else 0.0
        return p, v, a, psi


@dataclass(frozen=True)
class FigureEight(Trajectory):
    """A horizontal figure-eight (lemniscate of Gerono): ``x = a sin(wt)``,
    ``y = a sin(wt) cos(wt)``, at height ``z``, one figure per ``period`` s.
    """

    size: float = 1.0
    period: float = 12.0
    z: float = 1.0
    psi: float = 0.0

    def __call__(self, t: float) -> tuple[NDArray, NDArray, NDArray, float]:
        """The lemniscate's point at ``t``."""
        w = 2 * math.pi / self.period
        A = self.size
        s, c = math.sin(w * t), math.cos(w * t)
        p = np.array([A * s, A * s * c, self.z])
        v = np.array([A * w * c, A * w * (c * c - s * s), 0.0])
        a = np.array([-A * w * w * s, -4 * A * w * w * s * c, 0.0])
        return p, v, a, self.psi


def tracking_metrics(t: ArrayLike, position: ArrayLike, psi: ArrayLike, traj: Trajectory,
                     skip: float = 0.0) -> dict[str, float]:
    """RMS and maximum position error (m) and RMS heading error (rad) after ``skip`` s."""
    t = np.asarray(t, dtype=float)
    position = np.asarray(position, dtype=float)
    psi = np.asarray(psi, dtype=float)
    keep = t >= skip
    p_ref, _, _, psi_ref = traj.sample(t[keep])
    err = np.linalg.norm(position[keep] - p_ref, axis=1)
    dpsi = np.arctan2(np.sin(psi[keep] - psi_ref), np.cos(psi[keep] - psi_ref))
    return {"rms_position_error": float(np.sqrt(np.mean(err**2))),
            "max_position_error": float(np.max(err)),
            "rms_heading_error": float(np.sqrt(np.mean(dpsi**2)))}
