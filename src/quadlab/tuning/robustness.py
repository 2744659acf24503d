"""A tuned loop's robustness: margins and crossovers of the sampled loop, closed-loop poles,
step metrics, and whether the commands stayed within what the rotors can deliver.
"""

from __future__ import annotations

from typing import Any

from ..controllers.base import LOOP_TABLE
from ..controllers.cascade import CascadeGains
from ..mixer import input_range
from ..simulation import simulate_loop
from ..vehicle import Vehicle
from .frequency import loop_model, margins
from .loops import TUNABLE_LOOPS, loop_margins
from .optimize import Constraints, LoopExperiment

__all__ = ["robustness_report"]


def robustness_report(vehicle: Vehicle, frame: str, gains: CascadeGains,
                      experiments: dict[str, LoopExperiment],
                      constraints: Constraints | None = None) -> dict[str, dict[str, Any]]:
    """Per loop: margins and crossovers, closed-loop poles, step metrics, and whether the
    commands stayed within what the rotors can deliver.

    The margins (gain, phase, delay, peak sensitivity) are those of the sampled loop with
    the experiment's motor lag and control delay (:mod:`quadlab.tuning.frequency`), or,
    given ``constraints``, of the loop model they are constrained on
    (:meth:`Constraints.robust_model`: at least its motor lag, its extra delay), the one
    the tuner checked the delay-margin and Ms limits on; ``loop_model`` says which. The
    poles are those of the PID on the zero-order-hold double integrator
    (:func:`~quadlab.tuning.loops.loop_margins`).
    """
    lower, upper = input_range(vehicle, frame)
    out = {}
    for loop, exp in experiments.items():
        g = gains.loop(loop)
        rep = loop_margins(vehicle, loop, g, frame)
        model = loop_model(vehicle, loop, frame, g.h, exp.config, exp.disturbances)
        if constraints is not None:
            model = constraints.robust_model(model)
        marg = margins(g, model)
        rep.update({"gain_margin": marg.gain_margin, "gain_margin_db": marg.gain_margin_db,
                    "phase_margin_deg": marg.phase_margin_deg,
                    "delay_margin_s": marg.delay_margin_s,
                    "peak_sensitivity": marg.peak_sensitivity,
                    "gain_crossover_rad_s": marg.gain_crossover_rad_s,
                    "phase_crossover_rad_s": marg.phase_crossover_rad_s,
                    "stable": marg.stable, "loop_model": model.describe()})
        res = simulate_loop(vehicle, gains, exp.references, frame=frame, config=exp.config,
                            x0=exp.x0, disturbances=exp.disturbances)
        y = res.x[:, TUNABLE_LOOPS[loop].state]
        m = res.metrics()[loop]
        inp = TUNABLE_LOOPS[loop].command
        cmd = res.u_cmd[:, inp]
        sat = res.saturation_fraction()
        rep.update({"kp": g.kp, "ki": g.ki, "kd": g.kd, "n": g.n, "b": g.b, "c": g.c,
                    "status": res.status.value, "metrics": m.to_dict(),
                    "command_range": [float(cmd.min()), float(cmd.max())],
                    "rotor_range": [float(lower[inp]), float(upper[inp])],
                    "saturation_fraction": sat,
                    "within_rotor_limits": bool(cmd.min() >= lower[inp] - 1e-9
                                                and cmd.max() <= upper[inp] + 1e-9
                                                and sat == 0.0)})
        rep["_response"] = (res.t, y, res.reference[:, LOOP_TABLE[loop].reference])
        rep["_model"] = model
        rep["_gains"] = g
        out[loop] = rep
    return out
