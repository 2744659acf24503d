"""The gains file that `quadlab tune` writes is exactly what `--gains` reads."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadlab import load_scenarios
from quadlab.config.gains import gains_toml, load_gains_file, toml_number
from quadlab.controllers import thesis_gains

finite = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False, allow_infinity=False)
weight = st.floats(min_value=0.0, max_value=1.0)
filt = st.one_of(st.none(), st.floats(min_value=1e-3, max_value=199.0))  # n h < 2 (forward Euler)
numpy_or_not = st.sampled_from([float, np.float64, np.float32])


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kp=finite, ki=finite, kd=finite, n=filt, b=weight, c=weight, kind=numpy_or_not)
def test_gains_toml_round_trip(tmp_path, kp, ki, kd, n, b, c, kind):
    kp, ki, kd, b, c = (float(kind(v)) for v in (kp, ki, kd, b, c))
    base = thesis_gains("ENU")
    g = base.roll.with_gains(kp, ki, kd)
    g = replace(g, n=None if n is None else float(kind(n)), b=b, c=c)
    gains = base.replace(roll=g, yaw=g)
    # the writer is given numpy scalars where the tuner has them
    text = gains_toml(gains, ("roll", "yaw"), "header\nsecond line")
    path = tmp_path / "g.toml"
    path.write_text(text, encoding="utf-8")
    sc = load_scenarios("thesis", overrides=load_gains_file(path))[1]
    for loop in ("roll", "yaw"):
        got = sc.controller.loop(loop)
        assert (got.kp, got.ki, got.kd, got.b, got.c) == (g.kp, g.ki, g.kd, g.b, g.c)
        assert got.n == g.n


def test_toml_number_takes_numpy_scalars_and_refuses_nan():
    assert toml_number(np.float64(2.961581174080358)) == "2.961581174080358"
    assert toml_number(np.float32(0.5)) == "0.5"
    assert toml_number(1e-5) == "1e-05" and toml_number(math.inf) == "inf"
    with pytest.raises(ValueError, match="NaN"):
        toml_number(float("nan"))
