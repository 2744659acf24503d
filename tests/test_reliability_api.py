"""The Python API's bad arguments (issue 27, family a): a quadlab.errors exception that names
the argument, never a builtin AttributeError or a numpy error, and a memory estimate before a
large allocation, as the CLI makes (docs/reliability.md).
"""

import math
import time

import numpy as np
import pytest

from quadlab import SimConfig, Vehicle, linearize, load_scenarios, simulate, simulate_loop, trim
from quadlab.controllers.cascade import thesis_gains
from quadlab.errors import ArgumentError, ArgumentTypeError, InputError, LimitError, QuadlabError
from quadlab.mixer import Mixer
from quadlab.simulation import Disturbances, ReferenceSchedule
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.trim import TrimError

V = Vehicle.preset("benigno2015")


def _names(exc_info, name):
    """The error is quadlab's, a ValueError (or TypeError) for older callers, and names
    ``name`` in its message."""
    exc = exc_info.value
    assert isinstance(exc, QuadlabError) and isinstance(exc, (ValueError, TypeError))
    assert name in str(exc), str(exc)


@pytest.mark.parametrize("members, name", [
    (["abc"], "members[0]"),
    ([None], "members[0]"),
    ("abc", "members"),
    (42, "members"),
    ({"a": 1}, "members"),
])
def test_simulate_batch_names_a_member_that_is_not_one(members, name):
    with pytest.raises(ArgumentTypeError) as info:
        simulate_batch(members)
    _names(info, name)


@pytest.mark.parametrize("field, value", [
    ("vehicle", "benigno2015"), ("references", "abc"), ("disturbances", {"wind": 1}),
    ("gains", "pid"), ("controller_vehicle", 3),
])
def test_simulate_batch_names_the_field_of_a_member(field, value):
    good = dict(vehicle=V, gains=thesis_gains(), references=ReferenceSchedule())
    good[field] = value
    mb = BatchMember(**good)
    with pytest.raises(ArgumentTypeError) as info:
        simulate_batch([BatchMember(V, thesis_gains()), mb])
    _names(info, f"members[1].{field}")


@pytest.mark.parametrize("call, name", [
    (lambda: trim(V, environment="windy"), "environment"),
    (lambda: trim("benigno2015"), "vehicle"),
    (lambda: trim(V, yaw=1e300), "yaw"),
    (lambda: trim(V, yaw=float("nan")), "yaw"),
    (lambda: trim(V, yaw="north"), "yaw"),
    (lambda: trim(V, velocity="fast"), "velocity"),
    (lambda: trim(V, velocity=(1.0, 2.0)), "velocity"),
    (lambda: trim(V, velocity=(1e300, 0.0, 0.0)), "velocity"),
    (lambda: trim(V, tilt_max=None), "tilt_max"),
])
def test_trim_names_its_argument(call, name):
    with pytest.raises(TrimError) as info:
        call()
    _names(info, name)


@pytest.mark.parametrize("call, name", [
    (lambda: linearize("benigno2015"), "vehicle"),
    (lambda: linearize(None), "vehicle"),
    (lambda: linearize(V, at="abc"), "at"),
    (lambda: linearize(V, at=3.0), "at"),
    (lambda: linearize(V, psi0=1e300), "psi0"),
    (lambda: linearize(V, psi0=math.inf), "psi0"),
    (lambda: linearize(V, psi0="abc"), "psi0"),
    (lambda: linearize(V, psi0=np.zeros(3)), "psi0"),
    (lambda: linearize(V, rotors=True), "rotors"),
    (lambda: linearize(V, frame="XYZ"), "frame"),
])
def test_linearize_names_its_argument(call, name):
    with pytest.raises(InputError) as info:
        call()
    _names(info, name)


def test_the_wrong_type_is_also_a_type_error_and_carries_the_argument():
    with pytest.raises(TypeError) as info:
        linearize(V, at="abc")
    assert info.value.argument == "at"
    with pytest.raises(ArgumentError) as info:
        linearize(V, psi0=1e300)
    assert info.value.argument == "psi0" and isinstance(info.value, ValueError)


def test_in_range_arguments_still_answer():
    lin = linearize(V, psi0=1e3)
    assert np.all(np.isfinite(lin.A))
    tp = trim(V, yaw=-1e3)
    assert np.isfinite(tp.u).all()


@pytest.mark.parametrize("call, name", [
    (lambda: simulate_loop("benigno2015", thesis_gains()), "vehicle"),
    (lambda: simulate_loop(V, "pid"), "controller"),
    (lambda: simulate_loop(V, thesis_gains(), "abc"), "references"),
    (lambda: simulate_loop(V, thesis_gains(), config={"duration": 1}), "config"),
    (lambda: simulate_loop(V, thesis_gains(), disturbances="windy"), "disturbances"),
])
def test_simulate_loop_names_its_argument(call, name):
    with pytest.raises(ArgumentTypeError) as info:
        call()
    _names(info, name)


def test_simulate_loop_estimates_its_memory_before_allocating():
    t0 = time.perf_counter()
    with pytest.raises(LimitError) as info:
        simulate_loop(V, thesis_gains(), config=SimConfig(duration=1e9))
    assert time.perf_counter() - t0 < 5.0
    assert "simulate_loop" in str(info.value) and "--max-memory" in str(info.value)
    # the limit is the CLI's: raising it lets the estimate through (checked, not run)
    assert "TB" in str(info.value)


def test_simulate_loop_limit_follows_the_setting(monkeypatch):
    monkeypatch.setenv("QUADLAB_MAX_MEMORY", "1M")
    with pytest.raises(LimitError):
        simulate_loop(V, thesis_gains(), config=SimConfig(duration=10.0))
    monkeypatch.setenv("QUADLAB_MAX_MEMORY", "4G")
    res = simulate_loop(V, thesis_gains(), config=SimConfig(duration=0.1))
    assert res.status.value == "completed"


def test_simulate_batch_of_two_million_members_is_refused_at_once():
    mb = BatchMember(V, thesis_gains(), ReferenceSchedule(steps={"z": [(0.5, 1.0)]}))
    members = [mb] * 2_000_000
    t0 = time.perf_counter()
    with pytest.raises(LimitError) as info:
        simulate_batch(members, config=SimConfig(duration=1.0))
    assert time.perf_counter() - t0 < 10.0
    assert "2e+06 members" in str(info.value)


def test_simulate_batch_of_distinct_members_is_refused_before_packing(monkeypatch):
    monkeypatch.setenv("QUADLAB_MAX_MEMORY", "10M")
    members = [BatchMember(V.replace(m=V.m * (1 + k * 1e-6)), thesis_gains())
               for k in range(5000)]
    with pytest.raises(LimitError):
        simulate_batch(members, config=SimConfig(duration=1.0))


def test_a_batch_within_the_limit_runs():
    res = simulate_batch([BatchMember(V, thesis_gains())] * 3, config=SimConfig(duration=0.2))
    assert len(res.status) == 3


def test_disturbances_and_config_are_checked_too():
    with pytest.raises(ArgumentTypeError) as info:
        simulate_batch([BatchMember(V, thesis_gains())], config="fast")
    _names(info, "config")
    with pytest.raises(ArgumentTypeError) as info:
        simulate_batch([BatchMember(V, thesis_gains())], record_every="2")
    _names(info, "record_every")


@pytest.mark.parametrize("call, cls, name", [
    (lambda: simulate_loop(V, thesis_gains(), x0="abc"), InputError, "initial state"),
    (lambda: simulate_loop(V, thesis_gains(), trajectory="abc"), ArgumentTypeError,
     "trajectory"),
    (lambda: simulate_batch([BatchMember(V, thesis_gains(), trajectory=5)]),
     ArgumentTypeError, "members[0].trajectory"),
    (lambda: simulate_batch([BatchMember(V, thesis_gains(), x0="abc")]), InputError,
     "initial state"),
    (lambda: ReferenceSchedule(steps="abc"), InputError, "reference steps"),
    (lambda: ReferenceSchedule(steps={"z": "abc"}), InputError, "reference 'z'"),
    (lambda: ReferenceSchedule(steps={"z": [(1.0,)]}), InputError, "reference 'z'"),
    (lambda: ReferenceSchedule(initial=5), InputError, "initial"),
    (lambda: ReferenceSchedule(initial=["a"] * 6), InputError, "initial"),
    (lambda: Disturbances(wind_velocity="abc"), InputError, "wind_velocity"),
    (lambda: Disturbances(gust_velocity=None), InputError, "gust_velocity"),
    (lambda: V.replace(nosuch=1.0), QuadlabError, "'nosuch'"),
    (lambda: simulate("abc"), ArgumentTypeError, "scenario"),
    (lambda: load_scenarios(5), QuadlabError, "source"),
    (lambda: Mixer("abc"), ArgumentTypeError, "vehicle"),
    (lambda: Mixer(V, "XYZ"), InputError, "frame"),
    (lambda: linearize(V).transfer_function("q", "U1"), KeyError, "no such output/input"),
])
def test_more_of_the_family_name_their_argument(call, cls, name):
    with pytest.raises(cls) as info:
        call()
    assert isinstance(info.value, QuadlabError), type(info.value)
    assert name in str(info.value), str(info.value)


def test_a_batch_member_index_out_of_range_is_named():
    res = simulate_batch([BatchMember(V, thesis_gains())], config=SimConfig(duration=0.1),
                         record="full")
    for k in (5, -2, "0", 1.0):
        with pytest.raises(ArgumentError, match="k must be a member's index, 0 to 0"):
            res.member(k)
    assert res.member(0).t.size > 1 and res.member(-1).t.size > 1


def test_a_long_batch_is_estimated_before_its_reference_buffer():
    t0 = time.perf_counter()
    with pytest.raises(LimitError, match="control steps"):
        simulate_batch([BatchMember(V, thesis_gains())], config=SimConfig(duration=1e9))
    assert time.perf_counter() - t0 < 5.0
