"""Linear MPC on the hover model with input and tilt constraints, solved with OSQP.

Optional: needs the OSQP solver (``pip install osqp``, the ``mpc`` extra).

At every control instant, with ``e`` the state error (position and velocity errors in
the heading frame, as in :mod:`quadlab.controllers.lqr`) and ``du = U - u0``::

    min  sum_{k<N} (x_k' Q x_k + du_k' R du_k) + x_N' P x_N
    s.t. x_0 = e,  x_{k+1} = Ad x_k + Bd du_k          (the ZOH hover model at h)
         du_min <= du_k <= du_max                      (what the rotors can give)
         |phi_k|, |theta_k| <= tilt_max, k = 1..N       (tilt limit)

Feed-forward (``feedforward=True``, the default; it acts with a ``trajectory``): the state
reference of the first step holds the trajectory's velocity and the roll and pitch its
acceleration needs, and the moves are taken around ``u0 + u_ff`` with
``u_ff = [sigma m a_z, 0, 0, 0]``, as in :mod:`quadlab.controllers.lqr` (the input bounds
shift with it, so the rotors' range is kept). The reference is held over the horizon (no
preview of the trajectory).

``P`` is the solution of the discrete Riccati equation, so that without active
constraints the first move equals the LQR law ``-K e`` for any horizon (a test checks
it). Only the first move is applied (receding horizon). The QP is built once; each step
updates the initial-state constraint and warm-starts OSQP. :attr:`MPCController.solve_times`
keeps the solve time of each step.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._extras import install_hint
from ..frames import check_frame, frame_signs
from ..mixer import input_range
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .lqr import design_lqr, heading_frame_error

__all__ = ["MPCController"]


class MPCController:
    """Receding-horizon linear MPC as a :class:`~quadlab.controllers.base.Controller`."""

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *, horizon: int = 30,
                 Q: ArrayLike | None = None, R: ArrayLike | None = None,
                 tilt_max: float = 0.35, h: float = 0.01,
                 trajectory: TrajectoryFunction | None = None, feedforward: bool = True) -> None:
        try:
            import osqp
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError(f"the MPC controller needs OSQP: {install_hint('mpc')}") from exc
        from scipy import sparse

        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon must be a whole number >= 1, got {horizon!r}")
        if not (0 < tilt_max < math.pi / 2):
            raise ValueError(f"tilt_max must be in (0, pi/2), got {tilt_max!r}")
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        self.sigma, _ = frame_signs(self.frame)
        #: a :class:`~quadlab.simulation.Trajectory` or None (module docstring)
        self.trajectory = trajectory
        self.feedforward = bool(feedforward)
        self.design = d = design_lqr(vehicle, self.frame, Q=Q, R=R, integral=False, h=h)
        self.h = h
        self.horizon = N = horizon
        self.u0 = np.array([vehicle.m * vehicle.g, 0.0, 0.0, 0.0])
        # input bounds: the range of each U the rotors can produce, minus the hover input
        lower, upper = input_range(vehicle, self.frame)
        self.du_min, self.du_max = lower - self.u0, upper - self.u0
        nx, nu = 12, 4
        Ad, Bd = d.Ad, d.Bd
        Qs, Rs, Ps = sparse.csc_matrix(d.Q), sparse.csc_matrix(d.R), sparse.csc_matrix(d.S)
        H = sparse.block_diag([sparse.kron(sparse.eye(N), Qs), Ps, sparse.kron(sparse.eye(N), Rs)],
                              format="csc") * 2.0
        # dynamics: -x_{k+1} + Ad x_k + Bd u_k = 0 ; x_0 = e
        Ax = sparse.kron(sparse.eye(N + 1), -sparse.eye(nx)) + sparse.kron(
            sparse.eye(N + 1, k=-1), sparse.csc_matrix(Ad))
        Bu = sparse.kron(sparse.vstack([sparse.csc_matrix((1, N)), sparse.eye(N)]),
                         sparse.csc_matrix(Bd))
        Aeq = sparse.hstack([Ax, Bu])
        # bounds on the inputs and on the roll/pitch of x_1..x_N
        Ain_u = sparse.hstack([sparse.csc_matrix((N * nu, (N + 1) * nx)), sparse.eye(N * nu)])
        sel = np.zeros((2, nx))
        sel[0, 6] = sel[1, 8] = 1.0
        Ain_x = sparse.hstack([sparse.kron(sparse.hstack([sparse.csc_matrix((N, 1)),
                                                          sparse.eye(N)]), sparse.csc_matrix(sel)),
                               sparse.csc_matrix((2 * N, N * nu))])
        A = sparse.vstack([Aeq, Ain_u, Ain_x], format="csc")
        self._neq = (N + 1) * nx
        self._l = np.concatenate([np.zeros(self._neq), np.tile(self.du_min, N),
                                  -tilt_max * np.ones(2 * N)])
        self._u = np.concatenate([np.zeros(self._neq), np.tile(self.du_max, N),
                                  tilt_max * np.ones(2 * N)])
        self._ux = (N + 1) * nx  # index of u_0 in z
        self.solver = osqp.OSQP()
        self.solver.setup(H, np.zeros(H.shape[0]), A, self._l, self._u, verbose=False,
                          eps_abs=1e-8, eps_rel=1e-8, polishing=True, warm_starting=True,
                          max_iter=20000)
        self.solve_times: list[float] = []
        self.fallbacks = 0
        self.last_status = ""

    def reset(self) -> None:
        """Forget the solve times and fallbacks (the QP keeps only its warm start)."""
        self.solve_times = []
        self.fallbacks = 0

    def step(self, t: float, x: ArrayLike, reference: ArrayLike) -> NDArray[np.float64]:
        """Solve the QP from the current error and apply its first move."""
        ref = np.asarray(reference, dtype=float)
        v_ref = a_ref = None
        u_ff = np.zeros(4)
        if self.trajectory is not None:
            p, v, a, psi = self.trajectory(t)
            ref = np.array([p[0], p[1], p[2], ref[3], ref[4], psi], dtype=float)
            if self.feedforward:
                v_ref, a_ref = v, a
                u_ff[0] = self.sigma * self.vehicle.m * a_ref[2]
        e = heading_frame_error(np.asarray(x, dtype=float), ref, v_ref, a_ref, self.sigma,
                                self.vehicle.g)
        self._l[:12] = -e
        self._u[:12] = -e
        n_u = 4 * self.horizon  # the moves' bounds, around u0 + u_ff
        self._l[self._neq:self._neq + n_u] = np.tile(self.du_min - u_ff, self.horizon)
        self._u[self._neq:self._neq + n_u] = np.tile(self.du_max - u_ff, self.horizon)
        self.solver.update(l=self._l, u=self._u)
        t0 = time.perf_counter()
        res = self.solver.solve(raise_error=False)
        self.solve_times.append(time.perf_counter() - t0)
        self.last_status = str(res.info.status)
        if res.x is None or not np.all(np.isfinite(res.x)):
            # no solution (infeasible tilt limits): apply the LQR move clipped to the rotors'
            # range and count it, so that the fallback is visible in `fallbacks`
            self.fallbacks += 1
            du = np.clip(-self.design.K @ e, self.du_min - u_ff, self.du_max - u_ff)
        else:
            du = res.x[self._ux:self._ux + 4]
        return self.u0 + u_ff + du
