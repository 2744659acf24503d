"""Plug a controller written in plain Python into the quadlab simulator.

The controller below is a textbook PD attitude/altitude controller with hover feed-forward.
It only has to offer ``reset()`` and ``step(t, x, reference) -> U``; the physics between
control instants stays compiled.

    python examples/custom_controller.py
"""

from __future__ import annotations

import numpy as np

from quadlab import IX, ReferenceSchedule, SimConfig, Vehicle, simulate_loop
from quadlab.controllers import Controller


class PDController:
    """U1 = m (g + kz (z_r - z) - dz z'), U2..U4 = PD on the Euler angles (ENU)."""

    def __init__(self, vehicle: Vehicle, kp: float = 6.0, kd: float = 0.8) -> None:
        self.v = vehicle
        self.kp, self.kd = kp, kd

    def reset(self) -> None:
        """Nothing to reset: this controller has no memory."""

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Command U from the state and the reference [x, y, z, phi, theta, psi]."""
        v = self.v
        u1 = v.m * (v.g + 4.0 * (reference[2] - x[IX.z]) - 3.0 * x[IX.zd])
        u2 = self.kp * (reference[3] - x[IX.phi]) - self.kd * x[IX.phid]
        u3 = self.kp * (reference[4] - x[IX.theta]) - self.kd * x[IX.thetad]
        u4 = self.kp * (reference[5] - x[IX.psi]) - self.kd * x[IX.psid]
        return np.array([u1, u2, u3, u4])


def main() -> dict[str, float]:
    """Run a z and roll step with the PD controller and print the metrics."""
    vehicle = Vehicle.preset("benigno2015")
    ctrl = PDController(vehicle)
    assert isinstance(ctrl, Controller)  # satisfies the protocol
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)], "phi": [(0.0, 0.1)]})
    result = simulate_loop(vehicle, ctrl, refs, config=SimConfig(duration=5.0), name="pd")
    m = result.metrics()
    summary = {
        "z_overshoot_pct": m["z"].overshoot_pct,
        "z_settling_2pct_s": m["z"].settling_time_2pct,
        "roll_overshoot_pct": m["roll"].overshoot_pct,
        "roll_settling_2pct_s": m["roll"].settling_time_2pct,
    }
    print(f"{result.status.value}: " + ", ".join(f"{k} = {v:.3g}" for k, v in summary.items()))
    return summary


if __name__ == "__main__":
    main()
