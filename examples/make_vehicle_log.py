"""Write examples/vehicle_log.csv: a synthetic flight log from quadlab's own plant (the
compiled quaternion plant through the rotors, with the rotors' gyroscopic torque), so that
`quadlab identify vehicle` can be checked against the truth:

    the thesis vehicle (benigno2015) with b = 9.0e-4 N s^2, d = 1.0e-4 N m s^2,
    Ixx = 1.05e-2, Iyy = 1.12e-2 kg m^2 (Izz 16.3e-3 as the preset), motor_tau = 0.03 s,
    w_max = 150 rad/s;
    flown by a PD position and attitude controller whose roll, pitch and yaw set-points and
    throttle step at random every 0.4-1.2 s (seeded);
    noise of a typical MEMS part: gyro 0.005 rad/s, accelerometer 0.05 m/s^2 (white), rotor
    speeds as the ESC reports them (exact), logged at 100 Hz for 24 s.

    python examples/make_vehicle_log.py
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from quadlab import IX, SimConfig, Vehicle, simulate_loop
from quadlab.frames import body_rates
from quadlab.identify.vehicle import VehicleLog, write_vehicle_log
from quadlab.mixer import Mixer

OUT = Path(__file__).with_name("vehicle_log.csv")
GYRO, ACCEL = 0.005, 0.05


def truth_vehicle() -> Vehicle:
    """The vehicle that flies the example log."""
    return Vehicle.preset("benigno2015").replace(
        name="vehicle_log truth", b=9.0e-4, d=1.0e-4, Ixx=1.05e-2, Iyy=1.12e-2,
        motor_tau=0.03, w_max=150.0)


class ExcitingController:
    """PD position hold and PD attitude (ENU, Euler angles) with random steps added to the
    roll, pitch and yaw set-points and to the throttle."""

    def __init__(self, vehicle: Vehicle, seed: int, angle: float = 0.25,
                 yaw: float = 0.8, throttle: float = 0.15) -> None:
        self.v = vehicle
        self.seed, self.angle, self.yaw, self.throttle = seed, angle, yaw, throttle
        self.reset()

    def reset(self) -> None:
        """Restart the random steps from the seed."""
        self.rng = np.random.default_rng(self.seed)
        self.next = 0.0
        self.offset = np.zeros(4)

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """U from the state; the reference is not used (position hold at the origin)."""
        v = self.v
        if t >= self.next:
            a, y, th = self.angle, self.yaw, self.throttle
            self.offset = self.rng.uniform([-a, -a, -y, -th], [a, a, y, th])
            self.next = t + self.rng.uniform(0.4, 1.2)
        psi = x[IX.psi]
        ax = -1.0 * x[IX.x] - 1.5 * x[IX.xd]
        ay = -1.0 * x[IX.y] - 1.5 * x[IX.yd]
        theta_d = (math.cos(psi) * ax + math.sin(psi) * ay) / v.g + self.offset[1]
        phi_d = (math.sin(psi) * ax - math.cos(psi) * ay) / v.g + self.offset[0]
        az = -2.0 * x[IX.z] - 2.5 * x[IX.zd]
        u1 = v.m * (v.g + az) * (1.0 + self.offset[3]) / (math.cos(x[IX.phi])
                                                        * math.cos(x[IX.theta]))
        kp, kd = 64.0, 11.0
        u2 = v.Ixx / v.l * (kp * (phi_d - x[IX.phi]) - kd * x[IX.phid])
        u3 = v.Iyy / v.l * (kp * (theta_d - x[IX.theta]) - kd * x[IX.thetad])
        u4 = v.Izz * (25.0 * (self.offset[2] - x[IX.psi]) - 7.0 * x[IX.psid])
        return np.array([u1, u2, u3, u4])


def plant_log(seed: int = 2015, duration: float = 24.0, rate: float = 100.0,
              vehicle: Vehicle | None = None) -> VehicleLog:
    """A flight log of ``vehicle`` (default :func:`truth_vehicle`) from quadlab's plant,
    at ``rate`` Hz (a divisor of the 1 kHz physics), with seeded MEMS noise."""
    vehicle = vehicle or truth_vehicle()
    config = SimConfig(duration=duration, physics_hz=1000.0, control_hz=100.0,
                       actuators="rotors", rotor_gyroscopic=True)
    result = simulate_loop(vehicle, ExcitingController(vehicle, seed), config=config,
                           name="vehicle-log")
    if result.status.value != "completed":
        raise RuntimeError(f"the excitation flight did not complete: {result.message}")
    every = int(round(1000.0 / rate))
    k = np.arange(0, result.t.size - 1, every)
    rng = np.random.default_rng(seed + 1)
    omega = np.array([body_rates(x) for x in result.x[k]])
    f = np.zeros((k.size, 3))
    f[:, 2] = result.u[k, 0] / vehicle.m
    mix = Mixer(vehicle)
    w_cmd = np.array([mix.rotor_speeds(u)[0] for u in result.u_cmd[k]])
    omega = omega + GYRO * rng.standard_normal(omega.shape)
    f = f + ACCEL * rng.standard_normal(f.shape)
    return VehicleLog(result.t[k], omega, f, result.w[k].copy(), w_cmd, "FLU",
                      "quadlab plant")


def main(path: Path = OUT) -> Path:
    """Write the example log."""
    return write_vehicle_log(plant_log(), path)


if __name__ == "__main__":
    print(f"wrote {main()}")
