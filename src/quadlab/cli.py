"""The ``quadlab`` command line: a thin layer over the Python API."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from .frames import FRAMES
from .linear import linearize
from .units import UnitError
from .vehicle import Vehicle, VehicleError

__all__ = ["main", "cli", "load_vehicle"]


def load_vehicle(spec: str, overrides: tuple[str, ...] = ()) -> Vehicle:
    """Resolve ``--vehicle NAME|FILE`` and ``--set FIELD=VALUE`` into a Vehicle."""
    path = Path(spec)
    if spec.endswith(".toml") or path.exists():
        vehicle = Vehicle.from_toml(path)
    else:
        vehicle = Vehicle.preset(spec)
    if overrides:
        changes: dict[str, object] = {}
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
                data[key] = float(value)  # type: ignore[arg-type]
            except ValueError:
                data[key] = value
        vehicle = Vehicle.from_mapping(data, origin="--set")
    return vehicle


class _Fail(click.ClickException):
    """A user error: message on stderr, exit status 2, no traceback."""

    exit_code = 2


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quadlab")
def cli() -> None:
    """quadlab: model, analyse and simulate quadrotors (thesis: Benigno, UFERSA 2015)."""


@cli.command()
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
@click.option("--psi0", type=float, default=0.0, show_default=True, help="Hover heading, rad.")
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="FIELD=VALUE",
    help="Override a vehicle field, e.g. --set g=9.8 (repeatable; units allowed: l='31 cm').",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def analyze(
    vehicle_spec: str, frame: str, psi0: float, overrides: tuple[str, ...], as_json: bool
) -> None:
    """Linearise at hover and print A, B, C, D, stability, ranks and G(s)."""
    try:
        vehicle = load_vehicle(vehicle_spec, overrides)
    except (VehicleError, UnitError) as exc:
        raise _Fail(str(exc)) from None
    if not math.isfinite(psi0):
        raise _Fail(f"--psi0 must be a finite angle in rad, got {psi0}")
    lin = linearize(vehicle, frame=frame.upper(), psi0=psi0)
    if as_json:
        click.echo(json.dumps(lin.to_dict(), indent=2))
    else:
        from .reporting import format_analysis

        click.echo(format_analysis(lin))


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
def simulate(
    scenario: str,
    out_dir: Path,
    gains_file: Path | None,
    rotor_limits: bool,
    only: tuple[str, ...],
    no_figures: bool,
) -> None:
    """Simulate SCENARIO (a TOML file or a built-in name; default: thesis).

    The built-in 'thesis' scenario runs the thesis's four single steps (z 0 -> 1 m; roll,
    pitch, yaw 0 -> 0.1 rad) with Table 5.1 gains (z signs corrected) and a fifth flight to
    (1, 1, 1) m with the position loop. Exit status: 0 if every experiment completed,
    3 if one diverged or stopped early, 2 for invalid input.
    """
    from .scenario import ScenarioError, load_gains_file, load_scenarios
    from .scenario import simulate as run_one

    overrides: dict[str, object] = {}
    try:
        if gains_file is not None:
            overrides = load_gains_file(gains_file)
        if rotor_limits:
            overrides = {**overrides, "actuators": {"model": "rotors"}}
        scenarios = load_scenarios(scenario, overrides or None)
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
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _Fail(f"cannot create the output folder {out_dir}: {exc}") from None
    from .reporting import format_simulation

    printed_notes: set[str] = set()
    all_metrics: dict[str, dict[str, object]] = {}
    run_info: dict[str, object] = {}
    failed = []
    for sc in scenarios:
        for note in sc.notes:
            if note not in printed_notes:
                click.echo(f"note: {note}")
                printed_notes.add(note)
        result = run_one(sc)
        click.echo(format_simulation(result))
        all_metrics[sc.name] = {k: m.to_dict() for k, m in result.metrics().items()}
        run_info[sc.name] = {
            "status": result.status.value,
            "message": result.message,
            "frame": result.frame,
            "vehicle": result.vehicle.name,
            "actuators": result.config.actuators,
            "peak_commands": result.peak_commands(),
            "saturation_fraction": result.saturation_fraction(),
            "notes": list(result.notes),
        }
        result.to_csv(out_dir / f"{sc.name}.csv")
        if not no_figures:
            from .plotting import save_figures

            save_figures(result, out_dir)
        if not result.ok:
            failed.append(sc.name)
    (out_dir / "metrics.json").write_text(json.dumps(all_metrics, indent=2), encoding="utf-8")
    (out_dir / "run.json").write_text(json.dumps(run_info, indent=2), encoding="utf-8")
    click.echo(f"wrote {out_dir}/: metrics.json, run.json, "
               f"{len(scenarios)} CSV file(s)" + ("" if no_figures else " and PNG figures"))
    if failed:
        click.echo(f"error: experiment(s) did not complete: {', '.join(failed)}", err=True)
        raise SystemExit(3)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return its exit status."""
    try:
        cli.main(args=argv, prog_name="quadlab", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        return int(code) if isinstance(code, int) else (0 if code is None else 1)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
