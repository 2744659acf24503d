"""``quadlab simulate``: a scenario's flights, their CSV files, metrics and figures."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import QuadlabError, RunError
from ..outputs import OutputDir
from ..units import UnitError
from ..vehicle import VehicleError
from ._common import _LAB, _Fail, cli, load_vehicle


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
    from ..config.gains import load_gains_file
    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError
    from ..simulation.single import simulate as run_one

    overrides: dict[str, object] = {}
    px4 = None
    try:
        if gains_file is not None and gains_file.suffix == ".params":  # PX4's parameters
            from ..config.px4params import read_params

            px4 = read_params(gains_file)
        elif gains_file is not None:
            overrides = load_gains_file(gains_file)
        if rotor_limits:
            overrides = {**overrides, "actuators": {"model": "rotors"}}
        vehicle = load_vehicle(vehicle_spec) if vehicle_spec is not None else None
        scenarios = load_scenarios(scenario, overrides or None, vehicle=vehicle)
    except (VehicleError, UnitError) as exc:
        raise _Fail(f"--vehicle: {exc}") from None
    except ScenarioError as exc:
        raise _Fail(str(exc)) from None
    if px4 is not None:
        scenarios = _with_px4_params(scenarios, px4, gains_file)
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
        from ..deploy.export_c import CController, ExportError

        try:
            exported = CController(controller_c)
        except ExportError as exc:
            raise _Fail(f"--controller-c: {exc}") from None
        from ..deploy.export_c import controller_digest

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
    from ..report.tables import format_simulation
    from ..simulation.trajectory import check_feasibility

    for sc in scenarios:  # a trajectory the vehicle cannot fly is reported before the flight
        if sc.trajectory is not None:
            report = check_feasibility(sc.trajectory, sc.vehicle, sc.frame,
                                       duration=sc.config.duration)
            if not report.ok:
                click.echo(f"warning: experiment '{sc.name}': {report}", err=True)
    from ..report.html import building_report

    with OutputDir(out_dir, "simulate") as out, \
            building_report(out, "simulate", with_report):  # locked before the flights
        _simulate_into(out.path, scenarios, exported, controller_c, no_figures, run_one,
                       format_simulation, out_dir, gains_file)


def _with_px4_params(scenarios: list, params: object, path: Path | None) -> list:
    """The scenarios flying PX4's cascade with the parameters of a ``.params`` file."""
    import dataclasses

    other = [s.name for s in scenarios if s.controller_type != "px4"]
    if other:
        raise _Fail(f"--gains {path}: a .params file sets PX4's parameters, but experiment(s) "
                    f"{', '.join(other)} do not fly [controller] type = \"px4\"")
    return [dataclasses.replace(s, controller_options={**s.controller_options,
                                                        "params": params})
            for s in scenarios]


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
        if sc.config.battery is not None:
            click.echo(f"  {sc.config.battery.hover_summary(sc.vehicle)}")
        metrics = result.metrics()
        all_metrics[sc.name] = {k: m.to_dict() for k, m in metrics.items()}
        if result.estimation_trace is not None:  # docs/estimation.md
            all_metrics[sc.name]["estimation"] = result.estimation_metrics()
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
        from ..report.figures import save_all_figures

        save_all_figures(drawn, folder)  # in parallel over the cores
    (folder / "metrics.json").write_text(json.dumps(all_metrics, indent=2), encoding="utf-8")
    (folder / "run.json").write_text(json.dumps(run_info, indent=2), encoding="utf-8")
    click.echo(f"wrote {out_dir}/: metrics.json, run.json, "
               f"{len(scenarios)} CSV file(s)" + ("" if no_figures else " and PNG figures"))
    if failed:
        raise RunError(f"experiment(s) did not complete: {', '.join(failed)} (their results "
                       "are written)")
