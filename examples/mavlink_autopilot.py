"""A minimal MAVLink autopilot for `quadlab sitl`: it connects to the bridge over TCP, reads
HIL_STATE_QUATERNION (the true state), runs a quadlab controller (the scenario's PID cascade,
or the C code exported by `quadlab export c` with --controller-c) and answers each step with
HIL_ACTUATOR_CONTROLS. A stand-in for PX4 that shows the protocol, and what the tests fly.

    quadlab sitl --experiment position --port 4560 &
    python examples/mavlink_autopilot.py --experiment position --port 4560
    python examples/mavlink_autopilot.py --controller-c DIR ...   # the exported C code
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from quadlab import load_scenarios
from quadlab.controllers.cascade import CascadePID
from quadlab.deploy.sitl import geodetic_to_ned, rotor_speeds_to_outputs
from quadlab.frames import euler_rates_matrix_inv, ned_to_enu_state, quaternion_to_euler
from quadlab.mixer import Mixer


def state_from(msg, frame):
    """The thesis-order state (in ``frame``) of a HIL_STATE_QUATERNION."""
    phi, theta, psi = quaternion_to_euler(msg.attitude_quaternion)
    n, e, d = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    rates = euler_rates_matrix_inv(phi, theta) @ np.array([msg.rollspeed, msg.pitchspeed,
                                                           msg.yawspeed])
    x = np.array([n, msg.vx / 100, e, msg.vy / 100, d, msg.vz / 100,
                  phi, rates[0], theta, rates[1], psi, rates[2]])
    return ned_to_enu_state(x) if frame == "ENU" else x


def connect(host, port, timeout, wait=30.0):
    """A TCP connection to the bridge, retried for ``wait`` seconds (it may still be
    starting)."""
    import socket

    deadline = time.monotonic() + wait
    while True:
        try:
            return socket.create_connection((host, port), timeout=timeout)
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def fly(scenario, port, host="127.0.0.1", controller=None, timeout=120.0, duration=None):
    """Fly ``scenario`` through the bridge at ``host:port`` until it closes the link (or, with
    ``duration``, until the sensors' time reaches it: then this end disconnects, which ends
    the bridge's flight); returns the number of steps answered (``timeout``: the longest wait
    for a message, long enough for a first run's compilation on the simulator's side). Every
    step is answered; the controller runs at its own rate (the scenario's control rate) and
    its outputs are held in between, as an autopilot's mixer output is."""
    from pymavlink.dialects.v20 import common as mavlink

    ctrl = controller or CascadePID(scenario.controller, scenario.vehicle, scenario.frame)
    ctrl.reset()
    mixer = Mixer(scenario.vehicle, scenario.frame)
    sock = connect(host, port, timeout)
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    steps = 0
    h = 1.0 / scenario.config.control_hz
    t_next, c = -1.0, None
    try:
        while True:
            try:
                data = sock.recv(65536)
            except (TimeoutError, OSError):
                return steps
            if not data:  # the bridge closed the link: the run is over
                return steps
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() != "HIL_STATE_QUATERNION":
                    continue
                t = msg.time_usec * 1e-6
                if duration is not None and t >= duration:
                    return steps
                if c is None:
                    t_next = t
                if t >= t_next - 1e-7:
                    t_next += h
                    x = state_from(msg, scenario.frame)
                    u = ctrl.step(t, x, scenario.references.at(t))
                    w, _ = mixer.rotor_speeds(u)
                    c = list(rotor_speeds_to_outputs(w, scenario.vehicle)) + [0.0] * 12
                sock.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                    msg.time_usec, c, 0, 0).pack(mav))
                steps += 1
    finally:
        sock.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="thesis")
    ap.add_argument("--experiment", default=None)
    ap.add_argument("--port", type=int, default=4560)
    ap.add_argument("--controller-c", default=None)
    args = ap.parse_args()
    scenarios = load_scenarios(args.scenario)
    sc = next((s for s in scenarios if s.name == args.experiment), scenarios[0])
    ctrl = None
    if args.controller_c:
        from quadlab.deploy.export_c import CController

        ctrl = CController(args.controller_c)
    print(f"flew {fly(sc, args.port, controller=ctrl, duration=sc.config.duration)} steps")


if __name__ == "__main__":
    main()
