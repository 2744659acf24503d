"""``quadlab export c`` and ``quadlab sitl``: the controller on a flight controller."""

from __future__ import annotations

import math
from pathlib import Path

import click

from .._extras import install_hint
from ..errors import ArgumentError, InfrastructureError, RunError
from ..outputs import OutputDir
from ._common import _Fail, cli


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
    from ..config.gains import load_gains_file
    from ..config.scenarios import load_scenarios
    from ..deploy.export_c import ExportError, export_c
    from ..errors import ScenarioError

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


@export.command("px4-params")
@click.argument("scenario")
@click.option("--experiment", default=None,
              help="The experiment whose controller to export [default: the first].")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="The QGroundControl .params file to write.")
def export_px4_params(scenario: str, experiment: str | None, out_file: Path) -> None:
    """Write the PX4 parameters of SCENARIO's controller ([controller] type = "px4") as a
    QGroundControl .params file (tab-separated: vehicle, component, name, value, type).
    """
    from ..config.px4params import write_params
    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError

    try:
        scenarios = load_scenarios(scenario)
    except ScenarioError as exc:
        raise _Fail(str(exc)) from None
    named = [s for s in scenarios if experiment is None or s.name == experiment]
    if not named:
        raise _Fail(f"no experiment named {experiment}; experiments: "
                    f"{', '.join(s.name for s in scenarios)}")
    sc = named[0]
    if sc.controller_type != "px4":
        raise _Fail(f"experiment '{sc.name}' flies [controller] type = "
                    f"\"{sc.controller_type}\", not \"px4\": it has no PX4 parameters")
    try:
        write_params(sc.make_controller().params, out_file, comment=f"experiment {sc.name}")
    except OSError as exc:
        raise InfrastructureError(f"--out {out_file}: cannot write: {exc}") from None
    click.echo(f"wrote the PX4 parameters of experiment '{sc.name}' to {out_file}")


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
    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError
    from ..report.tables import format_simulation
    from ..simulation.single import simulate as run_one

    try:
        from ..deploy.sitl import BridgeTimeout, MavlinkBridge, SensorNoise
    except ImportError as exc:
        raise _Fail(f"quadlab sitl needs pymavlink: {install_hint('sitl')} ({exc})"
                    ) from None
    from ..deploy.sitl import MAX_TIMEOUT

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
