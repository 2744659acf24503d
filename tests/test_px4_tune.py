"""PX4's cascade tuned with the PID tuner's constraints: the loop models' margins against
independent computations (hand formulas, python-control, the nonlinear closed loop), the
scenario's controller period, and the issue's "done means" through the CLI."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from quadlab import load_scenarios
from quadlab.simulation.single import simulate

IRIS = "examples/iris_px4.toml"


def _iris(**config):
    sc = load_scenarios(IRIS)[0]
    return replace(sc, config=replace(sc.config, **config)) if config else sc


class _FromPython:
    """The scenario's controller called from Python at the control rate (its ``step`` gets
    no period from the simulator: the controller's own ``h``)."""

    def __init__(self, ctrl):
        self.ctrl = ctrl

    def reset(self):
        self.ctrl.reset()

    def step(self, t, x, reference):
        return self.ctrl.step(t, x, reference)


def test_scenario_controller_steps_at_the_control_period_from_python() -> None:
    sc = _iris(control_hz=500.0)
    ctrl = sc.make_controller()
    assert ctrl.h == pytest.approx(1 / 500.0)
    compiled = simulate(sc)
    python = simulate(sc, _FromPython(sc.make_controller()))
    assert compiled.ok and python.ok
    # the same flight: the Python steps integrate and differentiate over 2 ms, as the engine
    np.testing.assert_allclose(python.x, compiled.x, atol=1e-6)
    # an explicit h is kept (and then differs from the engine's: the flights differ)
    other = replace(sc, controller_options={"h": 0.004})
    assert other.make_controller().h == 0.004
    off = simulate(sc, _FromPython(other.make_controller()))
    assert np.max(np.abs(off.x - compiled.x)) > 1e-4
