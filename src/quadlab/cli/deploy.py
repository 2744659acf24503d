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
    QGroundControl .params file (tab-separated: vehicle, component, name, value, type), with
    the control allocator's geometry of the vehicle (CA_AIRFRAME, CA_ROTOR_COUNT,
    CA_ROTORn_PX/PY/PZ/KM/CT in FRD, PX4's rotor order of quad-x or quad-+).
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
    from ..controllers.px4 import allocator_geometry

    try:
        geometry = allocator_geometry(sc.vehicle)
    except ArgumentError as exc:
        raise _Fail(f"experiment '{sc.name}': {exc}") from None
    try:
        write_params(sc.make_controller().params, out_file, comment=f"experiment {sc.name}",
                     geometry=geometry)
    except OSError as exc:
        raise InfrastructureError(f"--out {out_file}: cannot write: {exc}") from None
    click.echo(f"wrote the PX4 parameters of experiment '{sc.name}' to {out_file} (the "
               "cascade's and the control allocator's geometry, CA_*, in PX4's rotor order)")


@cli.command()
@click.argument("scenario", required=False, default="thesis")
@click.option("--experiment", default=None, help="The experiment to fly [default: the first].")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on (loopback unless you need another).")
@click.option("--port", type=int, default=4560, show_default=True,
              help="TCP port the autopilot connects to (PX4's simulator port).")
@click.option("--airframe", type=click.Choice(["px4-quad-x", "px4-quad-plus"]), default=None,
              help="Map PX4's output order of this airframe onto the vehicle's motors "
                   "[default: output k drives motor k].")
@click.option("--print-params", is_flag=True,
              help="Print the PX4 parameters that match the vehicle as --airframe and exit.")
@click.option("--duration", type=float, default=300.0, show_default=True,
              help="Longest flight, s (it ends earlier when the autopilot disconnects).")
@click.option("--imu-hz", type=float, default=250.0, show_default=True,
              help="IMU rate: one HIL_SENSOR and one lockstep step per sample.")
@click.option("--connect-timeout", type=float, default=60.0, show_default=True,
              help="Seconds to wait for the autopilot to connect.")
@click.option("--boot-timeout", type=float, default=120.0, show_default=True,
              help="Seconds to stream sensors before the first HIL_ACTUATOR_CONTROLS.")
@click.option("--reply-timeout", type=float, default=10.0, show_default=True,
              help="Seconds of silence, once answering, that end the flight.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="Seed of the sensor noise.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("sitl"), show_default=True, help="Folder for the flight's CSV.")
def sitl(scenario: str, experiment: str | None, host: str, port: int, airframe: str | None,
         print_params: bool, duration: float, imu_hz: float, connect_timeout: float,
         boot_timeout: float, reply_timeout: float, seed: int, out_dir: Path) -> None:
    """Fly SCENARIO's plant with an autopilot over MAVLink (PX4's simulator interface).

    quadlab listens on HOST:PORT; the autopilot connects; quadlab streams HIL_SENSOR at
    --imu-hz (and HIL_GPS) until the autopilot's first HIL_ACTUATOR_CONTROLS, then runs in
    lockstep. The vehicle starts on the ground (one is added at the start height when the
    scenario has none). The flight lasts until the autopilot disconnects or for --duration.
    Exit status 0 when the flight ended so, 3 when it crashed or left the limits, 2 for
    invalid input, 4 when the link failed before the autopilot answered (never connected,
    never answered) or it sent invalid messages.
    """
    import numpy as np

    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError
    from ..report.tables import format_simulation
    from ..simulation.single import simulate as run_one

    try:
        from ..deploy.sitl import (
            AutopilotDone,
            BridgeTimeout,
            MavlinkBridge,
            px4_params,
            sitl_scenario,
        )
    except ImportError as exc:
        raise _Fail(f"quadlab sitl needs pymavlink: {install_hint('sitl')} ({exc})"
                    ) from None
    from ..deploy.sitl import MAX_TIMEOUT

    for name, v in (("--connect-timeout", connect_timeout), ("--reply-timeout", reply_timeout),
                    ("--boot-timeout", boot_timeout)):
        if not (math.isfinite(v) and 0 < v <= MAX_TIMEOUT):
            raise _Fail(f"{name} must be a number of seconds in (0, {MAX_TIMEOUT:g}], got {v}")
    if not (math.isfinite(duration) and 0 < duration <= 86400):
        raise _Fail(f"--duration must be a number of seconds in (0, 86400], got {duration}")
    if not (math.isfinite(imu_hz) and 250 <= imu_hz <= 10000):
        raise _Fail(f"--imu-hz must be within 250..10000 Hz (PX4 expects 250 Hz or more), "
                    f"got {imu_hz}")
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
    if print_params:
        if airframe is None:
            raise _Fail("--print-params needs --airframe (px4-quad-x or px4-quad-plus)")
        try:
            rows = px4_params(sc.vehicle, airframe)
        except ArgumentError as exc:
            raise _Fail(f"experiment '{sc.name}': {exc}") from None
        click.echo(f"# PX4 parameters of vehicle '{sc.vehicle.name}' as {airframe} "
                   f"(quadlab sitl --airframe {airframe})")
        for name, value, what in rows:
            click.echo(f"param set {name} {value:g}  # {what}" if isinstance(value, float)
                       else f"param set {name} {value}  # {what}")
        return
    try:
        sc, ground, note = sitl_scenario(sc, imu_hz, duration)
        if note:
            click.echo(note, err=True)
        bridge = MavlinkBridge(sc.vehicle, sc.frame, host=host, port=port,
                               connect_timeout=connect_timeout, reply_timeout=reply_timeout,
                               boot_timeout=boot_timeout, imu_hz=imu_hz, seed=seed,
                               airframe=airframe, ground=ground,
                               wind=sc.disturbances.wind_velocity,
                               log=lambda m: click.echo(m, err=True))
    except (ArgumentError, ScenarioError, ValueError) as exc:
        raise _Fail(f"experiment '{sc.name}': {exc}") from None
    with OutputDir(out_dir, "sitl") as out:  # checked and locked before the flight
        done: AutopilotDone | None = None
        try:
            bridge.listen()
            result = run_one(sc, bridge)
        except OSError as exc:
            raise InfrastructureError(f"cannot listen on {host}:{port}: {exc}") from None
        except (BridgeTimeout, RuntimeError) as exc:
            cause = exc if isinstance(exc, BridgeTimeout) else exc.__cause__
            if isinstance(cause, AutopilotDone):
                done = cause
            elif isinstance(cause, BridgeTimeout):
                raise InfrastructureError(str(cause)) from None
            else:
                raise
        finally:
            bridge.close()
        if bridge.stale:
            click.echo(f"note: {bridge.stale} answer(s) to earlier steps were dropped (the "
                       "autopilot's answers while it started, or repeated ones)", err=True)
        path = out.path / f"{sc.name}.csv"
        if done is not None:
            from ..frames import STATE_NAMES

            names = ["t", *STATE_NAMES, *(f"output{k}" for k in range(1, 5))]
            np.savetxt(path, np.array(bridge.log_rows).reshape(-1, len(names)), delimiter=",",
                       header=",".join(names), comments="", fmt="%.10g")
            click.echo(f"flight ended: {done} ({len(bridge.log_rows)} steps, the autopilot "
                       f"answering from step {bridge.answering_from})")
            click.echo(f"wrote {out_dir / path.name}")
            return
        click.echo(format_simulation(result))
        result.to_csv(path)
        click.echo(f"wrote {out_dir / path.name}")
        if not result.ok:
            raise RunError(f"the flight did not complete: {result.message}")
