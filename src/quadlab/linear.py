"""Hover linearisation and its analysis (thesis sections 4.1-4.2).

:func:`linearize` evaluates the analytic Jacobians that
:mod:`quadlab.derivation` obtained from the symbolic model (shipped in
``_generated.py``); the tests check them against a numerical Jacobian of
:func:`quadlab.dynamics`.

Because every hover ``A`` is nilpotent, ``(sI - A)^-1 = sum_k A^k / s^(k+1)``
terminates after four terms, so the transfer matrix
``G(s) = C (sI - A)^-1 B`` is exactly ``sum_k C A^k B / s^(k+1)``: each entry is
a single term ``c / s^n``. :meth:`HoverLinearization.transfer_entries` uses that
closed form (no numerical root finding); :meth:`HoverLinearization.to_control`
and :meth:`HoverLinearization.transfer_function` give the python-control
objects, and the tests check that both routes agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from . import _generated as gen
from ._args import MAX_ANGLE, describe, instance, number
from .errors import ArgumentError, ArgumentKeyError, ArgumentTypeError, InputError
from .frames import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, check_frame, frame_signs
from .vehicle import Vehicle

if TYPE_CHECKING:  # annotations only
    from .controllers.cascade import CascadeGains

__all__ = ["HoverLinearization", "TransferEntry", "linearize", "loop_gain", "output_matrix",
           "THESIS_G"]

#: Thesis eq. 4.21 (NED, g = 9.8): (output, input) -> printed coefficient of 1/s^n.
THESIS_G: dict[tuple[str, str], tuple[float, int]] = {
    ("x", "U3"): (-309.97, 4),
    ("y", "U2"): (309.97, 4),
    ("z", "U1"): (-0.83, 2),
    ("phi", "U2"): (31.63, 2),
    ("theta", "U3"): (31.63, 2),
    ("psi", "U4"): (61.35, 2),
}

_PARAM_SYMBOLS = ("m", "g", "l", "Ixx", "Iyy", "Izz", "sigma", "psi0")


@dataclass(frozen=True)
class TransferEntry:
    """One non-zero entry ``G[output, input](s) = gain / s**order``.

    Attributes
    ----------
    output, input : str
        Names (``"x"``, ``"U3"``, ...).
    gain : float
        Numerical coefficient (SI units of output per input, times s^order).
    order : int
        Power of ``1/s``.
    symbolic : str
        The coefficient in terms of the vehicle parameters (for example
        ``"-g*l/Iyy"``), for the frame and heading of the linearisation.
    """

    output: str
    input: str
    gain: float
    order: int
    symbolic: str

    def __str__(self) -> str:
        return f"{self.output}/{self.input} = {self.gain:.6g}/s^{self.order}  [{self.symbolic}]"


@dataclass(frozen=True)
class HoverLinearization:
    """The linear model ``xdot = A x + B u``, ``y = C x + D u`` about hover.

    States and inputs are deviations from the operating point ``(x0, u0)``.

    Attributes
    ----------
    A, B, C, D : numpy.ndarray
        12x12, 12x4, 6x12 and 6x4. ``C`` selects x, y, z, phi, theta, psi.
    x0, u0 : numpy.ndarray
        Operating point: position 0, attitude (0, 0, psi0), rest; ``U1 = m g``.
    vehicle : Vehicle
    frame : str
    psi0 : float
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]
    x0: NDArray[np.float64]
    u0: NDArray[np.float64]
    vehicle: Vehicle
    frame: str
    psi0: float
    _subs: dict[str, Any] = field(default_factory=dict, repr=False)

    # -------------------------------------------------------------- LTI objects
    def to_control(self) -> Any:
        """A ``control.StateSpace`` with named states, inputs and outputs."""
        import control

        return control.ss(
            self.A, self.B, self.C, self.D,
            states=list(STATE_NAMES), inputs=list(INPUT_NAMES), outputs=list(OUTPUT_NAMES),
            name=f"{self.vehicle.name}-hover-{self.frame}",
        )  # fmt: skip

    def transfer_function(self, output: str, input: str) -> Any:
        """The SISO ``control.TransferFunction`` from one input to one output.

        Built from the closed form of :meth:`transfer_entries` (``gain/s^n``), which
        is exact; python-control's own ``ss2tf`` on these nilpotent matrices gives
        the same function up to round-off (checked in the tests).
        """
        import control

        for e in self.transfer_entries(include_zero=True):
            if e.output == output and e.input == input:
                den = [1.0] + [0.0] * e.order
                return control.tf([e.gain], den, inputs=input, outputs=output)
        raise ArgumentKeyError(f"no such output/input pair: {output!r}/{input!r}; outputs: "
                               f"{', '.join(OUTPUT_NAMES)}; inputs: {', '.join(INPUT_NAMES)}",
                               "output")

    # ---------------------------------------------------------------- analysis
    def markov(self, k: int) -> NDArray[np.float64]:
        """``C A^k B``, the coefficient of ``1/s^(k+1)`` in ``G(s)``."""
        mk: NDArray[np.float64] = self.C @ np.linalg.matrix_power(self.A, k) @ self.B
        return mk

    def nilpotency_index(self) -> int | None:
        """Smallest ``k`` with ``A^k = 0`` (exact zeros), or None if A is not nilpotent."""
        Ak = np.eye(12)
        scale = max(1.0, float(np.abs(self.A).max()))
        for k in range(1, 13):
            Ak = Ak @ self.A
            if np.abs(Ak).max() <= 1e-12 * scale**k:
                return k
        return None

    def jordan_block_sizes(self) -> list[int]:
        """Sizes of the Jordan blocks of eigenvalue 0, largest first.

        From the ranks of ``A^k``: the number of blocks of size >= k is
        ``rank(A^(k-1)) - rank(A^k)``.
        """
        ranks = [12]
        Ak = np.eye(12)
        for _ in range(12):
            Ak = Ak @ self.A
            ranks.append(int(np.linalg.matrix_rank(Ak)))
            if ranks[-1] == 0:
                break
        at_least = [ranks[k - 1] - ranks[k] for k in range(1, len(ranks))]
        sizes: list[int] = []
        for k in range(len(at_least), 0, -1):
            exactly = at_least[k - 1] - (at_least[k] if k < len(at_least) else 0)
            sizes += [k] * exactly
        return sizes

    def eigenvalues(self) -> NDArray[np.inexact[Any]]:
        """Eigenvalues of A as computed by LAPACK (a float array when all are real).

        For these nilpotent matrices the exact eigenvalues are all 0. LAPACK may
        return round-off instead (up to about ``eps^(1/4) ~ 1e-4`` for a 4x4 Jordan
        block); :meth:`nilpotency_index` gives the exact statement.
        """
        return np.linalg.eigvals(self.A)

    def controllability_rank(self) -> int:
        """Rank of ``[B, AB, ..., A^11 B]``."""
        blocks = [np.linalg.matrix_power(self.A, k) @ self.B for k in range(12)]
        return int(np.linalg.matrix_rank(np.hstack(blocks)))

    def observability_rank(self) -> int:
        """Rank of ``[C; CA; ...; CA^11]``."""
        blocks = [self.C @ np.linalg.matrix_power(self.A, k) for k in range(12)]
        return int(np.linalg.matrix_rank(np.vstack(blocks)))

    def stability_statement(self) -> str:
        """The stability of the hover in words."""
        k = self.nilpotency_index()
        sizes = self.jordan_block_sizes()
        if k is None:  # pragma: no cover - never for this model
            return "A is not nilpotent; see eigenvalues()"
        return (
            f"A is nilpotent (A^{k} = 0), so all 12 eigenvalues are exactly 0 (det(sI - A) = "
            f"s^12). The Jordan blocks of eigenvalue 0 have sizes "
            f"{', '.join(map(str, sizes))}: chains of integrators (x <- x' <- theta <- theta', "
            f"y <- y' <- phi <- phi', z <- z', psi <- psi'). A Jordan block of size > 1 on the "
            f"imaginary axis makes the hover unstable (responses grow like t^{max(sizes) - 1}); "
            f"it is not asymptotically stable in any case. (The thesis's 'inside the unit "
            f"circle' is the discrete-time criterion; for continuous time the test is Re < 0.)"
        )

    def transfer_entries(self, include_zero: bool = False) -> list[TransferEntry]:
        """Entries of ``G(s)`` as ``gain / s^order`` with their symbolic coefficients."""
        import sympy as sp

        sym = {name: sp.Symbol(name) for name in _PARAM_SYMBOLS}
        A_s = sp.zeros(12, 12)
        B_s = sp.zeros(12, 4)
        for (i, j), text in gen.HOVER_A_EXPR.items():
            A_s[i, j] = sp.sympify(text, locals=sym)
        for (i, j), text in gen.HOVER_B_EXPR.items():
            B_s[i, j] = sp.sympify(text, locals=sym)
        C_s = sp.Matrix(self.C.astype(int))
        sigma, _ = frame_signs(self.frame)
        # Fix sigma (a sign) and psi0 only if it is a "round" heading, to keep sin/cos
        # visible for a general heading.
        fixed = {sym["sigma"]: int(sigma)}
        for k in range(-4, 5):
            if math.isclose(self.psi0, k * math.pi / 2, abs_tol=1e-15):
                fixed[sym["psi0"]] = k * sp.pi / 2
        entries = []
        Ak = sp.eye(12)
        markov_s = []
        for _ in range(4):
            markov_s.append(sp.simplify((C_s * Ak * B_s).subs(fixed)))
            Ak = Ak * A_s
        for i, out in enumerate(OUTPUT_NAMES):
            for j, inp in enumerate(INPUT_NAMES):
                found = False
                for k in range(4):
                    value = float(self.markov(k)[i, j])
                    expr = markov_s[k][i, j]
                    if expr != 0:
                        entries.append(TransferEntry(out, inp, value, k + 1, str(expr)))
                        found = True
                        break
                if not found and include_zero:
                    entries.append(TransferEntry(out, inp, 0.0, 0, "0"))
        return entries

    def thesis_comparison(self) -> list[dict[str, Any]]:
        """Each entry of thesis eq. 4.21 next to quadlab's value, with a remark."""
        rows = []
        ours = {(e.output, e.input): e for e in self.transfer_entries()}
        for (out, inp), (printed, order) in THESIS_G.items():
            e = ours.get((out, inp))
            value = e.gain if e else 0.0
            same_sign = math.copysign(1, value) == math.copysign(1, printed)
            rel = abs(value - printed) / abs(printed)
            if not same_sign:
                remark = "sign differs: the thesis's G(s) is the z-down (NED) model"
            elif rel < 5e-3 and not math.isclose(value, printed, rel_tol=1e-4):
                remark = "agrees up to the thesis's rounding"
            elif rel < 5e-3:
                remark = "agrees"
            else:
                remark = "differs (another vehicle, g or heading?)"
            if (e is not None and (out, inp) in {("x", "U3"), ("y", "U2")} and same_sign
                    and rel < 5e-3):
                remark = (
                    f"the printed 309.97 is 9.8 x 31.63 from rounded values; "
                    f"{e.symbolic.lstrip('-')} is {abs(value):.4f} here"
                )
            rows.append({"output": out, "input": inp, "order": order, "thesis": printed,
                         "quadlab": value, "symbolic": e.symbolic if e else "0",
                         "remark": remark})
        return rows

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary of the linearisation and its analysis."""
        eig = self.eigenvalues()
        return {
            "vehicle": {k: (v if not (isinstance(v, float) and math.isinf(v)) else None)
                        for k, v in self.vehicle.to_dict().items()},
            "frame": self.frame,
            "psi0": self.psi0,
            "states": list(STATE_NAMES),
            "inputs": list(INPUT_NAMES),
            "outputs": list(OUTPUT_NAMES),
            "x0": self.x0.tolist(),
            "u0": self.u0.tolist(),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
            "eigenvalues_exact": [0.0] * 12 if self.nilpotency_index() else None,
            "eigenvalues_numerical": {"real": eig.real.tolist(), "imag": eig.imag.tolist()},
            "nilpotency_index": self.nilpotency_index(),
            "jordan_block_sizes": self.jordan_block_sizes(),
            "stability": self.stability_statement(),
            "controllability_rank": self.controllability_rank(),
            "observability_rank": self.observability_rank(),
            "transfer_matrix": [
                {"output": e.output, "input": e.input, "gain": e.gain, "order": e.order,
                 "symbolic": e.symbolic}
                for e in self.transfer_entries()
            ],
            "thesis_eq_4_21": self.thesis_comparison(),
        }


def loop_gain(vehicle: Vehicle, loop: str, frame: str = "ENU") -> float:
    """``k`` of a SISO loop's hover plant ``k / s^2``: the non-zero entry of G(s) between
    the loop's input and output (z: ``sigma/m``; roll ``l/Ixx``; pitch ``l/Iyy``; yaw
    ``1/Izz``).
    """
    sigma, _ = frame_signs(frame)
    gains = {"z": sigma / vehicle.m, "roll": vehicle.l / vehicle.Ixx,
             "pitch": vehicle.l / vehicle.Iyy, "yaw": 1.0 / vehicle.Izz}
    if loop not in gains:
        raise InputError(f"unknown loop {loop!r}; loops with a k/s^2 plant: {', '.join(gains)}")
    return gains[loop]


def output_matrix(n_states: int = 12) -> NDArray[np.float64]:
    """``C`` that measures ``x, y, z, phi, theta, psi`` (:data:`quadlab.OUTPUT_NAMES`) from
    a state of ``n_states`` (the thesis's 12, then any extra states, unmeasured).
    """
    C = np.zeros((6, n_states))
    for i, j in enumerate((0, 2, 4, 6, 8, 10)):
        C[i, j] = 1.0
    return C


def linearize(vehicle: Vehicle, frame: str = "ENU", psi0: float = 0.0, *,
              at: Any = None, rotors: bool = False) -> Any:
    """Linearise the nonlinear model about hover at heading ``psi0``, or at a trim point.

    Parameters
    ----------
    vehicle : Vehicle
    frame : {"ENU", "NED"}
    psi0 : float
        Heading of the operating point, rad (every heading is an equilibrium).
    at : quadlab.trim.TrimPoint, optional
        Any steady flight condition (:func:`quadlab.trim`): numerical Jacobians of the
        flight model with its drag there (:func:`quadlab.trim.linearize_at`).
    rotors : bool
        With ``at``: rotor speed commands as inputs, and the rotor speeds as states when the
        vehicle has a motor lag.

    Returns
    -------
    HoverLinearization
        At hover (``at=None``): the analytic Jacobians of the symbolic model.
    quadlab.trim.Linearization
        At a trim point.

    Examples
    --------
    >>> from quadlab import Vehicle, linearize
    >>> lin = linearize(Vehicle.preset("benigno2015"), frame="NED")
    >>> float(lin.A[1, 8])  # x'' = -g theta in the z-down frame (thesis A(2,9))
    -9.81
    """
    instance(vehicle, Vehicle, "vehicle", "a quadlab.Vehicle (Vehicle.preset(NAME), not a "
             "preset's name)")
    frame = check_frame(frame)
    if at is not None:
        # a TrimPoint (quadlab.trim), known by what it offers: trim imports this module
        if not all(hasattr(at, a) for a in ("linearize", "vehicle", "frame")):
            raise ArgumentTypeError(f"at must be a quadlab.TrimPoint (quadlab.trim(...)) or "
                                    f"None, got {describe(at)}", "at")
        if at.vehicle != vehicle or at.frame != frame:
            raise ArgumentError("at: the trim point was computed for another vehicle or "
                                "frame", "at")
        return at.linearize(rotors=rotors)
    if rotors:
        raise ArgumentError("rotors=True needs a trim point (at=quadlab.trim(...))", "rotors")
    psi0 = number(psi0, "psi0", lo=-MAX_ANGLE, hi=MAX_ANGLE, unit="rad")
    sigma, _ = frame_signs(frame)
    v = vehicle
    A, B = gen.hover_jacobians(v.m, v.g, v.l, v.Ixx, v.Iyy, v.Izz, sigma, psi0)
    A, B = A + 0.0, B + 0.0  # turn -0.0 (from sigma*sin(0)) into 0.0 for display
    C = output_matrix()
    D = np.zeros((6, 4))
    x0 = np.zeros(12)
    x0[10] = psi0
    u0 = np.array([v.m * v.g, 0.0, 0.0, 0.0])
    return HoverLinearization(A, B, C, D, x0, u0, v, frame, psi0)


def loop_stability_notes(gains: CascadeGains, vehicle: Vehicle, frame: str) -> list[str]:
    """Warn about SISO loops that the hover linearisation says are unstable.

    Each attitude/altitude loop is ``k / s^2`` (``k = sigma/m``, ``l/Ixx``,
    ``l/Iyy``, ``1/Izz``); with a PID the closed loop is
    ``s^3 + k Kd s^2 + k Kp s + k Ki`` (continuous time, no filter), stable iff
    ``k Kd > 0``, ``k Kp > 0``, ``k Ki >= 0`` and ``(k Kd)(k Kp) > k Ki`` (Routh).
    """
    notes = []
    for loop in ("z", "roll", "pitch", "yaw"):
        k = loop_gain(vehicle, loop, frame)
        if loop not in gains.loops:
            continue
        g = gains.loop(loop)
        a2, a1, a0 = k * g.kd, k * g.kp, k * g.ki
        if not (a2 > 0 and a1 > 0 and a0 >= 0 and a2 * a1 > a0):
            notes.append(
                f"WARNING: the {loop} gains (kp, ki, kd) = ({g.kp:g}, {g.ki:g}, {g.kd:g}) make "
                f"the hover-linearised {loop} loop unstable in {frame} (Routh test on "
                f"s^3 + {a2:.4g} s^2 + {a1:.4g} s + {a0:.4g})"
            )
    return notes
