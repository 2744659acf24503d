"""quadlab identify vehicle: b, inertia, d/Izz and motor_tau from flight logs with known truth.

Two sources of logs: quadlab's own plant (examples/make_vehicle_log.py: the compiled
quaternion plant through the rotors, a controller with random attitude and throttle steps),
and an independent rigid-body model written here (numpy RK4 of Euler's equations with its
own rotor geometry, not quadlab's model or mixer). Noise of a typical MEMS part: gyro
0.005 rad/s, accelerometer 0.05 m/s^2 (white, seeded).
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from quadlab import Vehicle
from quadlab.identify import IdentificationError
from quadlab.identify.vehicle import (VehicleLog, identify_vehicle, read_vehicle_log,
                                      write_vehicle_log)

ROOT = Path(__file__).resolve().parents[1]
GYRO, ACCEL = 0.005, 0.05


def independent_log(seed: int, duration: float = 60.0, *, rate: float = 200.0,
                    truth: dict | None = None, yaw: bool = True, frd: bool = False):
    """A flight of a "+" quadrotor by an RK4 of Euler's equations written here: body rates
    follow random-step rate set-points through a proportional rate loop at 100 Hz, the
    collective thrust random steps around hover, the rotors a first-order lag; the specific
    force is the thrust over the mass. Returns (VehicleLog, truth)."""
    tr = dict(m=1.2, l=0.31, Ixx=9.8e-3, Iyy=1.1e-2, Izz=16.3e-3, b=8.638e-4, d=9.418e-5,
              tau=0.03)
    tr.update(truth or {})
    rng = np.random.default_rng(seed)
    inertia = np.array([tr["Ixx"], tr["Iyy"], tr["Izz"]])
    # rotor k at azimuth (k-1)*90 deg ("+"), spins CW, CCW, CW, CCW seen from above (z up)
    ang = np.arange(4) * np.pi / 2
    pos = tr["l"] * np.column_stack([np.cos(ang), np.sin(ang)])
    spin = np.array([-1.0, 1.0, -1.0, 1.0])
    # wrench = A @ w^2 (thrust, tau_x, tau_y, tau_z), body FLU
    A = np.vstack([tr["b"] * np.ones(4), tr["b"] * pos[:, 1], -tr["b"] * pos[:, 0],
                   -tr["d"] * spin])
    Ainv = np.linalg.inv(A)
    hover = tr["m"] * 9.81
    dt_phys = 1e-3
    n_phys = int(round(duration / dt_phys))
    every = int(round(1.0 / (rate * dt_phys)))
    ctrl_every = 10
    om = np.zeros(3)
    w = np.full(4, math.sqrt(hover / (4 * tr["b"])))
    ref = np.zeros(3)
    thrust = hover
    w_cmd = w.copy()
    rec = []
    next_step = 0.0

    def deriv(o, wr):
        tq = (A @ (wr * wr))[1:]
        return (tq - np.cross(o, inertia * o)) / inertia

    for k in range(n_phys):
        t = k * dt_phys
        if t >= next_step:
            ref = rng.uniform(-1.5, 1.5, 3) * np.array([1.0, 1.0, 1.0 if yaw else 0.0])
            thrust = hover * rng.uniform(0.8, 1.25)
            next_step = t + rng.uniform(0.3, 0.9)
        if k % ctrl_every == 0:
            tq = inertia * 12.0 * (ref - om) + np.cross(om, inertia * om)
            w2 = Ainv @ np.concatenate([[thrust], tq])
            w_cmd = np.sqrt(np.clip(w2, 20.0**2, 95.0**2))
        if k % every == 0:
            rec.append(np.concatenate([[t], om, [0.0, 0.0, (A[0] @ (w * w)) / tr["m"]], w,
                                       w_cmd]))
        # motors: exact first-order lag over the step, speeds held over the step
        w_next = w_cmd + (w - w_cmd) * math.exp(-dt_phys / tr["tau"])
        k1 = deriv(om, w)
        k2 = deriv(om + 0.5 * dt_phys * k1, w)
        k3 = deriv(om + 0.5 * dt_phys * k2, w)
        k4 = deriv(om + dt_phys * k3, w)
        om = om + dt_phys / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        w = w_next
    rec = np.array(rec)
    n = rec.shape[0]
    omega = rec[:, 1:4] + GYRO * rng.standard_normal((n, 3))
    f = rec[:, 4:7] + ACCEL * rng.standard_normal((n, 3))
    wl, wc = rec[:, 7:11], rec[:, 11:15]
    if frd:  # FRD body: y and z reversed; the motors are the same physical rotors
        omega = omega * np.array([1.0, -1.0, -1.0])
        f = f * np.array([1.0, -1.0, -1.0])
    log = VehicleLog(rec[:, 0], omega, f, wl, wc, "FRD" if frd else "FLU", "independent")
    return log, tr


def base_for(tr, **kw):
    return Vehicle.preset("benigno2015").replace(
        m=tr["m"], l=tr["l"], Izz=tr["Izz"], Jr=0.0, w_max=200.0, **kw)


def test_independent_model_60s_within_tolerances():
    log, tr = independent_log(1)
    fit = identify_vehicle(log, base_for(tr))
    e = fit.estimates
    assert abs(e["b"].value / tr["b"] - 1) < 0.02
    assert abs(e["Ixx"].value / tr["Ixx"] - 1) < 0.03
    assert abs(e["Iyy"].value / tr["Iyy"] - 1) < 0.03
    assert abs(e["d"].value / tr["d"] - 1) < 0.03
    assert abs(e["motor_tau"].value / tr["tau"] - 1) < 0.03
    assert abs(e["d_over_Izz"].value / (tr["d"] / tr["Izz"]) - 1) < 0.03
    assert "Izz" in fit.held and "d/Izz" in fit.held["Izz"]
    assert fit.warnings == []
    v = fit.validation["rms"]
    assert all(v[a] < 0.2 * fit.validation["signal_rms"][a] for a in "pqr")
