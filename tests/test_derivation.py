"""The symbolic Euler-Lagrange derivation (thesis chapter 3) and the shipped code."""

import numpy as np
import pytest
import sympy as sp

from quadlab.derivation import check_generated, derive


@pytest.fixture(scope="module")
def d():
    return derive()


def test_shipped_expressions_match_a_fresh_derivation():
    assert check_generated(), "run: python -m quadlab.derivation --write"


def test_J_is_thesis_eq_3_27(d):
    s = d.symbols
    Ixx, Iyy, Izz, phi, th = s["Ixx"], s["Iyy"], s["Izz"], s["phi"], s["theta"]
    c, si = sp.cos, sp.sin
    printed = sp.Matrix(
        [
            [Ixx, 0, -Ixx * si(th)],
            [0, Iyy * c(phi) ** 2 + Izz * si(phi) ** 2, (Iyy - Izz) * c(phi) * si(phi) * c(th)],
            [-Ixx * si(th), (Iyy - Izz) * c(phi) * si(phi) * c(th),
             Ixx * si(th) ** 2 + Iyy * si(phi) ** 2 * c(th) ** 2 + Izz * c(phi) ** 2 * c(th) ** 2],
        ]
    )
    assert sp.simplify(d.J - printed) == sp.zeros(3, 3)


def test_lagrangian_equation_is_J_etadd_plus_C_etad(d):
    """d/dt dL/d(eta_dot) - dL/d(eta) - W^T tau == J eta_dd + C eta_d - W^T tau."""
    s = d.symbols
    eta_d = sp.Matrix([s["phid"], s["thetad"], s["psid"]])
    eta_dd = sp.Matrix([s["phidd"], s["thetadd"], s["psidd"]])
    rhs = d.J * eta_dd + d.C * eta_d - d.tau_gen
    assert sp.simplify(sp.expand(d.el_residual - rhs)) == sp.zeros(3, 1)


def test_Jdot_minus_2C_is_skew_symmetric(d):
    s = d.symbols
    eta = [s["phi"], s["theta"], s["psi"]]
    eta_d = [s["phid"], s["thetad"], s["psid"]]
    Jdot = sp.zeros(3, 3)
    for i in range(3):
        for j in range(3):
            Jdot[i, j] = sum(sp.diff(d.J[i, j], q) * qd for q, qd in zip(eta, eta_d))
    N = Jdot - 2 * d.C
    assert sp.simplify(N + N.T) == sp.zeros(3, 3)


def test_printed_coriolis_C11_is_wrong(d):
    """Errata 4: the thesis prints C11 = Ixx; the Christoffel C has C11 = 0."""
    assert d.C[0, 0] == 0


def test_generalised_torque_is_W_transpose_tau(d):
    """Errata 3: tau_eta = W^T tau_b, equal to tau_b only at phi = theta = 0."""
    s = d.symbols
    at_level = d.tau_gen.subs({s["phi"]: 0, s["theta"]: 0})
    assert at_level == sp.Matrix([s["l"] * s["U2"], s["l"] * s["U3"], s["U4"]])
    tilted = d.tau_gen.subs({s["phi"]: 0.3, s["theta"]: 0.2})
    assert tilted != sp.Matrix([s["l"] * s["U2"], s["l"] * s["U3"], s["U4"]])


def test_translation_is_thesis_eq_3_21_with_z_up(d):
    s = d.symbols
    c, si = sp.cos, sp.sin
    phi, th, psi, U1, m, g = (s[k] for k in ("phi", "theta", "psi", "U1", "m", "g"))
    printed = sp.Matrix(
        [
            (c(psi) * si(th) * c(phi) + si(psi) * si(phi)) * U1 / m,
            (si(psi) * si(th) * c(phi) - c(psi) * si(phi)) * U1 / m,
            -g + c(th) * c(phi) * U1 / m,
        ]
    )
    assert sp.simplify(d.trans_accel.subs(s["sigma"], 1) - printed) == sp.zeros(3, 1)


def test_symbolic_model_matches_numerical_dynamics(d, asym_vehicle):
    """Evaluate the symbolic J, C and W^T tau at a random state: J^-1 (W^T tau - C eta_d)."""
    from quadlab import dynamics

    s = d.symbols
    v = asym_vehicle
    rng = np.random.default_rng(3)
    x = rng.normal(size=12)
    u = rng.normal(size=4) + [12, 0, 0, 0]
    vals = {s["phi"]: x[6], s["theta"]: x[8], s["psi"]: x[10], s["phid"]: x[7],
            s["thetad"]: x[9], s["psid"]: x[11], s["Ixx"]: v.Ixx, s["Iyy"]: v.Iyy,
            s["Izz"]: v.Izz, s["l"]: v.l, s["U1"]: u[0], s["U2"]: u[1], s["U3"]: u[2],
            s["U4"]: u[3], s["m"]: v.m, s["g"]: v.g, s["sigma"]: 1}
    eta_d = sp.Matrix([s["phid"], s["thetad"], s["psid"]])
    J = np.array(d.J.subs(vals).evalf(), dtype=float)
    r = np.array((d.tau_gen - d.C * eta_d).subs(vals).evalf(), dtype=float).ravel()
    etadd = np.linalg.solve(J, r)
    tr = np.array(d.trans_accel.subs(vals).evalf(), dtype=float).ravel()
    xdot = dynamics(x, u, v)
    np.testing.assert_allclose(xdot[[7, 9, 11]], etadd, rtol=1e-11)
    np.testing.assert_allclose(xdot[[1, 3, 5]], tr, rtol=1e-12)


def test_write_goes_to_the_source_checkout_or_where_out_says(tmp_path, monkeypatch, capsys):
    """--write regenerates src/quadlab/_generated.py of a source checkout; from an installed
    copy (site-packages) it refuses and names --out, which writes where it says."""
    from pathlib import Path

    from quadlab import derivation

    installed = tmp_path / "site-packages" / "quadlab" / "_generated.py"
    installed.parent.mkdir(parents=True)
    installed.write_text("old\n")
    monkeypatch.setattr(derivation, "GENERATED_PATH", installed)
    assert derivation.main(["--write"]) == 2
    assert "installed copy" in capsys.readouterr().err and installed.read_text() == "old\n"
    out = tmp_path / "gen.py"
    assert derivation.main(["--write", "--out", str(out)]) == 0
    assert derivation.check_generated(out)
    # this test's own tree is a source checkout: --write would write there
    assert derivation.source_checkout(Path(derivation.__file__).with_name("_generated.py")) \
        == (Path(derivation.__file__).resolve().parents[2] / "pyproject.toml").is_file()
