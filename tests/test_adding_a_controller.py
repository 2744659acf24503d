"""docs/controllers.md "Adding a controller": its toy controller (a law in a kernel, a thin
class, one registration) flies in a batch, in a single run and through its Python step."""

import re
from pathlib import Path

import numpy as np
import pytest

import quadlab
from quadlab._engine.control import K_EXTENSION, kernel_of, pack_controller

DOC = Path(__file__).resolve().parents[1] / "docs" / "controllers.md"


@pytest.fixture(scope="module")
def toy():
    """The namespace of the section's example, run once (it flies its batch)."""
    section = DOC.read_text(encoding="utf-8").split("## Adding a controller", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)
    return ns


def test_the_toy_flies_its_batch_to_its_set_points(toy):
    batch = toy["batch"]
    assert np.all(batch.status == 0), batch.status
    np.testing.assert_allclose(batch.final_state[:, 4], [0.5, 1.0, 1.5], atol=5e-3)
    assert toy["PD_HOVER"] >= K_EXTENSION
    assert kernel_of([pack_controller(toy["members"][0].gains)]) is toy["pd_hover_kernel"]


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_the_toy_flies_the_same_in_a_batch_alone_and_from_python(toy, frame):
    v = toy["vehicle"]
    up = 1.0 if frame == "ENU" else -1.0
    refs = quadlab.ReferenceSchedule(steps={"z": [(0.2, up)], "psi": [(1.0, 0.3)]})
    config = quadlab.SimConfig(duration=3.0)
    ctrl = toy["PDHover"](v, frame)
    single = quadlab.simulate_loop(v, ctrl, refs, frame=frame, config=config)
    assert single.ok and abs(single.x[-1, 4] - up) < 0.02 and abs(single.x[-1, 10] - 0.3) < 0.01
    batch = quadlab.simulate_batch([quadlab.BatchMember(v, ctrl, refs)] * 2, frame=frame,
                                   config=config, record="full")
    np.testing.assert_array_equal(batch.records[0][:, 1:13], single.x)
    sub = type("PyPDHover", (toy["PDHover"],), {})  # not registered: its step from Python
    py = quadlab.simulate_loop(v, sub(v, frame), refs, frame=frame, config=config)
    np.testing.assert_allclose(py.x, single.x, rtol=0, atol=1e-12)


def test_one_registered_kernel_per_batch_and_bad_options(toy):
    P = pack_controller(toy["PDHover"](toy["vehicle"]))
    with pytest.raises(ValueError, match="one kernel registered outside the engine"):
        kernel_of([P, P + np.eye(1, len(P))[0]])  # a second registered kernel id
    with pytest.raises(TypeError, match="KERNEL_SIGNATURE"):
        toy["register"](toy["PDHover"], toy["PDHover"].pack, lambda *a: None)
    with pytest.raises(quadlab.errors.InputError, match="bandwidths"):
        toy["PDHover"](toy["vehicle"], bandwidth=0.0)
