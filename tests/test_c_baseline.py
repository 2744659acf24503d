"""The plain-C baseline of benchmarks/bench_engine.py computes quadlab's numbers.

``benchmarks/c_loop.c`` repeats quadlab's default closed loop (quaternion plant, RK4, the
cascade PID with the position loop, mixer, checks, streaming metrics) operation by operation,
built without FMA contraction, with quadlab's own atan2: its records and summaries equal
quadlab's bit for bit (asserted here to 1e-9 as the benchmark's contract, so that a harmless
reordering in the engine does not fail it). With libm's atan2 instead (``-DQL_LIBM_ATAN2``) the
two differ by about 1e-15 in the final state and 1e-12 along the records.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.single import simulate_loop

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_engine.py"
_spec = importlib.util.spec_from_file_location("bench_engine", _PATH)
be = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("bench_engine", be)  # (its dataclass looks its module up)
_spec.loader.exec_module(be)

pytestmark = pytest.mark.skipif(be.find_cc() is None, reason="no C compiler")

TOL = 1e-9


@pytest.fixture(scope="module", params=[False, True], ids=["quadlab-atan2", "libm-atan2"])
def c_loop(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("c_loop")
    try:
        return be.CLoop(tmp, openmp=True, libm_atan2=request.param)
    except RuntimeError:  # a compiler without OpenMP: the batch runs serially
        return be.CLoop(tmp, openmp=False, libm_atan2=request.param)


def test_single_flight_matches_simulate_loop(c_loop):
    v, gains, refs, cfg = be.workload()
    res = simulate_loop(v, gains, refs, config=cfg)
    status, kend, xf, rec = c_loop.single(be.pack([v], gains, refs, cfg))
    assert res.ok and status == 0 and kend == cfg.n_ctrl * cfg.n_sub
    assert np.abs(xf - res.x[-1]).max() <= TOL
    ours = np.column_stack([res.t, res.x, res.u, res.u_cmd, res.w,
                            res.saturated.astype(float), res.reference])
    assert rec.shape == ours.shape
    assert np.abs(rec - ours).max() <= TOL
    # the flight arrives: a real closed loop, not two equal wrong answers
    assert np.abs(xf[[0, 2, 4]] - 1.0).max() < 0.05


def test_batch_matches_simulate_batch(c_loop):
    v, gains, refs, cfg = be.workload()
    vehicles = be.batch_vehicles(8, seed=3)
    members = [BatchMember(pv, gains, refs, controller_vehicle=v) for pv in vehicles]
    res = simulate_batch(members, config=cfg)
    summ = c_loop.batch(be.pack(vehicles, gains, refs, cfg, controller_vehicle=v))
    np.testing.assert_array_equal(summ[:, 0], res.status)
    np.testing.assert_allclose(summ[:, 1], res.t_end, rtol=0, atol=TOL)
    np.testing.assert_allclose(summ[:, 2], res.saturation_fraction, rtol=0, atol=TOL)
    np.testing.assert_allclose(summ[:, 3:7], res.peak_commands, rtol=0, atol=TOL)
    np.testing.assert_allclose(summ[:, 7:19], res.final_state, rtol=0, atol=TOL)
    ours = np.column_stack([res.metrics[loop][name] for loop in be.LOOPS
                            for name in res.metrics[loop]])
    np.testing.assert_allclose(summ[:, 19:], ours, rtol=0, atol=TOL)  # NaN where NaN
    # the members differ (mass, inertia), so the compiler could not share their work
    assert np.ptp(summ[:, 7 + 4]) > 0.0 or np.ptp(summ[:, 7]) > 0.0
