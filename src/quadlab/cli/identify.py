"""``quadlab identify motor``: motor parameters from a thrust-stand log."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from ..outputs import atomic_path
from ..units import UnitError
from ..vehicle import VehicleError
from ._common import _Fail, cli, load_vehicle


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
