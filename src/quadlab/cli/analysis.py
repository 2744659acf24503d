"""``quadlab analyze``: the hover (or trim-point) linearisation, or a scenario's loops."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from ..frames import FRAMES
from ..linear import linearize
from ..outputs import OutputDir
from ..units import UnitError
from ..vehicle import Vehicle, VehicleError
from ._common import _Fail, cli, load_vehicle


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
            from ..report.tables import format_analysis

            click.echo(format_analysis(lin))
        return
    from ..simulation import Disturbances
    from ..trim import TrimError, trim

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
        from ..report.tables import format_operating_point

        click.echo(format_operating_point(lin))


def _analyze_loops(source: str, out_dir: Path | None, as_json: bool) -> None:
    """``quadlab analyze SCENARIO --loops``."""
    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError
    from ..report.figures import plot_loop_frequency
    from ..report.tables import format_loop_frequency
    from ..tuning.frequency import scenario_loops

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
