"""The package's layout (issue 10): modules by concept in layers, no cycles, no upward imports,
one of each thing (TOML reader, status enum, loop table, gains form), renamed keys that say
their new names."""

import ast
import re
from pathlib import Path

import numpy as np
import pytest

import quadlab
from quadlab.controllers.base import LOOP_TABLE, REFERENCE_NAMES, loop_of_channel
from quadlab.frames import INPUT_NAMES, STATE_NAMES

SRC = Path(quadlab.__file__).resolve().parent

#: Layers from the bottom up: a module may import from its own layer and the ones below.
LAYERS = [
    ("model", ["quadlab.errors", "quadlab._args", "quadlab.units", "quadlab.limits",
               "quadlab.frames", "quadlab._version", "quadlab.config", "quadlab.config.toml",
               "quadlab.vehicle",
               "quadlab._generated", "quadlab.model", "quadlab.derivation", "quadlab.mixer",
               "quadlab.faults", "quadlab.battery",
               "quadlab.linear", "quadlab.metrics", "quadlab.identify", "quadlab.outputs",
               "quadlab._jitcache", "quadlab._engine", "quadlab._extras", "quadlab._manual",
               "quadlab.sensors", "quadlab.estimation"]),
    ("controllers", ["quadlab.controllers"]),
    ("simulation", ["quadlab.simulation", "quadlab.trim"]),
    ("config", ["quadlab.config.schema", "quadlab.config.scenarios", "quadlab.config.gains",
                "quadlab.config.px4params"]),
    ("workflows", ["quadlab.tuning", "quadlab.studies", "quadlab.deploy", "quadlab.learn",
                   "quadlab.envs"]),
    ("presentation", ["quadlab.report", "quadlab.lab"]),
    ("entry", ["quadlab.cli", "quadlab.__main__", "quadlab._warm"]),
]


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts)


def _top_level(body):
    """Statements that run on import (not those under ``if TYPE_CHECKING:``)."""
    for node in body:
        yield node
        if isinstance(node, ast.If) and not (isinstance(node.test, ast.Name)
                                             and node.test.id == "TYPE_CHECKING"):
            yield from _top_level(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            yield from _top_level(node.body + node.orelse + node.finalbody
                                  + [s for h in node.handlers for s in h.body])


def _every_import(tree):
    """Every statement of a module, at any depth, except those under ``if TYPE_CHECKING:``."""
    skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
            and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"
            for s in node.body for n in ast.walk(s)}
    return (node for node in ast.walk(tree) if id(node) not in skip)


def import_graph(inside_functions: bool = False) -> dict[str, set[str]]:
    """Module -> the package modules it imports when it is imported (``inside_functions``:
    and those its functions import when they run, ``TYPE_CHECKING`` blocks left out).
    """
    paths = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        deps = set()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        nodes = _every_import(tree) if inside_functions else _top_level(tree.body)
        for node in nodes:
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    deps.add(sub if sub in paths else target)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in paths and d != name}
    return graph


def layer_of(module: str) -> int | None:
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and \
                    (best is None or len(prefix) > best[1]):
                best = (i, len(prefix))
    return None if best is None else best[0]


def test_every_module_has_a_layer():
    missing = sorted(m for m in import_graph() if m != "quadlab" and layer_of(m) is None)
    assert missing == [], "modules outside every layer of tests/test_layout.py"


def test_no_module_imports_from_a_layer_above_its_own():
    graph = import_graph()
    upward = [f"{m} ({LAYERS[layer_of(m)][0]}) imports {d} ({LAYERS[layer_of(d)][0]})"
              for m in sorted(graph) if m != "quadlab" for d in sorted(graph[m])
              if d != "quadlab" and layer_of(d) > layer_of(m)]
    assert upward == []


def test_no_module_inside_the_package_imports_the_public_namespace():
    """Only users import ``quadlab`` itself; the package's modules import where a name lives
    (the namespace imports nearly everything, so importing it from inside is an upward
    import in disguise)."""
    graph = import_graph()
    assert sorted(m for m, deps in graph.items() if "quadlab" in deps) == []


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph`` (one per back edge of a depth-first search)."""
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    return cycles


def test_the_import_graph_has_no_cycle():
    assert [" -> ".join(c) for c in _cycles(import_graph())] == []


def test_no_cycle_counting_the_imports_inside_functions():
    """A function-level import hides a circle from Python but not from a reader: the
    engine that imports the controllers it runs, a schema that imports the members built
    from it. Counting every import, the package is still a tree of layers."""
    assert [" -> ".join(c) for c in _cycles(import_graph(inside_functions=True))] == []


def test_the_engine_imports_nothing_above_the_model_layer():
    """The engine knows no controller: each controller module registers its pack function
    (and a kernel of its own, if any) with ``quadlab._engine.control.register``; ``_engine``
    imports (even inside functions) nothing from controllers, config, simulation or above."""
    graph = import_graph(inside_functions=True)
    up = sorted(f"{m} imports {d}" for m in graph if m.startswith("quadlab._engine")
                for d in graph[m] if layer_of(d) != 0 or d.startswith("quadlab.config"))
    assert up == []


def test_one_toml_reader():
    """tomllib is imported by config/toml.py and nowhere else in the package."""
    users = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
                   if re.search(r"^\s*(import tomllib|import tomli\b|from tomllib)",
                                p.read_text(encoding="utf-8"), re.M))
    assert users == ["config/toml.py"]


def test_the_loop_table_agrees_with_the_state_reference_and_input_layouts():
    assert tuple(LOOP_TABLE) == ("x", "y", "z", "roll", "pitch", "yaw")
    for lp in LOOP_TABLE.values():
        assert STATE_NAMES[lp.state] == lp.channel
        assert REFERENCE_NAMES[lp.reference] == lp.channel
        assert loop_of_channel(lp.channel) is lp
    # the thesis's input assignment: U1 altitude, U2 roll, U3 pitch, U4 yaw
    assert {lp.name: lp.command for lp in LOOP_TABLE.values()} == \
        {"x": None, "y": None, "z": 0, "roll": 1, "pitch": 2, "yaw": 3}
    assert [INPUT_NAMES[LOOP_TABLE[n].command] for n in ("z", "roll", "pitch", "yaw")] == \
        ["U1", "U2", "U3", "U4"]
    with pytest.raises(KeyError, match="channels"):
        loop_of_channel("w")


def test_batch_members_report_the_status_enum_of_single_runs(thesis_vehicle):
    v = thesis_vehicle
    refs = quadlab.ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    gains = quadlab.thesis_gains()
    cfg = quadlab.SimConfig(duration=1.0)
    far = np.zeros(12)
    far[0] = 100.0  # 100 m from its reference: out of bounds (max_distance 50 m)
    crashed = quadlab.BatchMember(v, gains, refs, x0=far)
    batch = quadlab.simulate_batch([quadlab.BatchMember(v, gains, refs), crashed], config=cfg)
    single = [quadlab.simulate_loop(v, gains, refs, config=cfg),
              quadlab.simulate_loop(v, gains, refs, config=cfg, x0=crashed.x0)]
    assert single[1].status is quadlab.SimStatus.OUT_OF_BOUNDS
    assert batch.statuses() == [r.status for r in single]
    assert all(isinstance(s, quadlab.SimStatus) for s in batch.statuses())
    assert batch.status_names() == [s.value for s in batch.statuses()]


def test_a_scenario_using_the_old_wind_key_is_told_its_new_name(tmp_path):
    from quadlab.cli import main

    f = tmp_path / "s.toml"
    f.write_text('duration = 1.0\n[disturbances]\nwind = [1.0, 0.0, 0.0]\n')
    with pytest.raises(quadlab.ScenarioError, match="'wind' is now called 'external_force'"):
        quadlab.load_scenarios(f)
    assert main(["simulate", str(f), "--no-figures", "--out", str(tmp_path / "o")]) == 2


def test_external_force_is_the_constant_force_the_old_key_was(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('duration = 1.0\n[disturbances]\nexternal_force = [1.0, 0.0, -2.0]\n'
                 'force_steps = [[0.5, 0.0, 3.0, 0.0]]\n')
    (sc,) = quadlab.load_scenarios(f)
    assert sc.disturbances.force_steps == ((0.0, 1.0, 0.0, -2.0), (0.5, 1.0, 3.0, -2.0))


def test_a_study_using_the_old_wind_parameter_is_told_its_new_name(tmp_path):
    from quadlab.errors import StudyError
    from quadlab.studies import load_study

    f = tmp_path / "study.toml"
    f.write_text('[study]\nexperiment = "z-step"\nsamples = 4\n'
                 '[parameters]\n"disturbances.wind_x" = { dist = "uniform", low = -1.0, '
                 'high = 1.0 }\n')
    with pytest.raises(StudyError, match="now called 'disturbances.force_x'"):
        load_study(f)
    f.write_text(f.read_text().replace("wind_x", "force_x"))
    assert load_study(f).parameters


def test_what_the_tuner_writes_is_what_gains_files_and_study_keys_read(tmp_path):
    """One gains form: gains_toml's file is read back by --gains into the same CascadeGains,
    and a study's gains.LOOP.kp key changes exactly that gain."""
    from quadlab.config.gains import gains_toml, load_gains_file
    from quadlab.studies.members import apply_member

    gains = quadlab.thesis_gains()
    tuned = gains.replace(z=gains.loop("z").with_gains(21.5, 0.5, 9.25))
    f = tmp_path / "g.toml"
    f.write_text(gains_toml(tuned, ("z", "roll"), "test"))
    (sc,) = quadlab.load_scenarios("thesis", overrides=load_gains_file(f))[:1]
    assert sc.controller.loop("z") == tuned.loop("z")
    assert sc.controller.loop("roll") == tuned.loop("roll")
    member = apply_member(sc, {"gains.z.kp": 30.0}, seed=1)
    assert member.gains.loop("z").kp == 30.0
    assert member.gains.loop("z").kd == tuned.loop("z").kd
    assert member.gains.loop("roll") == tuned.loop("roll")


def test_every_name_of_the_public_namespace_is_documented():
    undocumented = []
    for name in quadlab.__all__:
        obj = getattr(quadlab, name)
        if isinstance(obj, (str, tuple, list, dict, int, float)):  # constants: the module says
            continue
        if not (getattr(obj, "__doc__", None) or "").strip():
            undocumented.append(name)
    assert undocumented == []
    assert quadlab.__doc__ and "import quadlab as ql" in quadlab.__doc__
