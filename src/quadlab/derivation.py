"""Symbolic derivation of the quadrotor model by Euler-Lagrange (thesis chapter 3).

Read this module next to chapter 3 of the thesis. It follows the same route,
with the corrections listed in ``docs/model.md``:

1. Generalised coordinates ``q = (x, y, z, phi, theta, psi)`` (eq. 3.8).
2. Translation: ``L_trans = m/2 |xi_dot|^2 - V`` with ``V = sigma m g z``
   (eq. 3.13; ``sigma = +1`` for z up (ENU), ``-1`` for z down (NED)), and the
   generalised force ``F_xi = sigma U1 R e3`` (eq. 3.16, with the body-to-world
   ``R = Rz Ry Rx``, errata 1).
3. Rotation: ``L_rot = 1/2 eta_dot^T J(eta) eta_dot`` with ``J = W^T I W``
   (eqs. 3.22-3.27). The Euler-Lagrange equation gives
   ``J(eta) eta_ddot + C(eta, eta_dot) eta_dot = W^T tau`` where ``C`` comes from
   the Christoffel symbols of ``J`` (errata 4) and ``W^T tau`` is the generalised
   force conjugate to ``eta`` (errata 3), ``tau = (l U2, l U3, U4)``.
4. The hover linearisation (section 4.1) is the Jacobian of the resulting
   ``f(x, u)`` at ``x = 0`` (any ``psi0``), ``U1 = m g``.

SymPy is imported only by this module, never by ``import quadlab``. The
expressions the numerical model uses are generated from this derivation into
``quadlab/_generated.py``; :func:`check_generated` re-derives them and compares
with the shipped file (a test runs it), and ``python -m quadlab.derivation
--write`` regenerates the file.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import sympy as sp

__all__ = ["Derivation", "derive", "generate_source", "check_generated", "GENERATED_PATH"]

GENERATED_PATH = Path(__file__).with_name("_generated.py")


@dataclass(frozen=True)
class Derivation:
    """The symbolic model: every matrix of chapter 3, corrected.

    Attributes
    ----------
    symbols : dict
        Name -> SymPy symbol.
    R, W, I, J, C : sympy.Matrix
        Rotation (body to world), Euler-rate matrix, inertia, ``W^T I W``,
        Coriolis matrix from the Christoffel symbols.
    tau_gen : sympy.Matrix
        Generalised rotational force ``W^T tau``.
    el_residual : sympy.Matrix
        ``d/dt dL/d eta_dot - dL/d eta - W^T tau`` computed directly from the
        Lagrangian (zero on solutions).
    trans_accel : sympy.Matrix
        ``xi_ddot`` from the translational Euler-Lagrange equation.
    f : sympy.Matrix
        State derivative (12 x 1), thesis order, with ``eta_ddot`` left implicit
        through ``J^-1``; use it for the linearisation only.
    A, B : sympy.Matrix
        Hover Jacobians in terms of ``m, g, l, Ixx, Iyy, Izz, sigma, psi0``.
    """

    symbols: dict
    R: sp.Matrix
    W: sp.Matrix
    I: sp.Matrix  # noqa: E741
    J: sp.Matrix
    C: sp.Matrix
    tau_gen: sp.Matrix
    el_residual: sp.Matrix
    trans_accel: sp.Matrix
    A: sp.Matrix
    B: sp.Matrix


def _rot(axis: str, a: sp.Symbol) -> sp.Matrix:
    c, s = sp.cos(a), sp.sin(a)
    if axis == "x":
        return sp.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def derive() -> Derivation:
    """Derive the model from the Lagrangian (takes a few seconds)."""
    x, y, z = sp.symbols("x y z", real=True)
    phi, theta, psi = sp.symbols("phi theta psi", real=True)
    xd, yd, zd = sp.symbols("xd yd zd", real=True)
    dphi, dtheta, dpsi = sp.symbols("phid thetad psid", real=True)
    ddphi, ddtheta, ddpsi = sp.symbols("phidd thetadd psidd", real=True)
    m, g, l = sp.symbols("m g l", positive=True)  # noqa: E741
    Ixx, Iyy, Izz = sp.symbols("Ixx Iyy Izz", positive=True)
    sigma, psi0 = sp.symbols("sigma psi0", real=True)
    U1, U2, U3, U4 = sp.symbols("U1 U2 U3 U4", real=True)
    sym = {str(s_): s_ for s_ in (x, y, z, phi, theta, psi, xd, yd, zd, dphi, dtheta, dpsi,
                                  ddphi, ddtheta, ddpsi, m, g, l, Ixx, Iyy, Izz, sigma, psi0,
                                  U1, U2, U3, U4)}

    eta = sp.Matrix([phi, theta, psi])
    eta_d = sp.Matrix([dphi, dtheta, dpsi])
    eta_dd = sp.Matrix([ddphi, ddtheta, ddpsi])

    # --- kinematics (3.3-3.7 corrected, 3.24)
    R = _rot("z", psi) * _rot("y", theta) * _rot("x", phi)
    W = sp.Matrix(
        [
            [1, 0, -sp.sin(theta)],
            [0, sp.cos(phi), sp.cos(theta) * sp.sin(phi)],
            [0, -sp.sin(phi), sp.cos(theta) * sp.cos(phi)],
        ]
    )
    I_b = sp.diag(Ixx, Iyy, Izz)
    J = (W.T * I_b * W).applyfunc(sp.expand)

    # --- translation (3.10-3.21): Euler-Lagrange on L = m/2 v.v - sigma m g z
    xi = sp.Matrix([x, y, z])
    xi_d = sp.Matrix([xd, yd, zd])
    L_trans = m / 2 * (xi_d.T * xi_d)[0] - sigma * m * g * z
    F_xi = sigma * U1 * R[:, 2]
    # L_trans does not couple coordinates: d/dt(dL/dxi_d) = m xi_dd
    dL_dxi = sp.Matrix([sp.diff(L_trans, c) for c in xi])
    trans_accel = ((F_xi + dL_dxi) / m).applyfunc(sp.expand)

    # --- rotation (3.22-3.33 corrected)
    L_rot = sp.Rational(1, 2) * (eta_d.T * J * eta_d)[0]
    tau_b = sp.Matrix([l * U2, l * U3, U4])
    tau_gen = W.T * tau_b
    p = [sp.diff(L_rot, v) for v in eta_d]  # dL/d eta_dot = J eta_dot
    ddt_p = [
        sum(sp.diff(pk, q) * qd for q, qd in zip(eta, eta_d))
        + sum(sp.diff(pk, qd) * qdd for qd, qdd in zip(eta_d, eta_dd))
        for pk in p
    ]
    el_residual = sp.Matrix(
        [sp.expand(ddt_p[k] - sp.diff(L_rot, eta[k]) - tau_gen[k]) for k in range(3)]
    )
    # Christoffel symbols of the first kind: C_kj = sum_i Gamma_{kji} eta_dot_i
    C = sp.zeros(3, 3)
    for k in range(3):
        for j in range(3):
            C[k, j] = sp.expand(
                sum(
                    sp.Rational(1, 2)
                    * (
                        sp.diff(J[k, j], eta[i])
                        + sp.diff(J[k, i], eta[j])
                        - sp.diff(J[i, j], eta[k])
                    )
                    * eta_d[i]
                    for i in range(3)
                )
            )

    # --- linearisation at hover (4.1): eta_dd = J^-1 (W^T tau - C eta_d)
    state = [x, xd, y, yd, z, zd, phi, dphi, theta, dtheta, psi, dpsi]
    inputs = [U1, U2, U3, U4]
    hover = {phi: 0, theta: 0, psi: psi0, dphi: 0, dtheta: 0, dpsi: 0,
             xd: 0, yd: 0, zd: 0, U1: m * g, U2: 0, U3: 0, U4: 0}
    rot_force = tau_gen - C * eta_d
    J0_inv = J.subs(hover).inv()
    # With eta_dd = 0 at hover, d(eta_dd) = J0^-1 d(rot_force) (the dJ term vanishes).
    drot_dx = J0_inv * rot_force.jacobian(state).subs(hover)
    drot_du = J0_inv * rot_force.jacobian(inputs).subs(hover)
    dtr_dx = trans_accel.jacobian(state).subs(hover)
    dtr_du = trans_accel.jacobian(inputs).subs(hover)
    A = sp.zeros(12, 12)
    B = sp.zeros(12, 4)
    for k in range(6):  # positions/angles integrate their rates
        A[2 * k, 2 * k + 1] = 1
    for k in range(3):
        A[2 * k + 1, :] = dtr_dx[k, :]
        B[2 * k + 1, :] = dtr_du[k, :]
        A[2 * k + 7, :] = drot_dx[k, :]
        B[2 * k + 7, :] = drot_du[k, :]
    A = A.applyfunc(sp.simplify)
    B = B.applyfunc(sp.simplify)
    return Derivation(sym, R, W, I_b, J, C, tau_gen, el_residual, trans_accel, A, B)


# ---------------------------------------------------------------- code generation
_HEADER = '''"""Generated by ``python -m quadlab.derivation --write`` (Euler-Lagrange).

Do not edit by hand: ``quadlab.derivation.check_generated()`` (run by the tests)
re-derives these expressions and fails if this file differs.
"""

# ruff: noqa
import numpy as np
from numba import njit

'''


def _trig_symbols(d: Derivation) -> tuple[dict, list]:
    s = d.symbols
    names = {}
    for a in ("phi", "theta", "psi"):
        names[sp.sin(s[a])] = sp.Symbol("s" + a)
        names[sp.cos(s[a])] = sp.Symbol("c" + a)
    return names, list(names.values())


def _emit(name: str, args: list[str], exprs: list[sp.Expr], outs: list[str]) -> str:
    """Emit a numba function computing ``exprs`` with common subexpressions shared."""
    repl, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t"))
    lines = [
        '@njit(cache=True, error_model="numpy", inline="always")',
        f"def {name}({', '.join(args)}):",
    ]
    for sym_, e in repl:
        lines.append(f"    {sym_} = {sp.pycode(e)}")
    for o, e in zip(outs, reduced):
        lines.append(f"    {o} = {sp.pycode(e)}")
    lines.append(f"    return {', '.join(outs)}")
    return "\n".join(lines) + "\n"


def generate_source(d: Derivation | None = None) -> str:
    """Return the text of ``_generated.py`` for a derivation (derived anew if None)."""
    if d is None:
        d = derive()
    s = d.symbols
    trig, _ = _trig_symbols(d)
    # J entries and C eta_dot in sin/cos symbols (no trig calls in the generated code)
    eta_d = sp.Matrix([s["phid"], s["thetad"], s["psid"]])
    c_eta = (d.C * eta_d).applyfunc(sp.expand)
    J = d.J
    rot_exprs = [J[0, 0], J[0, 1], J[0, 2], J[1, 1], J[1, 2], J[2, 2], c_eta[0], c_eta[1],
                 c_eta[2]]
    rot_exprs = [sp.expand(e).subs(trig) for e in rot_exprs]
    rot = _emit(
        "el_terms",
        ["sphi", "cphi", "stheta", "ctheta", "phid", "thetad", "psid", "Ixx", "Iyy", "Izz"],
        rot_exprs,
        ["J11", "J12", "J13", "J22", "J23", "J33", "c1", "c2", "c3"],
    )
    # in terms of 1/m (a multiplication in the compiled loop instead of a division)
    minv = sp.Symbol("minv", positive=True)
    trans_exprs = [sp.expand(e).subs(trig).subs(s["m"], 1 / minv) for e in d.trans_accel]
    trans = _emit(
        "trans_accel",
        ["sphi", "cphi", "stheta", "ctheta", "spsi", "cpsi", "U1", "minv", "g", "sigma"],
        trans_exprs,
        ["xdd", "ydd", "zdd"],
    )
    # hover Jacobians as a plain numpy function and as strings for display
    params = ["m", "g", "l", "Ixx", "Iyy", "Izz", "sigma", "psi0"]
    lines = [f"def hover_jacobians({', '.join(params)}):",
             '    """Hover A (12x12) and B (12x4) of the derived model."""',
             "    from math import cos, sin",
             "    A = np.zeros((12, 12))",
             "    B = np.zeros((12, 4))"]
    a_strs, b_strs = [], []
    for (i, j), e in sorted(d.A.todok().items()):
        lines.append(f"    A[{i}, {j}] = {sp.pycode(e).replace('math.', '')}")
        a_strs.append(f"    ({i}, {j}): {str(e)!r},")
    for (i, j), e in sorted(d.B.todok().items()):
        lines.append(f"    B[{i}, {j}] = {sp.pycode(e).replace('math.', '')}")
        b_strs.append(f"    ({i}, {j}): {str(e)!r},")
    lines.append("    return A, B")
    hover = "\n".join(lines) + "\n"
    tables = (
        "#: Non-zero entries of the hover A as SymPy strings.\nHOVER_A_EXPR = {\n"
        + "\n".join(a_strs)
        + "\n}\n\n#: Non-zero entries of the hover B as SymPy strings.\nHOVER_B_EXPR = {\n"
        + "\n".join(b_strs)
        + "\n}\n"
    )
    return _HEADER + rot + "\n\n" + trans + "\n\n" + hover + "\n\n" + tables


def check_generated(path: Path = GENERATED_PATH) -> bool:
    """Re-derive the model and return True if ``path`` holds exactly the generated text."""
    return path.read_text(encoding="utf-8") == generate_source()


def source_checkout(path: Path = GENERATED_PATH) -> bool:
    """True if ``path`` is the ``src/quadlab/_generated.py`` of a source checkout (an
    editable install or the tree on ``sys.path``), not an installed copy.
    """
    root = path.resolve().parents[2]
    return path.resolve().parent.parent.name == "src" and (root / "pyproject.toml").is_file()


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: ``python -m quadlab.derivation [--write [--out FILE] | --check]``.

    ``--write`` regenerates the source checkout's ``src/quadlab/_generated.py``; run from an
    installed copy (site-packages) it refuses, unless ``--out`` names the file to write.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true",
                       help="regenerate src/quadlab/_generated.py of the source checkout")
    group.add_argument("--check", action="store_true", help="compare with the shipped file")
    parser.add_argument("--out", type=Path, default=None,
                        help="with --write: the file to write instead")
    args = parser.parse_args(argv)
    if args.out is not None and not args.write:
        parser.error("--out goes with --write")
    if args.write:
        out = args.out or GENERATED_PATH
        if args.out is None and not source_checkout(GENERATED_PATH):
            print(f"error: this quadlab is an installed copy ({GENERATED_PATH.parent}), not a "
                  "source checkout: run it where quadlab is installed with pip install -e . "
                  "from its source, or give --out FILE", file=sys.stderr)
            return 2
        out.write_text(generate_source(), encoding="utf-8")
        print(f"wrote {out}")
        return 0
    ok = check_generated()
    print("generated expressions match the derivation" if ok else "MISMATCH: run --write")
    return 0 if ok else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
