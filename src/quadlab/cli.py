"""The ``quadlab`` command line: a thin layer over the Python API.

Exit statuses (``quadlab docs reliability``): 0 success, 2 invalid input, 3 a run or study
that did not succeed (its summaries are still written), 4 an infrastructure failure (an
output that cannot be written or is locked by another run, an unreachable Dask
scheduler, a lost link), 1 an internal error (a bug: the message says so; ``quadlab
--debug`` shows the traceback of any error).
"""

from __future__ import annotations

import json
import math
import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ._extras import install_hint
from .errors import (
    EXIT_INFRASTRUCTURE,
    EXIT_INTERNAL,
    ArgumentError,
    InfrastructureError,
    QuadlabError,
    RunError,
)
from .frames import FRAMES
from .limits import ENV_MAX_MEMORY, parse_size
from .linear import linearize
from .outputs import OutputDir, atomic_path
from .units import UnitError
from .vehicle import Vehicle, VehicleError

#: the install command of the reports' and the lab's packages, for the help texts
_LAB = install_hint("lab")

if TYPE_CHECKING:  # annotations only (the studies load when a study command runs)
    from .studies import Study, StudyResult

__all__ = ["main", "cli", "load_vehicle"]


def load_vehicle(spec: str, overrides: tuple[str, ...] = ()) -> Vehicle:
    """Resolve ``--vehicle NAME|FILE`` and ``--set FIELD=VALUE`` into a Vehicle."""
    path = Path(spec)
    if spec.endswith(".toml") or path.exists():
        vehicle = Vehicle.from_toml(path)
    else:
        vehicle = Vehicle.preset(spec)
    if overrides:
        changes: dict[str, str] = {}
        fields = {f for f in Vehicle.field_names()}
        for item in overrides:
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise VehicleError(f"--set expects FIELD=VALUE, got {item!r}")
            if key not in fields:
                raise VehicleError(
                    f"--set: unknown vehicle field {key!r}; fields: {', '.join(sorted(fields))}",
                    key,
                )
            changes[key] = value.strip()
        data = {k: v for k, v in vehicle.to_dict().items()}
        for key, value in changes.items():
            try:
                data[key] = float(value)
            except ValueError:
                data[key] = value
        vehicle = Vehicle.from_mapping(data, origin="--set")
    return vehicle


class _Fail(click.ClickException):
    """A user error: message on stderr, exit status 2, no traceback."""

    exit_code = 2

    def show(self, file: object = None) -> None:
        click.echo(f"error: {self.format_message()}", err=True)


class _Group(click.Group):
    """The main group: quadlab's errors become a message and their exit status."""

    def invoke(self, ctx: click.Context) -> object:
        debug = bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except click.ClickException as exc:
            if debug and exc.__context__ is not None:  # the error a command turned into this
                traceback.print_exception(exc.__context__)
            raise
        except (click.exceptions.Exit, click.Abort):
            raise
        except QuadlabError as exc:
            if debug:
                traceback.print_exc()
            click.echo(f"error: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except MemoryError:
            if debug:
                traceback.print_exc()
            click.echo("error: out of memory (lower the run's size, or its limit: quadlab "
                       "--max-memory SIZE)", err=True)
            ctx.exit(EXIT_INFRASTRUCTURE)
        except Exception as exc:  # noqa: BLE001 - a bug: one line, not a traceback
            from .outputs import write_error

            err = write_error(exc, "quadlab") if isinstance(exc, OSError) else None
            if err is not None:  # a full disk, a read-only file system: the machine's
                if debug:
                    traceback.print_exc()
                click.echo(f"error: {err}", err=True)
                ctx.exit(EXIT_INFRASTRUCTURE)
            if debug:
                raise
            click.echo(f"internal error: {type(exc).__name__}: {exc} (a bug in quadlab; "
                       "'quadlab --debug ...' shows the traceback)", err=True)
            ctx.exit(EXIT_INTERNAL)
        return None


def _max_memory(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
    if value is not None:
        try:
            os.environ[ENV_MAX_MEMORY] = repr(parse_size(value))
        except QuadlabError as exc:
            raise click.BadParameter(str(exc)) from None


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quadlab")
@click.option("--debug", is_flag=True, help="Show the traceback of an error.")
@click.option("--max-memory", callback=_max_memory, expose_value=False, metavar="SIZE",
              help="Memory limit of one run (e.g. 16G) [default: 4G, or QUADLAB_MAX_MEMORY].")
def cli(debug: bool) -> None:
    """quadlab: model, analyse and simulate quadrotors (thesis: Benigno, UFERSA 2015).

    Exit status: 0 success, 2 invalid input, 3 a run that did not succeed, 4 an output,
    scheduler or link that failed (quadlab docs reliability).
    """
    from ._jitcache import announce_compilation

    announce_compilation()  # one line on stderr if the engine compiles (no valid cache)


@cli.command()
@click.argument("scenario", required=False, default=None)
@click.option(
    "--vehicle",
    "vehicle_spec",
    default="benigno2015",
    show_default=True,
    help="Preset name (" + ", ".join(Vehicle.presets()) + ") or a vehicle TOML file.",
)
@click.option(
    "--frame",
    type=click.Choice(FRAMES, case_sensitive=False),
    default="ENU",
    show_default=True,
    help="World frame: ENU (z up, body FLU) or NED (z down, body FRD).",
)
@click.option("--psi0", type=click.FloatRange(-1e4, 1e4), default=0.0, show_default=True,
              help="Hover heading, rad.")
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="FIELD=VALUE",
    help="Override a vehicle field, e.g. --set g=9.8 (repeatable; units allowed: l='31 cm').",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
@click.option("--velocity", default=None, metavar="VX,VY,VZ",
              help="Trim at this world velocity, m/s (climb, descent, forward flight) and "
              "linearise there instead of at hover.")
@click.option("--yaw-rate", type=float, default=0.0, show_default=True,
              help="Steady turn rate for the trim, rad/s.")
@click.option("--drag-linear", type=float, default=0.0, show_default=True,
              help="Linear drag coefficient for the trim, N s/m.")
@click.option("--drag-quadratic", type=float, default=0.0, show_default=True,
              help="Quadratic drag coefficient for the trim, N s^2/m^2.")
@click.option("--wind", default="0,0,0", show_default=True, metavar="WX,WY,WZ",
              help="Wind velocity for the trim, m/s (world).")
@click.option("--rotors", is_flag=True,
              help="Off hover: rotor speed commands as inputs (and the rotor speeds as states "
              "with a motor lag).")
@click.option("--loops", "loops", is_flag=True,
              help="Instead: the PID loops of SCENARIO (default thesis): margins, Ms, Mt, "
              "with the scenario's motor lag and delay; figures with --out.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="With --loops: write loops-frequency.png here.")
def analyze(
    scenario: str | None, vehicle_spec: str, frame: str, psi0: float,
    overrides: tuple[str, ...], as_json: bool, velocity: str | None, yaw_rate: float,
    drag_linear: float, drag_quadratic: float, wind: str, rotors: bool, loops: bool,
    out_dir: Path | None,
) -> None:
    """Linearise at hover (or at a trim point with --velocity) and print A, B, C, D,
    stability, ranks and G(s); or, with SCENARIO --loops, the PID loops' frequency
    responses.
    """
    if loops:
        _analyze_loops(scenario or "thesis", out_dir, as_json)
        return
    if scenario is not None:
        raise _Fail(f"SCENARIO ({scenario!r}) is analysed with --loops; without it, analyze "
                    "takes --vehicle (and --velocity for a trim point)")
    if out_dir is not None:
        raise _Fail("--out writes the loops' figures: use it with --loops")
    try:
        vehicle = load_vehicle(vehicle_spec, overrides)
    except (VehicleError, UnitError) as exc:
        raise _Fail(str(exc)) from None
    if not math.isfinite(psi0):
        raise _Fail(f"--psi0 must be a finite angle in rad, got {psi0}")
    if velocity is None:
        if rotors or yaw_rate or drag_linear or drag_quadratic or wind != "0,0,0":
            raise _Fail("--yaw-rate, --drag-*, --wind and --rotors describe a trim point: "
                        "give --velocity VX,VY,VZ (0,0,0 for hover)")
        lin = linearize(vehicle, frame=frame.upper(), psi0=psi0)
        if as_json:
            click.echo(json.dumps(lin.to_dict(), indent=2))
        else:
            from .report.tables import format_analysis

            click.echo(format_analysis(lin))
        return
    from .simulation import Disturbances
    from .trim import TrimError, trim

    def vec3(text: str, option: str) -> tuple[float, float, float]:
        try:
            parts = tuple(float(p) for p in text.split(","))
        except ValueError:
            parts = ()
        if len(parts) != 3 or not all(math.isfinite(p) for p in parts):
            raise _Fail(f"{option} expects three finite numbers X,Y,Z, got {text!r}")
        return parts

    v3 = vec3(velocity, "--velocity")
    try:
        env = Disturbances(wind_velocity=vec3(wind, "--wind"), drag_linear=drag_linear,
                           drag_quadratic=drag_quadratic)
        point = trim(vehicle, frame.upper(), v3, yaw=psi0, yaw_rate=yaw_rate,
                     environment=env)
    except (TrimError, ValueError) as exc:
        raise _Fail(str(exc)) from None
    lin = linearize(vehicle, frame.upper(), at=point, rotors=rotors)
    if as_json:
        click.echo(json.dumps({
            "condition": point.describe(), "x0": lin.x0.tolist(), "u0": lin.u0.tolist(),
            "A": lin.A.tolist(), "B": lin.B.tolist(), "C": lin.C.tolist(), "D": lin.D.tolist(),
            "states": list(lin.state_names), "inputs": list(lin.input_names),
            "eigenvalues": [[e.real, e.imag] for e in lin.eigenvalues()],
            "controllability_rank": lin.controllability_rank(),
            "observability_rank": lin.observability_rank(), "residual": point.residual,
        }, indent=2))
    else:
        from .report.tables import format_operating_point

        click.echo(format_operating_point(lin))


def _analyze_loops(source: str, out_dir: Path | None, as_json: bool) -> None:
    """``quadlab analyze SCENARIO --loops``."""
    from .config.scenarios import load_scenarios
    from .errors import ScenarioError
    from .report.figures import plot_loop_frequency
    from .report.tables import format_loop_frequency
    from .tuning.frequency import scenario_loops

    try:
        scenarios = load_scenarios(source)
        rows = scenario_loops(scenarios[0])
    except (ScenarioError, ValueError) as exc:
        raise _Fail(str(exc)) from None
    sc = scenarios[0]
    if as_json:
        click.echo(json.dumps([{k: v for k, v in r.items() if not k.startswith("_")}
                               for r in rows], indent=2))
    else:
        click.echo(format_loop_frequency(rows, f"quadlab analyze {source} --loops: experiment "
                                               f"'{sc.name}', vehicle '{sc.vehicle.name}', "
                                               f"frame {sc.frame}"))
    if out_dir is not None:
        with OutputDir(out_dir, "analyze --loops") as out:
            plot_loop_frequency(rows, out.path / "loops-frequency.png",
                                f"{source}: loop frequency responses")
        click.echo(f"wrote {out_dir / 'loops-frequency.png'}")


@cli.command()
@click.argument("scenario", required=False, default="thesis")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("quadlab-results"),
    show_default=True,
    help="Folder for metrics.json, one CSV per experiment and the PNG figures.",
)
@click.option(
    "--gains",
    "gains_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="A gains file ([controller.gains.LOOP] tables) applied to every experiment.",
)
@click.option(
    "--rotor-limits",
    is_flag=True,
    help="Send U through the mixer and clip the rotor speeds (actuators = 'rotors').",
)
@click.option(
    "--experiment",
    "only",
    multiple=True,
    help="Run only the named experiment(s) of the scenario (repeatable).",
)
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
@click.option("--report", "with_report", is_flag=True,
              help="Also write report.html: one self-contained HTML file (interactive plots, "
              "3-D flight) built from the folder's files; needs " + _LAB + ".")
@click.option("--vehicle", "vehicle_spec", default=None,
              help="Preset or vehicle file flown in every experiment instead of the "
              "scenario's (for example one written by 'quadlab identify motor --vehicle').")
@click.option("--controller-c", "controller_c", default=None,
              type=click.Path(file_okay=False, path_type=Path),
              help="Fly the controller exported by 'quadlab export c' into this folder "
              "(compiled with the system C compiler) instead of the scenario's.")
def simulate(
    scenario: str,
    out_dir: Path,
    gains_file: Path | None,
    rotor_limits: bool,
    only: tuple[str, ...],
    no_figures: bool,
    with_report: bool,
    vehicle_spec: str | None,
    controller_c: Path | None,
) -> None:
    """Simulate SCENARIO (a TOML file or a built-in name; default: thesis).

    The built-in 'thesis' scenario runs the thesis's four single steps (z 0 -> 1 m; roll,
    pitch, yaw 0 -> 0.1 rad) with Table 5.1 gains (z signs corrected) and a fifth flight to
    (1, 1, 1) m with the position loop. Exit status: 0 if every experiment completed,
    3 if one did not (crashed, lost control, out of bounds or diverged), 2 for invalid input,
    4 when --out cannot be written or another run is writing it (checked before the flights;
    the folder is replaced whole, with a manifest.json, or not at all).
    """
    from .config.gains import load_gains_file
    from .config.scenarios import load_scenarios
    from .errors import ScenarioError
    from .simulation.single import simulate as run_one

    overrides: dict[str, object] = {}
    try:
        if gains_file is not None:
            overrides = load_gains_file(gains_file)
        if rotor_limits:
            overrides = {**overrides, "actuators": {"model": "rotors"}}
        vehicle = load_vehicle(vehicle_spec) if vehicle_spec is not None else None
        scenarios = load_scenarios(scenario, overrides or None, vehicle=vehicle)
    except (VehicleError, UnitError) as exc:
        raise _Fail(f"--vehicle: {exc}") from None
    except ScenarioError as exc:
        raise _Fail(str(exc)) from None
    if only:
        names = [s.name for s in scenarios]
        missing = [n for n in only if n not in names]
        if missing:
            raise _Fail(
                f"no experiment named {', '.join(missing)}; experiments: {', '.join(names)}"
            )
        scenarios = [s for s in scenarios if s.name in only]
    exported = None
    if controller_c is not None:
        from .deploy.export_c import CController, ExportError

        try:
            exported = CController(controller_c)
        except ExportError as exc:
            raise _Fail(f"--controller-c: {exc}") from None
        from .deploy.export_c import controller_digest

        for sc in scenarios:
            if sc.frame != exported.frame or abs(sc.config.control_hz * exported.period - 1) \
                    > 1e-9:
                raise _Fail(f"--controller-c: {controller_c} was exported for frame "
                            f"{exported.frame} and a {exported.period:g} s period; experiment "
                            f"'{sc.name}' runs in {sc.frame} at {1 / sc.config.control_hz:g} s")
            if sc.controller_type == "pid" and exported.digest != controller_digest(sc):
                click.echo(f"warning: the C code in {controller_c} differs from experiment "
                           f"'{sc.name}''s own controller (other gains, loops or vehicle): "
                           "flying the exported one", err=True)
    from .report.tables import format_simulation
    from .simulation.trajectory import check_feasibility

    for sc in scenarios:  # a trajectory the vehicle cannot fly is reported before the flight
        if sc.trajectory is not None:
            report = check_feasibility(sc.trajectory, sc.vehicle, sc.frame,
                                       duration=sc.config.duration)
            if not report.ok:
                click.echo(f"warning: experiment '{sc.name}': {report}", err=True)
    from .report.html import building_report

    with OutputDir(out_dir, "simulate") as out, \
            building_report(out, "simulate", with_report):  # locked before the flights
        _simulate_into(out.path, scenarios, exported, controller_c, no_figures, run_one,
                       format_simulation, out_dir, gains_file)


def _simulate_into(folder: Path, scenarios: list, exported: object, controller_c: Path | None,
                   no_figures: bool, run_one: object, format_simulation: object,
                   out_dir: Path, gains_file: Path | None = None) -> None:
    """The flights of ``quadlab simulate``, their files written into ``folder``."""
    printed_notes: set[str] = set()
    all_metrics: dict[str, dict[str, object]] = {}
    run_info: dict[str, object] = {}
    failed = []
    drawn: list = []  # results whose figures are drawn after the runs
    for sc in scenarios:
        for note in sc.notes:
            if note not in printed_notes:
                click.echo(f"note: {note}")
                printed_notes.add(note)
        try:
            result = run_one(sc, exported)  # type: ignore[operator]
        except QuadlabError:
            raise
        except (ValueError, OverflowError, FloatingPointError) as exc:
            raise _Fail(f"experiment '{sc.name}': {exc}") from None
        if exported is not None:
            result.notes.append(f"controller: the C code in {controller_c} "
                                f"({exported.lib_path})")  # type: ignore[attr-defined]
        click.echo(format_simulation(result))  # type: ignore[operator]
        metrics = result.metrics()
        all_metrics[sc.name] = {k: m.to_dict() for k, m in metrics.items()}
        run_info[sc.name] = {
            "status": result.status.value,
            "message": result.message,
            "metric_notes": {k: m.reason for k, m in metrics.items() if m.reason},
            "frame": result.frame,
            "vehicle": result.vehicle.name,
            "actuators": result.config.actuators,
            "peak_commands": result.peak_commands(),
            "saturation_fraction": result.saturation_fraction(),
            "tracking": result.tracking(skip=min(5.0, 0.25 * float(result.t[-1]))),
            "notes": list(result.notes),
            "vehicle_fields": result.vehicle.to_dict(),  # what report.html draws
            "gains_file": str(gains_file) if gains_file is not None else None,
        }
        result.to_csv(folder / f"{sc.name}.csv")
        if not no_figures:
            drawn.append(result)
        if not result.ok:
            failed.append(sc.name)
    if drawn:
        from .report.figures import save_all_figures

        save_all_figures(drawn, folder)  # in parallel over the cores
    (folder / "metrics.json").write_text(json.dumps(all_metrics, indent=2), encoding="utf-8")
    (folder / "run.json").write_text(json.dumps(run_info, indent=2), encoding="utf-8")
    click.echo(f"wrote {out_dir}/: metrics.json, run.json, "
               f"{len(scenarios)} CSV file(s)" + ("" if no_figures else " and PNG figures"))
    if failed:
        raise RunError(f"experiment(s) did not complete: {', '.join(failed)} (their results "
                       "are written)")


#: Bounds of ``quadlab tune``'s search: generations, and generations x population.
MAX_TUNE_GENERATIONS = 10_000
MAX_TUNE_CANDIDATES = 1_000_000


@cli.command()
@click.argument("scenario", required=False, default="thesis")
@click.option(
    "--method",
    default="optimize",
    show_default=True,
    help="optimize, a Ziegler-Nichols rule (zn-classic, zn-thesis, zn-p, zn-pi, "
    "zn-some-overshoot, zn-no-overshoot, tyreus-luyben-pi, tyreus-luyben-pid), zn-relay or "
    "zn-sim (classic rule on a relay / simulated ultimate point).",
)
@click.option("--loops", default="z,roll,pitch,yaw", show_default=True,
              help="Comma-separated loops to tune.")
@click.option("--criterion", type=click.Choice(["itae", "iae", "ise", "settling"]),
              default="itae", show_default=True, help="What 'optimize' minimises.")
@click.option("--max-overshoot", type=float, default=10.0, show_default=True,
              help="Overshoot limit for 'optimize', percent.")
@click.option("--ignore-actuator-limits", is_flag=True,
              help="Let 'optimize' command more than the rotors can deliver.")
@click.option("--structure", default="b,c,n,integral", show_default=True,
              help="PID structure searched next to kp, ki, kd: any of b, c (set-point weights), "
              "n (derivative filter), integral (use integral action or not); 'none' keeps the "
              "scenario's.")
@click.option("--min-gain-margin", type=float, default=None,
              help="Lower limit of the gain margin, dB (sampled loop with motor lag and delay).")
@click.option("--min-phase-margin", type=float, default=None,
              help="Lower limit of the phase margin, degrees.")
@click.option("--min-delay-margin", type=float, default=None,
              help="Lower limit of the delay margin, s.")
@click.option("--max-sensitivity", type=float, default=2.0, show_default=True,
              help="Upper limit of the peak sensitivity Ms = max |1/(1+L)| ('inf': none).")
@click.option("--uncertainty", "uncertainty_spec", default="standard", show_default=True,
              help="The uncertainty set the search flies and the robustness table checks: "
              "'standard' (motor lag 10, 20, 40 ms; delay +1 period; mass and inertia +-20 %; "
              "overshoot <= 15 %), 'none', or e.g. 'lag=20,50;delay=2;mass=10;overshoot=20' "
              "(ms, periods, %, %; omitted keys keep the standard values).")
@click.option("--nominal", is_flag=True,
              help="Tune on the nominal model only (the previous release's default): margins "
              "on the scenario's own loop model, no delay-margin limit, no uncertainty set "
              "in the search (the robustness table is still printed).")
@click.option("--robust", "robust_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None,
              help="Monte Carlo study file: tune over its vehicles (a percentile of the "
              "criterion, the constraints on every member).")
@click.option("--robust-members", type=int, default=16, show_default=True,
              help="How many of the study's members to tune over (the first ones).")
@click.option("--robust-percentile", type=float, default=95.0, show_default=True,
              help="Percentile of the criterion over the members that is minimised.")
@click.option("--joint", is_flag=True, help="Tune all loops in one search (default: one by one).")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="Seed of the search.")
@click.option("--controller", "controller_kind", default=None,
              help="Tune another built-in controller on the scenario's experiments (lqr, lqg, "
              "fl, backstepping, smc, se3): its weights or gains; default: the scenario's.")
@click.option("--maxiter", type=int, default=None,
              help="Generations of differential evolution per search [default: 30; 12 for "
              "--controller].")
@click.option("--population", type=click.IntRange(5, 100_000), default=None,
              help="Candidates per generation (for the PID each generation is one batch "
              "simulation) [default: 32; 16 for --controller].")
@click.option("--rate-bandwidth", type=float, default=10.0, show_default=True,
              help="Pole of the inner rate loop for Ziegler-Nichols, rad/s.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("gains.toml"), show_default=True,
              help="Gains file to write (accepted by 'quadlab simulate --gains').")
@click.option("--figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="PNG comparing the step responses (default: next to --out); the Bode and "
              "Nyquist figures go beside it (-bode.png, -nyquist.png).")
@click.option("--report", "with_report", is_flag=True,
              help="Also write STEM-report.html beside --out (gains, metrics, interactive "
              "step responses; self-contained) and the STEM-tune.json it is built from; "
              "needs " + _LAB + ". PID cascade only.")
def tune(
    scenario: str,
    method: str,
    loops: str,
    criterion: str,
    max_overshoot: float,
    ignore_actuator_limits: bool,
    structure: str,
    min_gain_margin: float | None,
    min_phase_margin: float | None,
    min_delay_margin: float | None,
    max_sensitivity: float,
    uncertainty_spec: str,
    nominal: bool,
    robust_file: Path | None,
    robust_members: int,
    robust_percentile: float,
    joint: bool,
    seed: int,
    controller_kind: str | None,
    maxiter: int | None,
    population: int | None,
    rate_bandwidth: float,
    out_file: Path,
    figure: Path | None,
    with_report: bool,
) -> None:
    """Tune the PID loops of SCENARIO (default: thesis) and compare with the start gains.

    Prints the start and tuned gains with their step metrics and margins, writes a gains
    file, a figure of the step responses before and after, and Bode and Nyquist figures.
    Exit status 0 when every loop met the constraints, 3 when a loop did not (the closest
    gains found are written), 2 for invalid input.
    """
    from . import tuning
    from .config.gains import gains_toml
    from .config.scenarios import load_scenarios
    from .errors import ScenarioError, StudyError
    from .report.tuning import format_comparison, plot_comparison, plot_frequency
    from .tuning.robustness import robustness_report

    if method not in tuning.METHODS:
        raise _Fail(f"unknown --method {method!r}; methods: {', '.join(tuning.METHODS)}")
    loop_list = tuple(x.strip() for x in loops.split(",") if x.strip())
    bad = [x for x in loop_list if x not in tuning.TUNABLE_LOOPS]
    if bad or not loop_list:
        raise _Fail(f"--loops: unknown loop(s) {', '.join(bad) or '(none)'}; tunable loops: "
                    f"{', '.join(tuning.TUNABLE_LOOPS)}")
    parts = tuple(x.strip() for x in structure.split(",") if x.strip())
    parts = () if parts == ("none",) else parts
    bad = [x for x in parts if x not in tuning.STRUCTURE]
    if bad:
        raise _Fail(f"--structure: unknown part(s) {', '.join(bad)}; choose from "
                    f"{', '.join(tuning.STRUCTURE)}, or 'none'")
    if maxiter is not None and not 1 <= maxiter <= MAX_TUNE_GENERATIONS:
        raise _Fail(f"--maxiter must be within 1..{MAX_TUNE_GENERATIONS}, got {maxiter}")
    if population is not None and population < 5:
        raise _Fail(f"--population must be >= 5, got {population}")
    if (maxiter or 30) * (population or 32) > MAX_TUNE_CANDIDATES:
        raise _Fail(f"--maxiter {maxiter or 30} x --population {population or 32} = "
                    f"{(maxiter or 30) * (population or 32)} candidates per search, beyond "
                    f"{MAX_TUNE_CANDIDATES} (hours of work): lower either")
    if controller_kind is not None:
        from .tuning.controllers import TUNABLE_CONTROLLERS

        controller_kind = controller_kind.strip().lower()
        if controller_kind not in ("pid", *TUNABLE_CONTROLLERS):
            raise _Fail(f"--controller: unknown controller {controller_kind!r}; controllers: "
                        f"pid, {', '.join(TUNABLE_CONTROLLERS)}")
    if not (rate_bandwidth > 0 and math.isfinite(rate_bandwidth)):
        raise _Fail(f"--rate-bandwidth must be > 0 rad/s, got {rate_bandwidth}")
    if robust_members < 1:
        raise _Fail(f"--robust-members must be >= 1, got {robust_members}")
    if not 0 <= robust_percentile <= 100:
        raise _Fail(f"--robust-percentile must be within 0..100, got {robust_percentile}")
    if math.isnan(max_sensitivity) or max_sensitivity < 1:
        raise _Fail(f"--max-sensitivity must be >= 1 (or inf for none), got {max_sensitivity}")
    from .tuning.uncertainty import STANDARD, Uncertainty

    try:
        unc = (STANDARD if uncertainty_spec.strip().lower() == "standard"
               else Uncertainty.parse(uncertainty_spec))
    except ValueError as exc:
        raise _Fail(f"--uncertainty: {exc}") from None
    try:
        constraints = tuning.Constraints(
            max_overshoot=max_overshoot, actuator_limits=not ignore_actuator_limits,
            min_gain_margin_db=min_gain_margin, min_phase_margin_deg=min_phase_margin,
            min_delay_margin_s=min_delay_margin,
            max_sensitivity=None if math.isinf(max_sensitivity) else max_sensitivity,
            uncertainty=None if unc.empty else unc)
        if nominal:
            constraints = tuning.Constraints.nominal(**{
                f: getattr(constraints, f) for f in (
                    "max_overshoot", "actuator_limits", "min_gain_margin_db",
                    "min_phase_margin_deg", "min_delay_margin_s", "max_sensitivity")})
    except ValueError as exc:
        option = str(exc).split()[1].replace("_", "-").replace("-deg", "").replace("-db", "")
        option = option.replace("-s", "") if option.endswith("margin-s") else option
        raise _Fail(f"--{option}: {exc}") from None
    try:
        scenarios = load_scenarios(scenario)
    except ScenarioError as exc:
        raise _Fail(str(exc)) from None
    kind = controller_kind or scenarios[0].controller_type
    if with_report:
        from .report.html import require_plotly

        if kind != "pid":
            raise _Fail(f"--report: a tuning report covers the PID cascade, not '{kind}'")
        require_plotly()  # before the search, not after it
    if kind != "pid":
        if method != "optimize":
            raise _Fail(f"--method {method}: Ziegler-Nichols tunes PID loops; '{kind}' is tuned "
                        "by --method optimize")
        if robust_file is not None:
            raise _Fail("--robust tunes the PID cascade (compiled batches); it is not "
                        f"available for '{kind}'")
        _tune_controller(scenarios, kind, scenario, criterion, constraints, seed,
                         maxiter or 12, population or 16, out_file)
        return
    maxiter = maxiter or 30
    population = population or 32
    cases = None
    if robust_file is not None:
        if method != "optimize":
            raise _Fail("--robust needs --method optimize")
        try:
            cases = tuning.cases_from_study(robust_file)[:robust_members]
        except StudyError as exc:
            raise _Fail(str(exc)) from None
        if not cases:
            raise _Fail(f"--robust: {robust_file} has no valid member")
    bar = None
    if method == "optimize":
        bar = click.progressbar(length=maxiter * (1 if joint else len(loop_list)),
                                label=f"optimizing {criterion}", file=sys.stderr)
        bar.__enter__()
    shown: dict[str, int] = {}

    def progress(label: str, gen: int, total: int, best: dict[str, float],
                 feasible: bool) -> None:
        if bar is not None:
            values = ", ".join(f"{lp} {v:.4g}" for lp, v in best.items())
            state = "" if feasible else " (no feasible gains yet: closest)"
            bar.label = f"optimizing {label}: best {criterion} {values}{state}"
            now = min(gen, total)
            if now > shown.get(label, 0):
                bar.update(now - shown.get(label, 0))
            else:
                bar.render_progress()  # update(0) would not redraw the new label
            shown[label] = now

    try:
        result = tuning.tune(scenarios, method, loop_list, criterion=criterion,
                             max_overshoot=max_overshoot,
                             actuator_limits=not ignore_actuator_limits, seed=seed,
                             maxiter=maxiter, joint=joint, rate_bandwidth=rate_bandwidth,
                             constraints=constraints, structure=parts, cases=cases,
                             percentile=robust_percentile, population=population,
                             horizon=None if nominal else 5.0, progress=progress)
    except (ValueError, tuning.NoUltimatePoint) as exc:
        raise _Fail(str(exc)) from None
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    before = robustness_report(result.vehicle, result.frame, result.start, result.experiments)
    after = robustness_report(result.vehicle, result.frame, result.gains, result.experiments)
    for note in result.notes:
        click.echo(f"note: {note}")
    if method == "optimize":
        what = (f"{method} ({criterion}; {constraints.describe()}; structure "
                f"{','.join(parts) or 'fixed'}; seed {seed}"
                + (f"; robust over {len(cases)} members of {robust_file}, "
                   f"p{robust_percentile:g}" if cases else "") + ")")
    else:
        what = method
    click.echo(format_comparison(before, after, f"quadlab tune: {what}, vehicle "
                                 f"'{result.vehicle.name}', frame {result.frame}",
                                 criterion if method == "optimize" else "itae"))
    if method == "optimize":
        click.echo(f"{result.n_simulations} simulations in {result.seconds:.1f} s")
        for loop, outcome in result.outcomes.items():
            scope = (f"p{robust_percentile:g} over {len(cases)} members" if cases
                     else "nominal")
            click.echo(f"  {loop}: {criterion} {outcome.criterion:.4g} ({scope}), "
                       + ("every constraint met" if outcome.feasible else
                          "INFEASIBLE: violates " + ", ".join(outcome.violations)))
    from .tuning.uncertainty import format_table, robustness_table, table_ok, table_toml

    rob_rows = robustness_table(result.vehicle, result.frame, result.gains,
                                result.experiments, unc)
    robust_ok = table_ok(rob_rows)
    click.echo(format_table(rob_rows, unc, "robustness of the tuned gains"))
    header = (f"quadlab tune {scenario} --method {method} --loops {','.join(loop_list)}\n"
              f"vehicle {result.vehicle.name}, frame {result.frame} (the z gains' signs are "
              f"the frame's); use with: quadlab simulate {scenario} --gains {out_file.name}")
    if method == "optimize" and not result.feasible:
        header += ("\nINFEASIBLE: the closest gains found; loops violating a constraint: "
                   + ", ".join(lp for lp, o in result.outcomes.items() if not o.feasible))
    if not robust_ok:
        header += ("\nNOT ROBUST: beyond the uncertainty set's limits: "
                   + ", ".join(f"{r['case']} / {r['loop']}" for r in rob_rows if not r["ok"]))
    fig = figure or out_file.with_suffix(".png")
    bode, nyq = fig.with_name(fig.stem + "-bode.png"), fig.with_name(fig.stem + "-nyquist.png")
    rob_file = out_file.with_name(out_file.stem + "-robustness.toml")
    with atomic_path(out_file) as f_gains, atomic_path(fig) as f_fig, \
            atomic_path(bode) as f_bode, atomic_path(nyq) as f_nyq, \
            atomic_path(rob_file) as f_rob:
        f_gains.write_text(gains_toml(result.gains, loop_list, header), encoding="utf-8")
        f_rob.write_text(f"# the gains of {out_file.name} flown on the uncertainty set\n"
                         + table_toml(rob_rows, unc), encoding="utf-8")
        plot_comparison(before, after, f_fig, title=f"step responses: start vs {method}")
        plot_frequency(before, after, f_bode, f_nyq)
    click.echo(f"wrote {out_file}, {rob_file.name}, {fig}, {bode.name} and {nyq.name}")
    if with_report:
        from .report.html import tune_data_path, write_report, write_tune_data

        with atomic_path(tune_data_path(out_file)) as f_data:
            write_tune_data(f_data, before, after, f"quadlab tune: {what}, vehicle "
                            f"'{result.vehicle.name}', frame {result.frame}", [fig, bode, nyq])
        click.echo(f"wrote {tune_data_path(out_file)} and {write_report(out_file, 'tune')}")
    if method == "optimize" and not result.feasible:
        raise RunError("no gains met every constraint for loop(s) "
                       + ", ".join(lp for lp, o in result.outcomes.items() if not o.feasible)
                       + " (the closest found were written; relax a constraint)")
    if method == "optimize" and not robust_ok and not nominal:
        raise RunError("the tuned gains go beyond the uncertainty set's limits (the table "
                       f"above, {rob_file.name}); the gains were written")


@cli.group()
def export() -> None:
    """Export a controller for a real flight controller (thesis section 6.1)."""


@export.command("c")
@click.argument("scenario", required=False, default="thesis")
@click.option("--experiment", default=None,
              help="The experiment whose controller to export [default: the first].")
@click.option("--gains", "gains_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="A gains file (as 'quadlab tune' writes) applied first.")
@click.option("--float", "single", is_flag=True, help="Single precision (default: double).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Folder for quadlab_controller.h and quadlab_controller.c.")
def export_c_command(scenario: str, experiment: str | None, gains_file: Path | None,
                     single: bool, out_dir: Path) -> None:
    """Write the scenario's PID cascade (and the mixer) as C99: quadlab_controller.h/.c."""
    from .config.gains import load_gains_file
    from .config.scenarios import load_scenarios
    from .deploy.export_c import ExportError, export_c
    from .errors import ScenarioError

    try:
        overrides = load_gains_file(gains_file) if gains_file is not None else None
        scenarios = load_scenarios(scenario, overrides)
    except ScenarioError as exc:
        raise _Fail(str(exc)) from None
    if experiment is not None:
        named = [s for s in scenarios if s.name == experiment]
        if not named:
            raise _Fail(f"no experiment named {experiment}; experiments: "
                        f"{', '.join(s.name for s in scenarios)}")
        sc = named[0]
    else:
        sc = scenarios[0]
    with OutputDir(out_dir, "export c") as out:
        try:
            export_c(sc, out.path, precision="float" if single else "double")
        except ExportError as exc:
            raise _Fail(str(exc)) from None
    h, c = out_dir / "quadlab_controller.h", out_dir / "quadlab_controller.c"
    loops = ", ".join(sc.controller.loops)
    click.echo(f"exported the controller of experiment '{sc.name}' ({loops}; frame {sc.frame}; "
               f"h = {sc.controller.h:g} s; {'float' if single else 'double'}): wrote {h} "
               f"and {c}")


@cli.command()
@click.argument("scenario", required=False, default="thesis")
@click.option("--experiment", default=None, help="The experiment to fly [default: the first].")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on (loopback unless you need another).")
@click.option("--port", type=int, default=4560, show_default=True,
              help="TCP port the autopilot connects to (PX4's simulator port).")
@click.option("--connect-timeout", type=float, default=60.0, show_default=True,
              help="Seconds to wait for the autopilot to connect.")
@click.option("--reply-timeout", type=float, default=10.0, show_default=True,
              help="Seconds to wait for each HIL_ACTUATOR_CONTROLS.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="Seed of the sensor noise.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("sitl"), show_default=True, help="Folder for the flight's CSV.")
def sitl(scenario: str, experiment: str | None, host: str, port: int, connect_timeout: float,
         reply_timeout: float, seed: int, out_dir: Path) -> None:
    """Fly SCENARIO's plant with an autopilot over MAVLink (PX4's simulator interface).

    quadlab listens on HOST:PORT; the autopilot connects and answers every HIL_SENSOR with
    HIL_ACTUATOR_CONTROLS (lockstep). Exit status 0 when the flight completed, 3 when it did
    not, 2 for invalid input, 4 when the link failed: the port cannot be opened, or the
    autopilot never connected, stopped answering or sent invalid messages.
    """
    from .config.scenarios import load_scenarios
    from .errors import ScenarioError
    from .report.tables import format_simulation
    from .simulation.single import simulate as run_one

    try:
        from .deploy.sitl import BridgeTimeout, MavlinkBridge, SensorNoise
    except ImportError as exc:
        raise _Fail(f"quadlab sitl needs pymavlink: {install_hint('sitl')} ({exc})"
                    ) from None
    from .deploy.sitl import MAX_TIMEOUT

    for name, v in (("--connect-timeout", connect_timeout), ("--reply-timeout", reply_timeout)):
        if not (math.isfinite(v) and 0 < v <= MAX_TIMEOUT):
            raise _Fail(f"{name} must be a number of seconds in (0, {MAX_TIMEOUT:g}], got {v}")
    if not 0 <= port <= 65535:
        raise _Fail(f"--port must be within 0..65535, got {port}")
    try:
        scenarios = load_scenarios(scenario)
    except ScenarioError as exc:
        raise _Fail(str(exc)) from None
    named = [s for s in scenarios if experiment in (None, s.name)]
    if not named:
        raise _Fail(f"no experiment named {experiment}; experiments: "
                    f"{', '.join(s.name for s in scenarios)}")
    sc = named[0]
    try:
        bridge = MavlinkBridge(sc.vehicle, sc.frame, host=host, port=port,
                               connect_timeout=connect_timeout, reply_timeout=reply_timeout,
                               noise=SensorNoise(seed=seed),
                               log=lambda m: click.echo(m, err=True))
    except ArgumentError as exc:
        raise _Fail(f"experiment '{sc.name}': {exc}") from None
    with OutputDir(out_dir, "sitl") as out:  # checked and locked before the flight
        try:
            bridge.listen()
            result = run_one(sc, bridge)
        except OSError as exc:
            raise InfrastructureError(f"cannot listen on {host}:{port}: {exc}") from None
        except (BridgeTimeout, RuntimeError) as exc:
            cause = exc if isinstance(exc, BridgeTimeout) else exc.__cause__
            if not isinstance(cause, BridgeTimeout):
                raise
            raise InfrastructureError(str(cause)) from None
        finally:
            bridge.close()
        click.echo(format_simulation(result))
        if bridge.stale:
            click.echo(f"warning: the autopilot answered {bridge.stale} step(s) more than once;"
                       " the late answers were dropped", err=True)
        result.to_csv(out.path / f"{sc.name}.csv")
        click.echo(f"wrote {out_dir / (sc.name + '.csv')}")
        if not result.ok:
            raise RunError(f"the flight did not complete: {result.message}")


def _tune_controller(scenarios: list, kind: str, source: str, criterion: str,
                     constraints: object, seed: int, maxiter: int, population: int,
                     out_file: Path) -> None:
    """``quadlab tune`` for a controller other than the PID cascade."""
    from .tuning.controllers import controller_options_toml, tune_controller

    shown = [0]
    with click.progressbar(length=maxiter, label=f"optimizing {kind}",
                           file=sys.stderr) as bar:

        def progress(label: str, gen: int, total: int, best: dict[str, float],
                     feasible: bool) -> None:
            state = "" if feasible else " (no feasible parameters yet: closest)"
            bar.label = f"optimizing {label}: best {criterion} sum {best['score']:.4g}{state}"
            now = min(gen, total)
            if now > shown[0]:
                bar.update(now - shown[0])
            else:
                bar.render_progress()
            shown[0] = now

        try:
            res = tune_controller(scenarios, kind, criterion=criterion,
                                  constraints=constraints,  # type: ignore[arg-type]
                                  seed=seed, maxiter=maxiter, population=population,
                                  progress=progress)
        except ValueError as exc:
            raise _Fail(str(exc)) from None
    for note in res.notes:
        click.echo(f"note: {note}")
    click.echo(f"quadlab tune --controller {kind}: {criterion} of the responses normalised by "
               f"their steps, summed over {', '.join(sc.name for sc in res.experiments)}")
    width = max(len(k) for k in res.knobs)
    for name, value in res.knobs.items():
        click.echo(f"  {name:<{width}}  {value:.4g}")
    click.echo(f"  {criterion} sum: start {res.score[0]:.4g}, tuned {res.score[1]:.4g} "
               + ("(every constraint met)" if res.feasible else
                  "INFEASIBLE: violates " + ", ".join(res.violations)))
    click.echo(f"{res.n_simulations} simulations in {res.seconds:.1f} s")
    header = (f"quadlab tune {source} --controller {kind}\nuse with: quadlab simulate "
              f"{source} --gains {out_file.name}")
    if not res.feasible:
        header += "\nINFEASIBLE: the closest parameters found"
    with atomic_path(out_file) as tmp:
        tmp.write_text(controller_options_toml(res, header), encoding="utf-8")
    click.echo(f"wrote {out_file}")
    if not res.feasible:
        raise RunError(f"no parameters of '{kind}' met every constraint (the closest found "
                       "were written; relax a constraint)")


def _study_command(kind: str, study_file: Path, out_dir: Path, samples: int | None,
                   seed: int | None, scheduler: str | None, no_figures: bool,
                   resume: bool = False, with_report: bool = False) -> None:
    """Shared body of ``quadlab montecarlo`` and ``quadlab sweep``."""
    import dataclasses

    from .studies.run import check_scheduler, run_study
    from .studies.schema import check_study_size, load_study

    study = load_study(study_file)
    if samples is not None:
        if samples < 1:
            raise _Fail(f"--samples must be >= 1, got {samples}")
        study = dataclasses.replace(study, samples=samples)
    if seed is not None:
        if seed < 0:
            raise _Fail(f"--seed must be >= 0, got {seed}")
        study = dataclasses.replace(study, seed=seed)
    if kind == "sweep" and not study.sweep:
        raise _Fail(f"{study_file}: a sweep needs a [sweep] table (parameter = [values] or "
                    "{ start, stop, num })")
    if kind == "montecarlo" and not study.parameters:
        raise _Fail(f"{study_file}: a Monte Carlo study needs a [parameters] table "
                    "(parameter = { dist = ..., ... })")
    check_scheduler(scheduler)
    check_study_size(study, kind)  # before the output folder, before any member is drawn
    import shutil

    partial = out_dir.resolve().parent / f".{out_dir.resolve().name}.partial"
    if resume and not partial.exists():
        click.echo(f"note: --resume: no interrupted run of this study into {out_dir}; "
                   "starting from the first member")
    try:
        from .report.html import building_report

        with OutputDir(out_dir, kind) as out, building_report(out, kind, with_report):
            _study_into(out.path, out_dir, kind, study, scheduler, no_figures, run_study,
                        partial, resume, with_report)
    except RunError:
        shutil.rmtree(partial, ignore_errors=True)  # committed: nothing left to resume
        raise
    except BaseException:
        if any(partial.glob("chunk-*.npz")):
            click.echo(f"note: the finished chunks are kept in {partial}; the same command "
                       "with --resume continues from them", err=True)
        raise
    shutil.rmtree(partial, ignore_errors=True)


def _study_into(folder: Path, out_dir: Path, kind: str, study: Study, scheduler: str | None,
                no_figures: bool, run_study: Callable[..., StudyResult],
                partial: Path | None = None,
                resume: bool = False, with_report: bool = False) -> None:
    """Run a study and write its files into ``folder``."""
    total = study.samples if kind == "montecarlo" else int(
        math.prod(len(v) for v in study.sweep.values()))
    with click.progressbar(length=total, label=f"{kind} ({total} members)",
                           file=sys.stderr) as bar:
        last = [0]

        def progress(done: int, n: int) -> None:
            bar.update(done - last[0])
            last[0] = done

        result = run_study(study, kind, scheduler=scheduler,
                           progress=progress, checkpoint=partial, resume=resume)
    study = result.study
    summary = result.summary()
    click.echo(f"{kind} '{study.name}': {summary['members']} members in "
               f"{result.seconds:.1f} s ({result.executor}); base experiment "
               f"'{study.base.name}' of {study.base.source}")
    counts = ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items())
    click.echo(f"  completed {summary['completed']} of {summary['members']} "
               f"({100 * summary['success_rate']:.1f} %): {counts}")
    horizon = f"> {summary['horizon']:g} s"
    for loop, d in summary["loops"].items():
        for m, q in d.items():
            vals = "  ".join(f"{k} {_stat_text(q, k, horizon)}"
                             for k in ("p5", "median", "p95", "max"))
            if "not_settled" in q:
                extra = (f"; {q['not_settled']} of {q['members']} not settled (counted as "
                         f"{horizon})" if q["not_settled"] else "")
            else:
                extra = (f"; over the {q['defined']} members with a final value "
                         f"({q['undefined']} did not settle: undefined)" if q["undefined"]
                         else "")
            click.echo(f"  {loop:<5} {m:<19} {vals}{extra}")
    if summary["worst"]:
        click.echo(f"  worst members by {summary['worst_by']}:")
        for case in summary["worst"]:
            params = ", ".join(f"{k} = {v:.5g}" for k, v in case["parameters"].items())
            click.echo(f"    #{case['member']}: itae {case['itae']:.4g}; {params}")
    if summary["failures"]:
        click.echo("  failed members (re-run one with its parameters):")
        for case in summary["failures"]:
            params = ", ".join(f"{k} = {v:.5g}" for k, v in case["parameters"].items())
            click.echo(f"    #{case['member']} {case['status']}: {case['message']}; {params}")
    written = result.write_table(folder)
    (folder / "summary.json").write_text(json.dumps(summary, indent=2, default=float),
                                         encoding="utf-8")
    completed = summary["completed"]
    envelope = None
    if (with_report or not no_figures) and completed:
        from .report.html import write_envelope

        try:
            envelope = result.envelope(k=100)
            written.append(write_envelope(folder / "envelope.csv", *envelope))  # for reports
        except ValueError as exc:
            click.echo(f"note: no envelope figure: {exc}")
    if not no_figures and completed:
        from .report.figures import plot_envelope, plot_heatmap, plot_histograms

        written.append(plot_histograms(result, folder / "histograms.png"))
        if envelope is not None:
            t, ys, ref, loop = envelope
            written.append(plot_envelope(t, ys, ref, folder / "envelope.png", loop,
                                         f"{study.name}: {ys.shape[0]} responses"))
        if kind == "sweep" and len(result.names) == 2 and result.stepped_loops:
            loop = result.stepped_loops[0]
            written.append(plot_heatmap(result, loop, "itae", folder / "heatmap-itae.png"))
            written.append(plot_heatmap(result, loop, "overshoot_pct",
                                        folder / "heatmap-overshoot.png"))
    click.echo(f"wrote {out_dir}/: summary.json, " + ", ".join(p.name for p in written))
    if not completed:
        invalid = summary["status_counts"].get("invalid", 0)
        why = ("every member is invalid (its parameters make no valid vehicle or "
               "disturbance; see the failed members above)" if invalid == summary["members"]
               else "no member completed")
        raise RunError(f"{kind} '{study.name}': {why}; summary.json and members.csv are "
                       "written, no figures")


def _stat_text(q: dict, key: str, horizon: str) -> str:
    """One percentile of a study summary: its value, beyond the horizon, or '-' (none)."""
    if key in q.get("beyond_horizon", ()):
        return horizon
    return "-" if q[key] is None else f"{q[key]:.4g}"


_scheduler_option = click.option(
    "--scheduler",
    default=None,
    help="Run on Dask: 'local' starts a LocalCluster here, or tcp://HOST:PORT of a running "
    "scheduler (needs " + install_hint("distributed") + "). Default: in-process, all "
    "cores.",
)


@cli.command()
@click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("quadlab-montecarlo"), show_default=True, help="Output folder.")
@click.option("--samples", type=int, default=None, help="Override [study] samples.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=None,
              help="Override [study] seed.")
@_scheduler_option
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run of the same study "
              "into the same --out from the chunks it finished.")
@click.option("--report", "with_report", is_flag=True,
              help="Also write report.html (histograms, envelope, tables; self-contained, "
              "from the folder's files) and envelope.csv; needs " + _LAB + ".")
def montecarlo(study: Path, out_dir: Path, samples: int | None, seed: int | None,
               scheduler: str | None, no_figures: bool, resume: bool, with_report: bool
               ) -> None:
    """Monte Carlo robustness study of STUDY (a TOML file with [parameters] distributions).

    Prints the success rate, percentiles of overshoot, settling time and ITAE, and the worst
    members with their parameters; writes members.csv (and .parquet with pyarrow),
    summary.json, histograms and an envelope of the responses. Same seed, same numbers;
    member k depends only on the seed and k, so more --samples extend a study. Exit status
    3 when no member completed (the summary is still written).
    """
    _study_command("montecarlo", study, out_dir, samples, seed, scheduler, no_figures, resume,
                   with_report)


@cli.command()
@click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("quadlab-sweep"), show_default=True, help="Output folder.")
@_scheduler_option
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run of the same study "
              "into the same --out from the chunks it finished.")
@click.option("--report", "with_report", is_flag=True,
              help="Also write report.html (heat maps, histograms, envelope, tables; "
              "self-contained) and envelope.csv; needs " + _LAB + ".")
def sweep(study: Path, out_dir: Path, scheduler: str | None, no_figures: bool,
          resume: bool, with_report: bool) -> None:
    """Parameter sweep of STUDY (a TOML file with a [sweep] grid).

    Like montecarlo, plus heat maps of ITAE and overshoot for a two-parameter sweep.
    """
    _study_command("sweep", study, out_dir, None, None, scheduler, no_figures, resume,
                   with_report)


@cli.command("report")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
def report_command(path: Path) -> None:
    """Write PATH/report.html from an existing output folder of simulate, compare,
    montecarlo or sweep (the same file their --report writes), or, for PATH a gains file
    of 'quadlab tune --report', STEM-report.html beside it; print its path.

    One self-contained HTML file (plotly.js inlined; opens offline), read from the
    folder's files. Exit status 2 without plotly (the message says how to install it) or
    when the folder lacks a file the report needs (the message names it).
    """
    from .report.html import write_report

    click.echo(f"wrote {write_report(path)}")


def _compare_default_help() -> str:
    """The help of ``compare --controllers``: its default, every registered controller."""
    from .controllers import REGISTRY

    names = [n if i.requires is None else f"{n} (when {i.requires} is installed)"
             for n, i in REGISTRY.items()]
    return ("Comma-separated controllers to compare [default: every built-in one: "
            f"{', '.join(names)}]; pid-nn flies its shipped weights.")


@cli.command()
@click.argument("scenarios", nargs=-1)
@click.option("--controllers", default=None, help=_compare_default_help())
@click.option("--vehicle", "vehicle_spec", default="benigno2015", show_default=True,
              help="Vehicle of the built-in cases (preset or TOML file).")
@click.option("--frame", type=click.Choice(FRAMES, case_sensitive=False), default="ENU",
              show_default=True, help="World frame of the built-in cases.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("quadlab-compare"), show_default=True, help="Output folder.")
@click.option("--only-scenarios", is_flag=True,
              help="Run only the given SCENARIOS, not the built-in cases too.")
@click.option("--no-figures", is_flag=True, help="Skip the PNG figures.")
@click.option("--retune", is_flag=True,
              help="Also fly 'pid-retuned': the PID with z, roll, pitch and yaw tuned on each "
              "case (the default 'quadlab tune' on the case's vehicle and disturbances).")
@click.option("--report", "with_report", is_flag=True,
              help="Also write report.html: the table and the case figures (embedded) in one "
              "self-contained HTML file; needs " + _LAB + ".")
def compare(scenarios: tuple[str, ...], controllers: str | None, vehicle_spec: str, frame: str,
            out_dir: Path, only_scenarios: bool, no_figures: bool, retune: bool,
            with_report: bool) -> None:
    """Run several controllers on the same cases and metrics (in the spirit of Table 6.1).

    The built-in cases: the thesis z and yaw steps, the position flight, a circle, a gust
    and a +20 % mass mismatch; each experiment of the SCENARIOS given is added to them
    (--only-scenarios: just those), flown with their own loops and references. Writes
    comparison.csv, comparison.json and one figure per case; exit status 3 when a run did
    not complete (the comparison is still written).
    """
    from .config.scenarios import load_scenarios
    from .errors import ScenarioError
    from .report.tables import format_compare_table
    from .studies.compare import (
        CONTROLLERS,
        RETUNED,
        cases_from_scenarios,
        default_cases,
        run_comparison,
    )

    if controllers is None:
        from .controllers import REGISTRY

        names = tuple(name for name, info in REGISTRY.items() if info.available())
        for name, info in REGISTRY.items():
            if not info.available():  # said, not silently dropped
                click.echo(f"note: {name} is left out: it needs the Python package "
                           f"{info.requires} (pip install {info.requires})", err=True)
    else:
        names = tuple(c.strip() for c in controllers.split(",") if c.strip())
    if not names:
        raise _Fail("--controllers needs at least one controller")
    if only_scenarios and not scenarios:
        raise _Fail("--only-scenarios needs at least one SCENARIO")
    try:
        cases = [] if only_scenarios else default_cases(load_vehicle(vehicle_spec),
                                                        frame.upper())
        if scenarios:
            loaded = []
            for sc in scenarios:
                loaded += load_scenarios(sc)
            cases += cases_from_scenarios(loaded)
    except (ScenarioError, VehicleError, UnitError) as exc:
        raise _Fail(str(exc)) from None
    unknown = [c for c in names if c not in CONTROLLERS and c != RETUNED]
    if unknown:
        raise _Fail(f"unknown controller(s) {', '.join(unknown)}; available: "
                    f"{', '.join(CONTROLLERS)}")
    if retune and RETUNED not in names:
        at = names.index("pid") + 1 if "pid" in names else len(names)
        names = names[:at] + (RETUNED,) + names[at:]
    from .report.figures import plot_compare_case
    from .report.html import building_report

    with OutputDir(out_dir, "compare") as out, \
            building_report(out, "compare", with_report):  # locked before the runs
        try:
            if RETUNED in names:
                click.echo(f"{RETUNED}: tuning z, roll, pitch and yaw on each case (the "
                           "default quadlab tune)", err=True)
            rows, results = run_comparison(cases, names)
        except QuadlabError:
            raise
        except ValueError as exc:
            raise _Fail(str(exc)) from None
        click.echo(format_compare_table(rows))
        _write_comparison(out.path, out_dir, rows, results, cases, names, no_figures,
                          plot_compare_case)


def _write_comparison(folder: Path, out_dir: Path, rows: list, results: dict, cases: list,
                      names: tuple[str, ...], no_figures: bool, plot_case: object) -> None:
    """comparison.csv, comparison.json and the figures; a RunError when a run failed."""
    first = ("case", "controller", "status", "message")
    keys = sorted({k for r in rows for k in r},
                  key=lambda k: (first.index(k) if k in first else len(first), k))
    import csv

    with (folder / "comparison.csv").open("w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")  # quotes the messages (they have commas)
        writer.writerow(keys)
        for r in rows:
            writer.writerow(["" if r.get(k) is None else str(r.get(k)) for k in keys])

    def clean(v: object) -> object:
        return None if isinstance(v, float) and not math.isfinite(v) else v

    (folder / "comparison.json").write_text(
        json.dumps([{k: clean(v) for k, v in r.items()} for r in rows], indent=2),
        encoding="utf-8")
    if not no_figures:
        for case in cases:
            plot_case(case, results, names, folder / f"compare-{case.name}.png")  # type: ignore[operator]
    click.echo(f"wrote {out_dir}/: comparison.csv, comparison.json"
               + ("" if no_figures else f" and {len(cases)} figures"))
    failed = [f"{r['case']}/{r['controller']} {r['status']}" for r in rows
              if r["status"] != "completed"]
    if failed:
        raise RunError(f"{len(failed)} of {len(rows)} runs did not complete: "
                       + ", ".join(failed[:10]) + (" ..." if len(failed) > 10 else "")
                       + " (the comparison is written)")


@cli.command()
@click.argument("scenario", required=False, default="thesis")
@click.option("--experiment", default=None,
              help="The experiment of SCENARIO to fly [default: its first, z-step].")
@click.option("--port", default="8050", show_default=True, metavar="PORT",  # serve checks it
              help="Port of the local web server (1-65535).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on (127.0.0.1: this machine only).")
@click.option("--no-browser", is_flag=True, help="Print the URL without opening a browser.")
def lab(scenario: str, experiment: str | None, port: str, host: str, no_browser: bool) -> None:
    """An interactive PID lab in the browser: gains, response, metrics, Bode, tuning.

    Needs Dash and Plotly (the 'lab' extra; without them the message says how to install
    them).
    """
    from .lab import serve

    serve(scenario, experiment, host=host, port=port, open_browser=not no_browser,
          echo=click.echo)


@cli.group()
def identify() -> None:
    """Identify model parameters from measured data (thesis section 6.1)."""


@identify.command("motor")
@click.argument("data", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("motor.toml"), show_default=True,
              help="TOML file of the identified Vehicle fields (b, d, motor_tau, w_min, w_max); "
              "the full statistics go to the same name with .json, the figure with .png.")
@click.option("--vehicle", "base_vehicle", default=None,
              help="Preset or vehicle file: write a complete vehicle (its fields with the "
              "identified ones replaced) instead of the identified fields only.")
@click.option("--command", "command_kind", type=click.Choice(["speed", "pwm", "throttle"]),
              default=None, help="What the command column holds [default: speed; pwm for an "
              "RCbenchmark/Tyto export].")
@click.option("--time-column", default=None, help="Column of the time [t].")
@click.option("--command-column", default=None, help="Column of the command [w_cmd].")
@click.option("--speed-column", default=None, help="Column of the measured rotor speed [w].")
@click.option("--thrust-column", default=None, help="Column of the thrust [thrust].")
@click.option("--torque-column", default=None, help="Column of the torque [torque].")
@click.option("--time-unit", default=None, help="s or ms [s, or the header's].")
@click.option("--speed-unit", default=None, help="rad/s, rpm, Hz [rad/s, or the header's].")
@click.option("--command-unit", default=None,
              help="Unit of a speed command: rad/s, rpm [rad/s, or the header's].")
@click.option("--thrust-unit", default=None, help="N, kgf, gf, lbf [N, or the header's].")
@click.option("--torque-unit", default=None, help="N m, N mm, kgf cm, gf cm [N m, or the "
              "header's].")
@click.option("--motor-poles", type=click.IntRange(min=2), default=None,
              help="Magnet poles, to turn an electrical speed (eRPM) into the rotor speed.")
@click.option("--pwm-range", default="1000,2000", show_default=True,
              help="The ESC's pulse range, µs (its ends give w_min and w_max when the log "
              "holds them).")
@click.option("--dead-time", is_flag=True, help="Also fit a dead time before the lag.")
def identify_motor_command(
    data: Path, out_file: Path, base_vehicle: str | None, command_kind: str | None,
    time_column: str | None, command_column: str | None, speed_column: str | None,
    thrust_column: str | None, torque_column: str | None, time_unit: str | None,
    speed_unit: str | None, command_unit: str | None, thrust_unit: str | None,
    torque_unit: str | None, motor_poles: int | None, pwm_range: str, dead_time: bool,
) -> None:
    """Fit b, d, motor_tau (and w_min, w_max where the data reaches them) to a thrust-stand
    log DATA (CSV), with standard errors and 95 % intervals.

    Default columns: t [s], w_cmd [rad/s], w [rad/s], thrust [N], torque [N m]; headers of
    the form 'Name (unit)' give their unit (the RCbenchmark/Tyto export is recognised).
    Exit status 0, or 2 for a log that cannot be read or identified.
    """
    from .identify import IdentificationError, identify_motor, plot_motor_fit, read_motor_log

    columns = {k: v for k, v in (("t", time_column), ("command", command_column),
                                 ("w", speed_column), ("thrust", thrust_column),
                                 ("torque", torque_column)) if v}
    units = {k: v for k, v in (("t", time_unit), ("w", speed_unit), ("command", command_unit),
                               ("thrust", thrust_unit), ("torque", torque_unit)) if v}
    try:
        lo, hi = (float(x) for x in pwm_range.split(","))
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise ValueError
    except ValueError:
        raise _Fail(f"--pwm-range expects LOW,HIGH in µs with LOW < HIGH, got {pwm_range!r}"
                    ) from None
    try:
        log = read_motor_log(data, columns=columns, units=units, command=command_kind,
                             motor_poles=motor_poles, pwm_range=(lo, hi))
        fit = identify_motor(log, dead_time=dead_time)
    except IdentificationError as exc:
        raise _Fail(str(exc)) from None
    fields = fit.vehicle_fields()
    vehicle = None
    if base_vehicle is not None:
        try:
            base = load_vehicle(base_vehicle)
            vehicle = base.replace(name=out_file.stem, source=(
                f"{base.source}; {', '.join(fields)} identified from {data.name} (quadlab "
                "identify motor)").lstrip("; "), **fields)
        except (VehicleError, UnitError) as exc:
            raise _Fail(f"--vehicle {base_vehicle}: the identified fields do not make a valid "
                        f"vehicle: {exc}") from None
    for note in fit.notes:
        click.echo(f"note: {note}")
    for warning in fit.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(f"quadlab identify motor {data} ({log.t.size} samples, command {log.kind})")
    units_of = {"b": "N s^2", "d": "N m s^2", "motor_tau": "s", "dead_time": "s"}
    for name in ("b", "d", "motor_tau", "dead_time"):
        est = getattr(fit, name)
        if est is not None:
            click.echo(f"  {name:<10} {est.value:.6g} {units_of[name]}  (SE {est.stderr:.3g}, "
                       f"95 % [{est.ci95[0]:.6g}, {est.ci95[1]:.6g}])")
    for name in ("w_min", "w_max"):
        v = getattr(fit, name)
        click.echo(f"  {name:<10} " + (f"{v:.6g} rad/s" if v is not None else "not reached"))
    for name, st in fit.stats.items():
        click.echo(f"  {name} residuals: rms {st['rms']:.4g}, R^2 {st['r2']:.5f}, "
                   f"lag-1 autocorrelation {st['lag1_autocorrelation']:.2f}")
    from .config.gains import toml_number

    lines = [f"# quadlab identify motor {data}", "# identified fields (SI); uncertainties in "
             f"{out_file.with_suffix('.json').name}"]
    if vehicle is not None:
        lines.append(f"# a complete vehicle: {base_vehicle} with the identified fields")
        for key, value in vehicle.to_dict().items():
            lines.append(f"{key} = {json.dumps(value)}" if isinstance(value, str)
                         else f"{key} = {toml_number(value)}")
    else:
        for key, value in fields.items():
            est = getattr(fit, key, None)
            extra = (f"  # SE {est.stderr:.3g}, 95 % [{est.ci95[0]:.6g}, {est.ci95[1]:.6g}]"
                     if est is not None and hasattr(est, "stderr") else "")
            lines.append(f"{key} = {toml_number(value)}{extra}")
    fig = out_file.with_suffix(".png")
    with atomic_path(out_file) as f_toml, atomic_path(out_file.with_suffix(".json")) as f_json, \
            atomic_path(fig) as f_png:
        f_toml.write_text("\n".join(lines) + "\n", encoding="utf-8")
        f_json.write_text(json.dumps(fit.to_dict(), indent=2), encoding="utf-8")
        plot_motor_fit(log, fit, f_png)
    click.echo(f"wrote {out_file}, {out_file.with_suffix('.json').name} and {fig.name}")


@cli.command("docs")
@click.argument("topic", required=False, default=None)
def docs_command(topic: str | None) -> None:
    """Read quadlab's manual: without TOPIC, list its pages; with one, print it.

    The pages are the manual of quadlab's source, installed with it (e.g. quadlab docs
    reliability: the exit statuses and limits).
    """
    from . import _manual

    if topic is None:
        found = _manual.pages()
        if not found:
            raise _Fail("this installation of quadlab has no manual pages")
        click.echo(f"quadlab's manual ({_manual.folder()}); read a page with quadlab docs TOPIC:")
        for name, path in found.items():
            click.echo(f"  {name:<16} {_manual.title(path)}")
        return
    try:
        click.echo(_manual.page(topic), nl=False)
    except QuadlabError as exc:
        raise click.BadParameter(str(exc), param_hint="TOPIC") from None


@cli.group()
def train() -> None:
    """Train the learning controllers (quadlab docs pid-nn)."""


@train.command("pid-nn")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("pid_nn.npz"), show_default=True,
              help="Weights file (.npz, with the settings and seed inside).")
@click.option("--budget-s", type=click.FloatRange(min=0, min_open=True), default=360.0,
              show_default=True, help="Wall-clock budget, s.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seeds flights and search (>= 0).")
@click.option("--generations", type=click.IntRange(min=1), default=120, show_default=True,
              help="Most generations.")
@click.option("--population", type=click.IntRange(min=2), default=32, show_default=True,
              help="Candidates per generation (even).")
@click.option("--flights", type=click.IntRange(min=1), default=32, show_default=True,
              help="Randomised training flights.")
@click.option("--hidden", type=click.IntRange(1, 32), default=8, show_default=True,
              help="Hidden units per network.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=8.0,
              show_default=True, help="Length of each flight, s.")
def train_pidnn_command(out_file: Path, budget_s: float, seed: int, generations: int,
                        population: int, flights: int, hidden: int, duration: float) -> None:
    """Train pid-nn's networks (evolution strategy over compiled batches of randomised
    flights) and write their weights.

    The budget stops it after as many generations as fit on this machine; --generations 92
    --budget-s 3000 reproduces the shipped weights (quadlab docs pid-nn). --out is checked
    before the training. Ctrl+C (or SIGTERM) stops it and writes nothing: an interrupted
    training's weights are lost (exit status 130).
    """
    from .controllers.pidnn import save_weights
    from .learn.pidnn import TrainSettings, check_training_memory, train_pidnn

    if out_file.suffix != ".npz":
        raise _Fail(f"--out must name a .npz file, got {out_file}")
    try:
        settings = TrainSettings(seed=seed, generations=generations, population=population,
                                 flights=flights, hidden=hidden, duration=duration,
                                 budget_s=budget_s)
    except ValueError as exc:  # name the option: "budget_s must ..." -> "--budget-s: ..."
        field = str(exc).split(" ", 1)[0]
        raise _Fail(f"--{field.replace('_', '-')}: {exc}") from None
    check_training_memory(settings, "--duration (with --population and --flights)")
    _check_out_file(out_file, "--out")  # before minutes of training, not after
    click.echo(f"pid-nn: {settings.population} candidates x {settings.flights} flights per "
               f"generation, at most {settings.generations} generations or {budget_s:g} s")
    result = train_pidnn(settings, progress=lambda e: click.echo(
        f"  generation {int(e['generation']):3d}  J(mean) {e['objective']:.4f}  best "
        f"{e['best']:.4f}  ({e['elapsed_s']:.0f} s)"))
    click.echo(f"objective {result.objective:.4f} (the PID: {result.baseline_objective:.4f}); "
               f"RMS position error {result.rms_ratio:.3f} x the PID's on the training "
               f"flights; {len(result.history)} generations in {result.elapsed_s:.0f} s "
               f"(stopped by {result.stopped})")
    with atomic_path(out_file) as tmp:
        save_weights(tmp, result.params, result.provenance())
    click.echo(f"wrote {out_file}")


def _check_out_file(path: Path, option: str) -> None:
    """An OutputError (exit status 4) naming ``option`` unless ``path`` can be written: its
    folder exists or can be made, takes a new file, and ``path`` is not a folder.
    """
    import tempfile

    from .errors import OutputError

    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.stem}.probe-"):
            pass
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"{option} {path}: cannot make its folder {path.parent} (a part of "
                          "that path is a file)") from None
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot write into {path.parent} "
                          f"({exc.strerror or exc})") from None


class _PipeSafe:
    """A text stream whose reader may go away (``quadlab simulate | head``): once the pipe
    is closed, further output is dropped, so that the run finishes and writes its results
    instead of failing on a message line.
    """

    def __init__(self, stream: object) -> None:
        self._stream = stream
        self._closed = False

    def write(self, text: str) -> int:
        if not self._closed:
            try:
                return self._stream.write(text)  # type: ignore[attr-defined]
            except BrokenPipeError:
                self._closed = True
        return len(text)

    def flush(self) -> None:
        if not self._closed:
            try:
                self._stream.flush()  # type: ignore[attr-defined]
            except BrokenPipeError:
                self._closed = True

    def __getattr__(self, name: str) -> object:
        return getattr(self._stream, name)


def _terminated(signum: int, frame: object) -> None:
    """SIGINT and SIGTERM (``kill``, ``timeout``) end a run alike: nothing half-written."""
    from .outputs import request_stop, signals_held

    if signals_held():  # an output folder is committing or committed: let the run end
        return
    request_stop()  # holds even where the KeyboardInterrupt below gets swallowed
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return its exit status (130 after Ctrl-C, 143 after SIGTERM: the run
    stops as if interrupted, leaving no half-written output).
    """
    import signal

    got: dict[str, int] = {}

    def on_term(signum: int, frame: object) -> None:
        got["signal"] = signum
        _terminated(signum, frame)

    previous = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            previous[sig] = signal.signal(sig, on_term)
        except ValueError:  # not the main thread (an embedding application): leave it
            pass
    from .outputs import request_stop

    request_stop(False)
    stdout = sys.stdout
    sys.stdout = _PipeSafe(stdout)
    try:
        cli.main(args=argv, prog_name="quadlab", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        if code == 1 and "signal" in got:  # interrupted: 128 + the signal's number
            return 128 + int(got["signal"])
        code = int(code) if isinstance(code, int) else (0 if code is None else 1)
        if "signal" in got:
            sys.stderr.write(f"note: signal {got['signal']} arrived while the results were "
                             "being committed: they are complete, and the exit status is "
                             "the run's\n")
        return code
    finally:
        sys.stdout = stdout
        from .outputs import signals_held

        # the program's own run (the console script: no argv) that committed its output
        # ignores a late signal until the process ends, so that the interpreter's shutdown
        # cannot turn a complete run into a death by SIGINT; an embedding caller gets its
        # handlers back
        keep = argv is None and signals_held()
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_IGN if keep else handler)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
