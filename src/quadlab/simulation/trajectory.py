"""Reference trajectories: waypoints with minimum-jerk or minimum-snap segments, circle,
helix and figure-eight, with velocity and acceleration feed-forward.

A trajectory gives, at any time ``t``, the position, velocity and acceleration of the
reference (world frame, SI) and a heading::

    traj = Circle(radius=1.0, period=8.0, z=1.0)
    p, v, a, psi = traj(2.0)

:meth:`Trajectory.schedule` samples it at the control instants into a
:class:`~quadlab.ReferenceSchedule` (zero-order hold, what the built-in controllers
see); controllers that use feed-forward take the trajectory object itself.

Waypoints ``q_0 .. q_n`` at times ``t_0 < .. < t_n`` (segment durations ``T_i``) are
joined, per axis (x, y, z, psi), by one piecewise polynomial ``p`` of degree ``2k - 1``
(``k = 3`` minimum jerk, degree 5; ``k = 4`` minimum snap, degree 7):

* ``continuity = "smooth"`` (the default): the minimiser of ``J = integral (d^k p/dt^k)^2 dt``
  subject to ``p(t_i) = q_i``, derivatives ``1 .. k-1`` continuous at the interior
  waypoints and zero at both ends (rest). It is solved in closed form as the KKT system
  of this equality-constrained QP with the segment times fixed,
  ``[[2H, A^T], [A, 0]] [c; lambda] = [0; b]`` (``H`` the block-diagonal cost Hessian of
  the coefficients ``c``, ``A c = b`` the constraints). Its optimum is smoother than
  imposed (the Euler-Lagrange conditions of ``J``): every derivative up to ``2k - 2`` is
  continuous, to snap for minimum jerk and to the 6th derivative for minimum snap (the
  trajectory of Mellinger and Kumar, 2011, with this degree).
* ``continuity = "rest"``: the previous behaviour, each segment the optimal rest-to-rest
  profile (``s = (t - t_i)/T_i``), stopping at every waypoint:
  minimum jerk ``q_i + (q_{i+1} - q_i)(10 s^3 - 15 s^4 + 6 s^5)``, minimum snap
  ``q_i + (q_{i+1} - q_i)(35 s^4 - 84 s^5 + 70 s^6 - 20 s^7)``.

Time allocation: ``allocation = "fixed"`` keeps the waypoint times;
``allocation = "optimal"`` keeps the first and last times and moves the interior ones to
minimise the summed cost of x, y and z for that total time (``scipy.optimize.minimize`` on
the segment-time fractions). :func:`check_feasibility` computes the thrust and tilt a
trajectory needs from its acceleration (differential flatness) and reports where and by how
much they exceed a vehicle's rotors or a tilt limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError

if TYPE_CHECKING:  # annotations only (imported where it is used at run time)
    from ..vehicle import Vehicle
    from .inputs import ReferenceSchedule

#: a float64 array (SI values)
_F64Array = NDArray[np.float64]

__all__ = ["Trajectory", "Waypoints", "Circle", "Helix", "FigureEight", "tracking_metrics",
           "minimum_derivative", "check_feasibility", "FeasibilityReport", "Violation",
           "InfeasibleTrajectoryError"]

# coefficients of the rest-to-rest profiles in s = t/T
_PROFILES = {
    "min-jerk": np.array([0, 0, 0, 10, -15, 6], dtype=float),
    "min-snap": np.array([0, 0, 0, 0, 35, -84, 70, -20], dtype=float),
}
# the derivative whose squared integral each kind minimises
_ORDER = {"min-jerk": 3, "min-snap": 4}
CONTINUITY = ("smooth", "rest")
ALLOCATION = ("fixed", "optimal")


def _falling(n: _F64Array, r: int) -> _F64Array:
    """``n (n-1) .. (n-r+1)`` elementwise (the r-th derivative factor of ``s^n``)."""
    out = np.ones_like(n, dtype=float)
    for j in range(r):
        out = out * (n - j)
    return out


def _unit_hessian(k: int, m: int) -> _F64Array:
    """``H1[i, j] = integral_0^1 (d^k s^i/ds^k)(d^k s^j/ds^k) ds`` for ``i, j < m``."""
    n = np.arange(m, dtype=float)
    f = _falling(n, k)
    e = n[:, None] + n[None, :] - 2 * k + 1
    with np.errstate(divide="ignore", invalid="ignore"):
        H = np.where((n[:, None] >= k) & (n[None, :] >= k), np.outer(f, f) / e, 0.0)
    return H


def _row(m: int, r: int, s: float) -> _F64Array:
    """d^r/ds^r of ``[s^0 .. s^(m-1)]`` at ``s`` (0 or 1)."""
    n = np.arange(m, dtype=float)
    f = _falling(n, r)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n >= r, f * np.power(s, np.maximum(n - r, 0)), 0.0)


def minimum_derivative(durations: ArrayLike, values: ArrayLike, k: int = 4,
                       continuity: str = "smooth") -> tuple[_F64Array, float | _F64Array]:
    """Coefficients and cost of the minimum-``k``-th-derivative polynomial through ``values``.

    Parameters
    ----------
    durations : (n,) array
        Segment times ``T_i`` (s), all > 0.
    values : (n + 1,) or (n + 1, p) array
        The waypoint values ``q_0 .. q_n`` of one axis (or of ``p`` axes, solved together:
        the system is the same for every axis).
    k : int
        3 for minimum jerk, 4 for minimum snap (the polynomials have degree ``2k - 1``).
    continuity : {"smooth", "rest"}
        ``"smooth"``: the KKT solution of the QP described in the module docstring;
        ``"rest"``: every segment the rest-to-rest profile.

    Returns
    -------
    coefficients : (n, 2k) array, or (n, 2k, p)
        Segment ``i`` is ``sum_j c[i, j] s^j`` with ``s = (t - t_i) / T_i`` in [0, 1].
    cost : float, or (p,) array
        ``integral (d^k p/dt^k)^2 dt`` over the whole trajectory (units^2 / s^(2k-1)).
    """
    T = np.asarray(durations, dtype=float)
    q = np.asarray(values, dtype=float)
    n, m = T.size, 2 * k
    if k not in (3, 4):
        raise InputError(f"k must be 3 (minimum jerk) or 4 (minimum snap), got {k}")
    if T.ndim != 1 or n == 0 or q.shape[:1] != (n + 1,) or q.ndim > 2 or not np.all(T > 0):
        raise InputError("need n > 0 positive durations and n + 1 values")
    q2 = q.reshape(n + 1, -1)
    H1 = _unit_hessian(k, m)
    if continuity == "rest":
        prof = _PROFILES[{3: "min-jerk", 4: "min-snap"}[k]]  # prof[0] = 0, sum(prof) = 1
        c = np.diff(q2, axis=0)[:, None, :] * prof[None, :, None]
        c[:, 0, :] = q2[:-1]
    elif continuity == "smooth":
        # cost: sum_i T_i^(1-2k) c_i^T H1 c_i (d/dt = d/ds / T_i); scaled to a unit time
        # scale for conditioning: derivatives are written as d^r/dt^r * tau^r
        tau = float(np.mean(T))
        rows, rhs = [], []

        def seg_row(i: int, r: int, s: float) -> _F64Array:
            row = np.zeros(n * m)
            row[i * m:(i + 1) * m] = _row(m, r, s) * (tau / T[i]) ** r
            return row

        for i in range(n):  # positions at both ends of every segment
            rows += [seg_row(i, 0, 0.0), seg_row(i, 0, 1.0)]
            rhs += [q2[i], q2[i + 1]]
        for r in range(1, k):
            for i in range(n - 1):  # derivatives 1 .. k-1 continuous at interior waypoints
                rows.append(seg_row(i, r, 1.0) - seg_row(i + 1, r, 0.0))
                rhs.append(np.zeros(q2.shape[1]))
            rows += [seg_row(0, r, 0.0), seg_row(n - 1, r, 1.0)]  # rest at both ends
            rhs += [np.zeros(q2.shape[1])] * 2
        A, b = np.array(rows), np.array(rhs)
        Hs = np.zeros((n * m, n * m))
        for i in range(n):
            Hs[i * m:(i + 1) * m, i * m:(i + 1) * m] = (tau / T[i]) ** (2 * k - 1) * H1
        nc = A.shape[0]
        K = np.block([[2 * Hs, A.T], [A, np.zeros((nc, nc))]])
        sol = np.linalg.solve(K, np.vstack([np.zeros((n * m, q2.shape[1])), b]))
        c = sol[: n * m].reshape(n, m, -1)
    else:
        raise InputError(f"continuity must be one of {', '.join(CONTINUITY)}, got {continuity!r}")
    cost = np.zeros(c.shape[2])
    for i in range(n):
        cost += T[i] ** (1 - 2 * k) * np.einsum("ja,jl,la->a", c[i], H1, c[i])
    if q.ndim == 1:
        return c[:, :, 0], float(cost[0])
    return c, np.asarray(cost, dtype=float)


def _allocate(T: _F64Array, q: _F64Array, k: int, continuity: str) -> _F64Array:
    """Segment times with the same total minimising the summed x, y, z cost."""
    from scipy.optimize import minimize

    total = float(np.sum(T))

    def times(z: _F64Array) -> _F64Array:
        w = np.exp(np.concatenate([[0.0], z]) - np.max(np.concatenate([[0.0], z])))
        out: _F64Array = total * w / np.sum(w)
        return out

    def cost(z: _F64Array) -> float:
        return float(np.sum(minimum_derivative(times(z), q[:, :3], k, continuity)[1]))

    if T.size < 2:
        return T
    z0 = np.log(T[1:] / T[0])
    j0 = cost(z0)
    if not j0 > 0:  # no x, y, z motion: nothing to allocate
        return T
    res = minimize(lambda z: math.log(cost(z) / j0), z0, method="BFGS",
                   options={"gtol": 1e-9, "maxiter": 500})
    return times(res.x) if cost(res.x) <= j0 else T


class Trajectory:
    """Base class: ``__call__(t) -> (position, velocity, acceleration, psi)``."""

    def __call__(  # pragma: no cover
        self, t: float
    ) -> tuple[_F64Array, _F64Array, _F64Array, float]:
        """Position, velocity, acceleration (world frame, SI) and heading at ``t``."""
        raise NotImplementedError

    def sample(self, times: ArrayLike) -> tuple[_F64Array, _F64Array, _F64Array, _F64Array]:
        """Position, velocity, acceleration (n x 3) and heading (n,) at ``times``."""
        out = [self(float(t)) for t in np.asarray(times, dtype=float)]
        return (np.array([o[0] for o in out]), np.array([o[1] for o in out]),
                np.array([o[2] for o in out]), np.array([o[3] for o in out]))

    def schedule(self, duration: float, h: float = 0.01) -> ReferenceSchedule:
        """The references at every control instant ``i h`` as a ReferenceSchedule."""
        from .inputs import ReferenceSchedule

        n = int(round(duration / h))
        times = np.arange(n) * h
        p, _, _, psi = self.sample(times)
        steps: dict[str, list[tuple[float, float]]] = {"x": [], "y": [], "z": [], "psi": []}
        for i, t in enumerate(times):
            for c, name in enumerate(("x", "y", "z")):
                steps[name].append((t, p[i, c]))
            steps["psi"].append((t, psi[i]))
        p0 = p[0]
        return ReferenceSchedule(initial=(p0[0], p0[1], p0[2], 0.0, 0.0, psi[0]), steps=steps)


#: The most waypoints of a smooth minimum-derivative trajectory (its one dense system: 200
#: waypoints of minimum snap take about 130 MB and under a second here).
MAX_SMOOTH_WAYPOINTS = 200


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """A minimum-jerk or minimum-snap trajectory through waypoints ``[[t, x, y, z, psi], ...]``.

    Attributes
    ----------
    points : sequence of (t, x, y, z, psi)
        Times (s, strictly increasing), positions (m, world frame) and heading (rad).
    kind : {"min-jerk", "min-snap"}
        The derivative whose squared integral is minimised (3rd or 4th).
    continuity : {"smooth", "rest"}
        ``"smooth"`` (default): one polynomial through all waypoints, derivatives up to
        ``2k - 2`` continuous, at rest only at the two ends; ``"rest"``: stop at every
        waypoint (the rest-to-rest profile per segment, quadlab's behaviour before).
    allocation : {"fixed", "optimal"}
        ``"fixed"`` (default): pass the waypoints at their times; ``"optimal"``: keep the
        first and last times and choose the interior ones that minimise the cost (see
        :attr:`times`).
    max_speed, max_acceleration : float or None
        Limits on ``|v|`` (m/s) and ``|a|`` (m/s^2) of the position: the waypoint times
        (after ``allocation``) are scaled uniformly from the first one, by the factor that
        makes the trajectory as fast as both limits allow (speeds scale as ``1/k``,
        accelerations as ``1/k^2``; the path and the optimal coefficients are unchanged by
        a uniform scaling). The given times then set the proportions only.

    Examples
    --------
    >>> w = Waypoints(((0, 0, 0, 1, 0), (2, 1, 0, 1, 0), (4, 1, 1, 1, 0)), "min-snap")
    >>> bool(abs(w.derivative(2.0, 1)[0]) > 0.1)  # does not stop at the middle waypoint
    True
    """

    points: tuple[tuple[float, float, float, float, float], ...]
    kind: str = "min-jerk"
    continuity: str = "smooth"
    allocation: str = "fixed"
    max_speed: float | None = None
    max_acceleration: float | None = None
    _t: _F64Array = field(init=False, repr=False, compare=False)
    _q: _F64Array = field(init=False, repr=False, compare=False)
    _c: _F64Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 5 or pts.shape[0] < 2:
            raise InputError("waypoints need at least 2 rows [t, x, y, z, psi]")
        if not np.all(np.isfinite(pts)) or np.any(np.diff(pts[:, 0]) <= 0):
            raise InputError("waypoint times must be finite and strictly increasing")
        if self.kind not in _PROFILES:
            raise InputError(f"kind must be one of {', '.join(_PROFILES)}, got {self.kind!r}")
        if self.continuity not in CONTINUITY:
            raise InputError(f"continuity must be one of {', '.join(CONTINUITY)}, "
                             f"got {self.continuity!r}")
        if self.allocation not in ALLOCATION:
            raise InputError(f"allocation must be one of {', '.join(ALLOCATION)}, "
                             f"got {self.allocation!r}")
        if self.continuity == "smooth" and pts.shape[0] > MAX_SMOOTH_WAYPOINTS:
            raise InputError(
                f"{pts.shape[0]} waypoints: the smooth solve takes at most "
                f"{MAX_SMOOTH_WAYPOINTS} (one dense system over every segment, its memory "
                "growing with the square of their number); split the path, or use "
                "continuity = 'rest'")
        k = _ORDER[self.kind]
        t, q = pts[:, 0], pts[:, 1:]
        if self.allocation == "optimal":
            t = t[0] + np.concatenate([[0.0], np.cumsum(_allocate(np.diff(t), q, k,
                                                                  self.continuity))])
            t[-1] = pts[-1, 0]
        for name in ("max_speed", "max_acceleration"):
            lim = getattr(self, name)
            if lim is not None and not (math.isfinite(lim) and lim > 0):
                raise InputError(f"{name} must be a finite number > 0, got {lim!r}")
        T = np.diff(t)
        c = np.moveaxis(minimum_derivative(T, q, k, self.continuity)[0], 2, 0)
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_q", q)
        object.__setattr__(self, "_c", c)
        if self.max_speed is not None or self.max_acceleration is not None:
            v_peak, a_peak = self.peaks()
            factor = 0.0
            if self.max_speed is not None:
                factor = max(factor, v_peak / self.max_speed)
            if self.max_acceleration is not None:
                factor = max(factor, math.sqrt(a_peak / self.max_acceleration))
            if factor == 0.0:
                raise InputError("the waypoints do not move: no time scale meets a limit")
            object.__setattr__(self, "_t", t[0] + factor * (t - t[0]))

    def peaks(self, samples: int = 400) -> tuple[float, float]:
        """The largest ``|v|`` (m/s) and ``|a|`` (m/s^2) of the position, from ``samples``
        points per segment (their ends included).
        """
        m = self._c.shape[2]
        s = np.linspace(0.0, 1.0, samples)
        v_peak = a_peak = 0.0
        for i, T in enumerate(np.diff(self._t)):
            rows_v = np.array([_row(m, 1, x) for x in s]) / T
            rows_a = np.array([_row(m, 2, x) for x in s]) / T**2
            v = rows_v @ self._c[:3, i, :].T
            a = rows_a @ self._c[:3, i, :].T
            v_peak = max(v_peak, float(np.max(np.linalg.norm(v, axis=1))))
            a_peak = max(a_peak, float(np.max(np.linalg.norm(a, axis=1))))
        return v_peak, a_peak

    @property
    def times(self) -> _F64Array:
        """The times (s) at which the trajectory passes the waypoints."""
        return np.copy(self._t)

    @property
    def coefficients(self) -> _F64Array:
        """(4, n, 2k) coefficients: axis (x, y, z, psi), segment, power of ``s``, where
        segment ``i`` is ``sum_j c[a, i, j] s^j`` with ``s = (t - t_i) / T_i``.
        """
        return np.copy(self._c)

    @property
    def cost(self) -> float:
        """``integral (d^k p/dt^k)^2 dt`` summed over x, y and z."""
        k = _ORDER[self.kind]
        H1 = _unit_hessian(k, 2 * k)
        T = np.diff(self._t)
        return float(sum(T[i] ** (1 - 2 * k) * self._c[a, i] @ H1 @ self._c[a, i]
                         for a in range(3) for i in range(T.size)))

    def derivative(self, t: float, order: int = 0) -> _F64Array:
        """The ``order``-th time derivative of ``(x, y, z, psi)`` at ``t`` (held outside)."""
        ts = self._t
        m = self._c.shape[2]
        if t <= ts[0] or t >= ts[-1]:
            if order > 0:
                return np.zeros(4)
            return np.copy(self._q[0] if t <= ts[0] else self._q[-1])
        i = int(np.searchsorted(ts, t, side="right") - 1)
        T = ts[i + 1] - ts[i]
        d: _F64Array = self._c[:, i, :] @ _row(m, order, (t - ts[i]) / T) / T**order
        return d

    def __call__(self, t: float) -> tuple[_F64Array, _F64Array, _F64Array, float]:
        """Position, velocity and acceleration at ``t`` (held at the first and last waypoint
        outside).
        """
        if self.continuity == "smooth":
            ts = self._t
            if t <= ts[0] or t >= ts[-1]:
                q = self._q[0] if t <= ts[0] else self._q[-1]
                return q[:3].copy(), np.zeros(3), np.zeros(3), float(q[3])
            p, v, a = (self.derivative(t, r) for r in range(3))
            return p[:3], v[:3], a[:3], float(p[3])
        return self._rest(t)

    def _rest(self, t: float) -> tuple[_F64Array, _F64Array, _F64Array, float]:
        """The rest-to-rest segment's profile at ``t`` (the pre-"smooth" arithmetic)."""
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
                raise InputError(f"{name} must be > 0")
        if not (math.isfinite(self.ramp) and self.ramp >= 0):
            raise InputError("ramp must be >= 0 s")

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

    def __call__(self, t: float) -> tuple[_F64Array, _F64Array, _F64Array, float]:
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

    def __call__(self, t: float) -> tuple[_F64Array, _F64Array, _F64Array, float]:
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

    def __call__(self, t: float) -> tuple[_F64Array, _F64Array, _F64Array, float]:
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


class InfeasibleTrajectoryError(InputError):
    """A trajectory needs more thrust or tilt than the vehicle has (``.report`` says where)."""

    def __init__(self, report: FeasibilityReport) -> None:
        super().__init__(str(report))
        self.report = report


@dataclass(frozen=True)
class Violation:
    """One interval where a limit is exceeded.

    Attributes
    ----------
    kind : {"thrust-high", "thrust-low", "tilt"}
        Total thrust above ``4 b w_max^2``, below ``4 b w_min^2``, or tilt above the limit.
    start, end : float
        First and last sampled time of the interval (s).
    t_worst : float
        Time of the largest excess (s).
    value, limit : float
        The required value there and the limit (N for thrust, rad for tilt).
    """

    kind: str
    start: float
    end: float
    t_worst: float
    value: float
    limit: float

    @property
    def excess(self) -> float:
        """By how much the limit is exceeded (N or rad, > 0)."""
        return self.limit - self.value if self.kind == "thrust-low" else self.value - self.limit

    def __str__(self) -> str:
        what = {"thrust-high": "thrust above the rotors' maximum (4 b w_max^2)",
                "thrust-low": "thrust below the rotors' minimum (4 b w_min^2)",
                "tilt": "tilt above the limit"}[self.kind]
        if self.kind == "tilt":
            amount = (f"{math.degrees(self.value):.1f} deg vs {math.degrees(self.limit):.1f} "
                      f"deg (by {math.degrees(self.excess):.1f} deg)")
        else:
            amount = f"{self.value:.3f} N vs {self.limit:.3f} N (by {self.excess:.3f} N)"
        return (f"{what} from t = {self.start:.3f} s to {self.end:.3f} s, worst at "
                f"t = {self.t_worst:.3f} s: {amount}")


@dataclass(frozen=True)
class FeasibilityReport:
    """The thrust and tilt a trajectory needs, sampled, and where they exceed the limits.

    Attributes
    ----------
    t : (n,) array
        Sample times (s).
    thrust : (n,) array
        Required total thrust ``|m (a - g_vec)|`` (N), ``g_vec`` gravity in the world frame.
    tilt : (n,) array
        Angle between the required thrust and the world's up axis (rad).
    thrust_min, thrust_max : float
        ``4 b w_min^2`` and ``4 b w_max^2`` (N).
    max_tilt : float
        The tilt limit (rad).
    violations : tuple of Violation
    """

    t: _F64Array
    thrust: _F64Array
    tilt: _F64Array
    thrust_min: float
    thrust_max: float
    max_tilt: float
    violations: tuple[Violation, ...]

    @property
    def ok(self) -> bool:
        """True when no limit is exceeded at any sample."""
        return not self.violations

    def raise_if_infeasible(self) -> FeasibilityReport:
        """Raise :class:`InfeasibleTrajectoryError` unless :attr:`ok`; return self."""
        if not self.ok:
            raise InfeasibleTrajectoryError(self)
        return self

    def __str__(self) -> str:
        head = (f"trajectory needs thrust {self.thrust.min():.3f}..{self.thrust.max():.3f} N "
                f"(rotors give {self.thrust_min:.3f}..{self.thrust_max:.3f} N) and tilt up to "
                f"{math.degrees(self.tilt.max()):.1f} deg (limit "
                f"{math.degrees(self.max_tilt):.1f} deg)")
        if self.ok:
            return head + ": feasible"
        return head + ": infeasible:\n" + "\n".join(f"  {v}" for v in self.violations)


def _intervals(t: _F64Array, bad: NDArray[np.bool_], excess: _F64Array, value: _F64Array,
               limit: float, kind: str) -> list[Violation]:
    out: list[Violation] = []
    idx = np.flatnonzero(bad)
    if idx.size == 0:
        return out
    for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
        w = run[np.argmax(excess[run])]
        out.append(Violation(kind, float(t[run[0]]), float(t[run[-1]]), float(t[w]),
                             float(value[w]), float(limit)))
    return out


def check_feasibility(traj: Trajectory, vehicle: Vehicle, frame: str = "ENU", *,
                      max_tilt: float = math.pi / 2, duration: float | None = None,
                      start: float | None = None, h: float = 0.005,
                      raise_error: bool = False) -> FeasibilityReport:
    """The thrust and tilt ``traj`` needs of ``vehicle``, and where they exceed its limits.

    By differential flatness the thrust vector a point-mass quadrotor must produce to follow
    the reference acceleration ``a`` (world frame, SI) is ``f = m (a - g_vec)``
    (``g_vec = -g e_z`` in ENU, ``+g e_z`` in NED: ``f = m (a + g e_up)``). Its magnitude is
    the total rotor thrust, checked against ``[4 b w_min^2, 4 b w_max^2]``; the angle between
    ``f`` and the up axis is the tilt the body z axis must take, checked against
    ``max_tilt``. Attitude manoeuvres need differential thrust on top: passing is necessary,
    not sufficient, for the rotors to follow.

    Parameters
    ----------
    traj : Trajectory
    vehicle : quadlab.Vehicle
        Uses ``m`` (kg), ``g`` (m/s^2), ``b`` (N s^2), ``w_min`` and ``w_max`` (rad/s).
    frame : {"ENU", "NED"}
        The world frame of the trajectory's coordinates (docs/conventions.md).
    max_tilt : float
        Tilt limit (rad); the default 90 deg refuses only thrust pointing down.
    duration, start : float, optional
        The time span sampled (s); default the waypoints' span for :class:`Waypoints`,
        otherwise ``duration`` is required and ``start`` is 0.
    h : float
        Sampling step (s).
    raise_error : bool
        Raise :class:`InfeasibleTrajectoryError` (with the report) when a limit is exceeded.

    Returns
    -------
    FeasibilityReport
    """
    from ..frames import frame_signs

    _, gsign = frame_signs(frame)
    if isinstance(traj, Waypoints):
        t0 = traj.times[0] if start is None else start
        t1 = traj.times[-1] if duration is None else t0 + duration
    else:
        if duration is None:
            raise InputError("give the duration (s) to check this trajectory over")
        t0 = 0.0 if start is None else start
        t1 = t0 + duration
    if not (h > 0 and t1 > t0):
        raise InputError("need h > 0 and a positive duration")
    if not 0 < max_tilt <= math.pi:
        raise InputError("max_tilt must be in (0, pi] rad")
    n = int(math.ceil((t1 - t0) / h - 1e-9))
    t = np.append(t0 + np.arange(n) * h, t1)
    _, _, a, _ = traj.sample(t)
    f = vehicle.m * (a - gsign * vehicle.g * np.array([0.0, 0.0, 1.0]))
    thrust = np.linalg.norm(f, axis=1)
    up = -gsign * f[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        tilt = np.arccos(np.clip(np.where(thrust > 0, up / thrust, 1.0), -1.0, 1.0))
    tmin = 4.0 * vehicle.b * vehicle.w_min**2
    tmax = 4.0 * vehicle.b * vehicle.w_max**2
    tol = 1e-9
    viol = (_intervals(t, thrust > tmax * (1 + tol), thrust - tmax, thrust, tmax, "thrust-high")
            + _intervals(t, thrust < tmin * (1 - tol), tmin - thrust, thrust, tmin, "thrust-low")
            + _intervals(t, tilt > max_tilt + tol, tilt - max_tilt, tilt, max_tilt, "tilt"))
    viol.sort(key=lambda v: v.start)
    report = FeasibilityReport(t, thrust, tilt, float(tmin), float(tmax), float(max_tilt),
                               tuple(viol))
    if raise_error:
        report.raise_if_infeasible()
    return report
