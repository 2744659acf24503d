"""Fuzzing the loaders (issue 11): hostile scenario, vehicle, gains and study files.

The property: a file loads, or the loader raises quadlab's own error
(:class:`quadlab.errors.QuadlabError`), quickly and without a large allocation. Never an
IndexError, OverflowError, TypeError, RecursionError or MemoryError from deep inside.

CI runs a bounded number of examples per property (``QUADLAB_FUZZ_EXAMPLES``, default
40); ``QUADLAB_FUZZ_EXAMPLES=5000 pytest tests/test_reliability_fuzz.py`` is the longer
run (docs/reliability.md gives its last count).
"""

import json
import math
import os
import time
import typing
from pathlib import Path

import pytest
import tomllib
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from quadlab.config.gains import load_gains_file
from quadlab.config.scenarios import load_scenarios
from quadlab.config.schema import ExperimentModel
from quadlab.errors import QuadlabError
from quadlab.studies.schema import StudyModel, check_study_size, load_study
from quadlab.vehicle import Vehicle

EXAMPLES = int(os.environ.get("QUADLAB_FUZZ_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
SECONDS = 20.0  # per example, at most (a load takes milliseconds)


# ------------------------------------------------------------------ a TOML writer
def toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}"
                                for k, x in v.items()) + " }"
    raise TypeError(type(v))


def toml_doc(d: dict) -> str:
    return "".join(f"{json.dumps(str(k))} = {toml_value(v)}\n" for k, v in d.items())


# ------------------------------------------------------------------ hostile values
hostile_leaf = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, 1e7, 1e6, -5.0, 2**63, 2**64, 1.5]),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.sampled_from([0, 1, -1, 10**18, 2**31]),
    st.text(max_size=12),
    st.sampled_from(["", "../x", "nan", "1 kg", "31 cm", "955 rpm", "90 deg", "\x00", "z",
                     "circle", "pid", "lqr", "rotors", "NED", "benigno2015"]),
    st.booleans(),
)


def deep(depth: int) -> object:
    value: object = 1.0
    for _ in range(depth):
        value = [value]
    return value


hostile = st.recursive(
    hostile_leaf,
    lambda children: st.one_of(st.lists(children, max_size=5),
                               st.dictionaries(st.text(max_size=6), children, max_size=3)),
    max_leaves=12,
) | st.integers(min_value=2, max_value=60).map(deep)


def _model_of(annotation: object) -> type[BaseModel] | None:
    for a in (annotation, *typing.get_args(annotation)):
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def tables(model: type[BaseModel], depth: int = 0) -> st.SearchStrategy:
    """Dicts with the model's keys (and a stray one) holding hostile values or sub-tables."""
    values = {}
    for name, info in model.model_fields.items():
        sub = _model_of(info.annotation)
        if sub is not None and depth < 3:
            values[name] = st.one_of(tables(sub, depth + 1), hostile)
        else:
            values[name] = hostile
    keys = list(values)
    return st.lists(st.sampled_from(keys + ["stray"]), max_size=6, unique=True).flatmap(
        lambda ks: st.fixed_dictionaries({k: values.get(k, hostile) for k in ks}))


def check(load, path) -> None:
    t0 = time.perf_counter()
    try:
        load(path)
        event("loaded")
    except QuadlabError as exc:
        event(f"refused: {type(exc).__name__}")
    assert time.perf_counter() - t0 < SECONDS


# ------------------------------------------------------------------ properties
@SETTINGS
@given(doc=tables(ExperimentModel), experiments=st.lists(tables(ExperimentModel), max_size=2))
def test_hostile_scenarios(tmp_path, doc, experiments):
    if experiments:
        doc = {**doc, "experiment": experiments}
    f = tmp_path / "s.toml"
    f.write_text(toml_doc(doc), encoding="utf-8")
    check(load_scenarios, f)


def _paths(d: object, prefix: tuple = ()) -> list[tuple]:
    """Every key path (and list position) into a parsed TOML document."""
    out = [prefix] if prefix else []
    if isinstance(d, dict):
        for k, v in d.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(d, list):
        for i, v in enumerate(d[:3]):
            out += _paths(v, (*prefix, i))
    return out


def _set(d: object, path: tuple, value: object) -> object:
    import copy

    d = copy.deepcopy(d)
    node = d
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    return d


_EXAMPLE_DOCS = []
for _f in sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml")):
    _doc = tomllib.loads(_f.read_text(encoding="utf-8"))
    if "vehicle" in _doc and isinstance(_doc["vehicle"], dict) and "file" in _doc["vehicle"]:
        continue  # its vehicle file is relative to examples/
    _EXAMPLE_DOCS.append((_f.name, _doc))


@SETTINGS
@given(data=st.data())
def test_one_hostile_value_in_a_valid_scenario(tmp_path, data):
    """One field of a shipped example replaced: reaches the checks after the schema."""
    name, doc = data.draw(st.sampled_from(_EXAMPLE_DOCS), label="example")
    for _ in range(data.draw(st.integers(1, 2), label="changes")):
        paths = _paths(doc)
        if not paths:
            break
        path = data.draw(st.sampled_from(paths), label="path")
        doc = _set(doc, path, data.draw(hostile, label="value"))
    f = tmp_path / "s.toml"
    f.write_text(toml_doc(doc), encoding="utf-8")
    check(load_scenarios, f)


vehicle_keys = st.sampled_from(Vehicle.field_names() + ["stray", "vehicle"])
plausible_vehicle = {"m": 1.2, "l": 0.31, "Ixx": 0.0098, "Iyy": 0.0098, "Izz": 0.0163}


@SETTINGS
@given(changes=st.dictionaries(vehicle_keys, hostile, max_size=5), base=st.booleans())
def test_hostile_vehicles(tmp_path, changes, base):
    doc = {**(plausible_vehicle if base else {}), **changes}
    f = tmp_path / "v.toml"
    f.write_text(toml_doc(doc), encoding="utf-8")
    check(Vehicle.from_toml, f)


loops = st.sampled_from(["z", "roll", "pitch", "yaw", "x", "y", "thrust"])
gain_keys = st.sampled_from(["kp", "ki", "kd", "n", "b", "c", "u_min", "u_max", "kb",
                             "anti_windup", "integrator", "stray"])


@SETTINGS
@given(tables_=st.dictionaries(loops, st.one_of(st.dictionaries(gain_keys, hostile,
                                                                max_size=4), hostile),
                               max_size=3),
       wrap=st.sampled_from(["", "gains", "controller.gains", "controller"]))
def test_hostile_gains(tmp_path, tables_, wrap):
    doc: dict = tables_
    for part in reversed([p for p in wrap.split(".") if p]):
        doc = {part: doc}
    f = tmp_path / "g.toml"
    f.write_text(toml_doc(doc), encoding="utf-8")

    def load(path):
        load_scenarios("thesis", load_gains_file(path))

    check(load, f)


@SETTINGS
@given(doc=tables(StudyModel),
       params=st.dictionaries(st.sampled_from(["m", "Ixx", "gains.z.kp", "motor_tau",
                                               "disturbances.control_delay", "nope"]),
                              st.fixed_dictionaries({"dist": st.sampled_from(
                                  ["normal", "uniform", "lognormal", "gamma"])},
                                  optional={"std": hostile, "rel": hostile, "low": hostile,
                                            "high": hostile, "rel_std": hostile,
                                            "bounds": hostile}), max_size=2))
def test_hostile_studies(tmp_path, doc, params):
    if params:
        doc = {**doc, "parameters": params}
    f = tmp_path / "st.toml"
    f.write_text(toml_doc(doc), encoding="utf-8")

    def load(path):
        study = load_study(path)
        check_study_size(study, "sweep" if study.sweep else "montecarlo")

    check(load, f)


@SETTINGS
@given(data=st.binary(max_size=300), prefix=st.sampled_from([b"", b"duration = ",
                                                             b"[vehicle]\n", b"m = "]))
def test_binary_files(tmp_path, data, prefix):
    for name, load in (("s.toml", load_scenarios), ("v.toml", Vehicle.from_toml),
                       ("g.toml", load_gains_file), ("st.toml", load_study)):
        f = tmp_path / name
        f.write_bytes(prefix + data)
        check(load, f)


@pytest.mark.parametrize("name", ["s.toml", "v.toml", "g.toml", "st.toml"])
def test_a_folder_or_a_missing_file(tmp_path, name):
    loaders = {"s.toml": load_scenarios, "v.toml": Vehicle.from_toml,
               "g.toml": load_gains_file, "st.toml": load_study}
    (tmp_path / "d.toml").mkdir()
    for path in (tmp_path / "d.toml", tmp_path / "missing.toml"):
        with pytest.raises(QuadlabError):
            loaders[name](path)
