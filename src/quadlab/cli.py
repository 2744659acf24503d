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
