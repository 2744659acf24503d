"""``quadlab identify motor``: motor parameters from a thrust-stand log."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from ..outputs import atomic_path
from ..units import UnitError
from ..vehicle import Vehicle, VehicleError
from ._common import _Fail, cli, load_vehicle


@cli.group()
def identify() -> None:
    """Identify model parameters from measured data (thesis section 6.1)."""


def _vehicle_lines(vehicle: Vehicle) -> list[str]:
    """The TOML lines of a complete vehicle file."""
    from ..config.gains import toml_number

    return [f"{key} = {json.dumps(value)}" if isinstance(value, str)
            else f"{key} = {toml_number(value)}" for key, value in vehicle.to_dict().items()]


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
    from ..identify import IdentificationError, identify_motor, plot_motor_fit, read_motor_log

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
    from ..config.gains import toml_number

    lines = [f"# quadlab identify motor {data}", "# identified fields (SI); uncertainties in "
             f"{out_file.with_suffix('.json').name}"]
    if vehicle is not None:
        lines.append(f"# a complete vehicle: {base_vehicle} with the identified fields")
        lines += _vehicle_lines(vehicle)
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


def _split(option: str, value: str | None, roles: tuple[str, ...]) -> dict[str, str]:
    """``--rate-columns gx,gy,gz`` -> ``{"p": "gx", ...}``."""
    if value is None:
        return {}
    names = [v.strip() for v in value.split(",")]
    if len(names) != len(roles) or not all(names):
        raise _Fail(f"{option} expects {len(roles)} comma-separated column names "
                    f"({','.join(roles)}), got {value!r}")
    return dict(zip(roles, names))


@identify.command("vehicle")
@click.argument("log_file", metavar="LOG", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--vehicle", "base_vehicle", required=True,
              help="Preset or vehicle file: the known fields (m, l, layout, g, Jr, w_min, "
              "w_max) and the held yaw scale (Izz, or d with --hold d); for a PX4 ULog of "
              "motor commands only, w_max and motor_tau too.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("vehicle.toml"), show_default=True,
              help="The complete identified vehicle (TOML); the estimates, intervals and "
              "validation go to the same name with .json, the figure with .png.")
@click.option("--frame", type=click.Choice(["FLU", "FRD"]), default="FLU", show_default=True,
              help="Body frame of the rates and the specific force (FRD: PX4).")
@click.option("--hold", type=click.Choice(["Izz", "d"]), default="Izz", show_default=True,
              help="Yaw fixes d/Izz only: the one taken from --vehicle (the other is fitted).")
@click.option("--window", "window_s", type=float, default=0.06, show_default=True,
              help="Savitzky-Golay window of the angular acceleration, s.")
@click.option("--holdout", type=float, default=0.25, show_default=True,
              help="Share of the log (its end) kept out of the fit to validate the model.")
@click.option("--horizon", "horizon_s", type=float, default=1.0, show_default=True,
              help="Validation: windows over which the rates are predicted from the "
              "measured rate at their start, s.")
@click.option("--figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The validation figure [OUT with .png].")
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Also write a scenario file that flies the identified "
              "vehicle through its rotors (the thesis's four steps), for 'quadlab tune' and "
              "'quadlab simulate'.")
@click.option("--time-column", default=None, help="Column of the time [t].")
@click.option("--rate-columns", default=None, help="Columns of the body rates [p,q,r].")
@click.option("--accel-columns", default=None,
              help="Columns of the specific force [ax,ay,az].")
@click.option("--speed-columns", default=None,
              help="Columns of the rotor speeds, quadlab's motor order [w1,w2,w3,w4].")
@click.option("--command-columns", default=None,
              help="Columns of the commanded speeds [w_cmd1,...,w_cmd4] (optional).")
@click.option("--time-unit", default=None, help="s or ms [s].")
@click.option("--rate-unit", default=None, help="rad/s or deg/s [rad/s].")
@click.option("--accel-unit", default=None, help="m/s^2 or g [m/s^2].")
@click.option("--speed-unit", default=None,
              help="rad/s, rpm, Hz, of the speeds and commands [rad/s].")
def identify_vehicle_command(
    log_file: Path, base_vehicle: str, out_file: Path, frame: str, hold: str,
    window_s: float, holdout: float, horizon_s: float, figure: Path | None,
    scenario_file: Path | None, time_column: str | None, rate_columns: str | None,
    accel_columns: str | None, speed_columns: str | None, command_columns: str | None,
    time_unit: str | None,
    rate_unit: str | None, accel_unit: str | None, speed_unit: str | None,
) -> None:
    """Fit b, Ixx, Iyy, d (or Izz) and motor_tau to a flight log LOG (CSV, or a PX4 ULog
    .ulg with the ulog extra), with standard errors and 95 % intervals, validate them on the
    log's end, and write a complete vehicle that 'quadlab simulate --vehicle' flies.

    CSV columns: t [s], p, q, r [rad/s], ax, ay, az [m/s^2] in the body frame of --frame,
    w1..w4 [rad/s, quadlab's motor numbering], optionally w_cmd1..w_cmd4. A ULog without
    usable esc_status speeds is read from actuator_motors or actuator_outputs (PWM, through
    THR_MDL_FAC): the full thrust T_max = b w_max^2 is fitted, b with the base's w_max.
    Exit status 0, or 2 for a log that cannot be read or identified.
    """
    from ..identify import IdentificationError
    from ..identify.vehicle import GROUPS, identify_vehicle, plot_vehicle_fit, read_vehicle_log

    columns = {"t": time_column} if time_column else {}
    for option, value, group in (("--rate-columns", rate_columns, "rates"),
                                 ("--accel-columns", accel_columns, "accel"),
                                 ("--speed-columns", speed_columns, "w"),
                                 ("--command-columns", command_columns, "w_cmd")):
        columns.update(_split(option, value, GROUPS[group]))
    units = {k: v for k, v in (("t", time_unit), ("rates", rate_unit), ("accel", accel_unit),
                               ("w", speed_unit), ("w_cmd", speed_unit)) if v}
    try:
        base = load_vehicle(base_vehicle)
    except (VehicleError, UnitError, OSError) as exc:
        raise _Fail(f"--vehicle {base_vehicle}: {exc}") from None
    try:
        if log_file.suffix.lower() == ".ulg":
            from ..identify.ulog import read_ulog

            log = read_ulog(log_file, base)
        else:
            log = read_vehicle_log(log_file, columns=columns, units=units, frame=frame)
        fit = identify_vehicle(log, base, hold=hold, window_s=window_s, holdout=holdout,
                               horizon_s=horizon_s)
    except IdentificationError as exc:
        raise _Fail(str(exc)) from None
    vehicle = fit.vehicle.replace(name=out_file.stem, source=(
        f"{base.source}; {', '.join(fit.vehicle_fields())} identified from {log_file.name} "
        "(quadlab identify vehicle)").lstrip("; "))
    for note in fit.notes:
        click.echo(f"note: {note}")
    for why in fit.held.values():
        click.echo(f"held: {why}")
    for warning in fit.warnings:
        click.echo(f"warning: {warning}", err=True)
    dt = fit.settings["dt"]
    click.echo(f"quadlab identify vehicle {log_file} ({log.t.size} samples at "
               f"{1 / dt:.4g} Hz, body {log.frame}; fitted on the first "
               f"{fit.settings['fit_rows']})")
    units_of = {"b": "N s^2", "d": "N m s^2", "Ixx": "kg m^2", "Iyy": "kg m^2",
                "Izz": "kg m^2", "d_over_Izz": "(no unit)", "motor_tau": "s", "T_max": "N"}
    est_lines = []
    for name, est in fit.estimates.items():
        line = (f"{name:<10} {est.value:.6g} {units_of[name]}  (SE {est.stderr:.3g}, 95 % "
                f"[{est.ci95[0]:.6g}, {est.ci95[1]:.6g}])")
        est_lines.append(line)
        click.echo("  " + line)
    val = fit.validation
    if "rms" in val:
        click.echo(f"  validation on {val['start_s']:.4g}..{val['end_s']:.4g} s (rates "
                   f"predicted over {val['horizon_s']:g} s windows from the measured rate):")
        for a in "pqr":
            click.echo(f"    {a}: RMS {val['rms'][a]:.4g} rad/s (base vehicle "
                       f"{val['rms_base'][a]:.4g}, signal {val['signal_rms'][a]:.4g})")
    lines = [f"# quadlab identify vehicle {log_file} --vehicle {base_vehicle}",
             "# a complete vehicle: the base with the identified fields; estimates (SE, 95 %):"]
    lines += [f"#   {x}" for x in est_lines]
    lines += [f"# held: {why}" for why in fit.held.values()]
    lines += [f"# warning: {w}" for w in fit.warnings]
    lines += _vehicle_lines(vehicle)
    fig = figure if figure is not None else out_file.with_suffix(".png")
    side = out_file.with_suffix(".json")
    with atomic_path(out_file) as f_toml, atomic_path(side) as f_json:
        f_toml.write_text("\n".join(lines) + "\n", encoding="utf-8")
        f_json.write_text(json.dumps(fit.to_dict(), indent=2), encoding="utf-8")
    wrote = [str(out_file), str(side)]
    if scenario_file is not None:
        with atomic_path(scenario_file) as f_sc:
            f_sc.write_text(_scenario_text(out_file, scenario_file, log_file), encoding="utf-8")
        wrote.append(str(scenario_file))
    if fit.series:
        with atomic_path(fig) as f_png:
            plot_vehicle_fit(fit, f_png)
        wrote.append(str(fig))
    click.echo(f"wrote {', '.join(wrote)}")


_STEPS = (("z-step", "z", 1.0), ("roll-step", "phi", 0.1), ("pitch-step", "theta", 0.1),
          ("yaw-step", "psi", 0.1))


def _scenario_text(vehicle_file: Path, scenario_file: Path, log_file: Path) -> str:
    """A scenario that flies ``vehicle_file`` through its rotors: the thesis's four steps."""
    import os

    rel = Path(os.path.relpath(vehicle_file.resolve(), scenario_file.resolve().parent))
    lines = [f"# written by quadlab identify vehicle {log_file.name}: the identified vehicle "
             "through its rotors (its motor_tau)",
             f'description = "The vehicle identified from {log_file.name}, through its rotors"',
             f"vehicle = {{ file = {json.dumps(rel.as_posix())} }}", "duration = 5.0", "",
             "[actuators]", 'model = "rotors"', "", "[controller]",
             'loops = ["z", "roll", "pitch", "yaw"]']
    for name, key, value in _STEPS:
        lines += ["", "[[experiment]]", f'name = "{name}"',
                  f"references = {{ {key} = [[0.0, {value}]] }}"]
    return "\n".join(lines) + "\n"
