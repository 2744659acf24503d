"""``quadlab tune``: the PID loops (or another built-in controller) of a scenario tuned."""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from ..errors import RunError
from ..outputs import atomic_path
from ._common import _LAB, _Fail, cli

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
    from .. import tuning
    from ..config.gains import gains_toml
    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError, StudyError
    from ..report.tuning import format_comparison, plot_comparison, plot_frequency
    from ..tuning.robustness import robustness_report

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
        from ..tuning.controllers import TUNABLE_CONTROLLERS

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
    from ..tuning.uncertainty import STANDARD, Uncertainty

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
        from ..report.html import require_plotly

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
                         maxiter or 12, population or 16, out_file, unc, nominal)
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
    # the margins of the loop model the search constrained (with --nominal: the scenario's);
    # Ziegler-Nichols has no such constraint: the scenario's
    constrained = constraints if method == "optimize" else None
    before = robustness_report(result.vehicle, result.frame, result.start, result.experiments,
                               constrained)
    after = robustness_report(result.vehicle, result.frame, result.gains, result.experiments,
                              constrained)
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
    click.echo("margins (GM, PM, DM, Ms) of the loop model"
               + (" the constraints apply to" if method == "optimize" else "") + ": "
               + "; ".join(f"{lp} {rep['loop_model']}" for lp, rep in after.items()))
    if method == "optimize":
        click.echo(f"{result.n_simulations} simulations in {result.seconds:.1f} s")
        for loop, outcome in result.outcomes.items():
            scope = (f"p{robust_percentile:g} over {len(cases)} members" if cases
                     else "nominal")
            click.echo(f"  {loop}: {criterion} {outcome.criterion:.4g} ({scope}), "
                       + ("every constraint met" if outcome.feasible else
                          "INFEASIBLE: violates " + ", ".join(outcome.violations)))
    from ..tuning.uncertainty import format_table, robustness_table, table_ok, table_toml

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
        from ..report.html import tune_data_path, write_report, write_tune_data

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


def _tune_controller(scenarios: list, kind: str, source: str, criterion: str,
                     constraints: object, seed: int, maxiter: int, population: int,
                     out_file: Path, unc: object = None, nominal: bool = False) -> None:
    """``quadlab tune`` for a controller other than the PID cascade (px4: with the margins
    of its loops and the robustness table, as the PID's).
    """
    from ..tuning.controllers import controller_options_toml, tune_controller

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
    if kind == "px4":  # the PID tuner's constraints, the delay margin in each loop's periods
        click.echo(f"constraints: {constraints.describe()} (delay margins in periods of "  # type: ignore[attr-defined]
                   "each loop's own period)")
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
    robust_ok, rob_file, rob_text = True, None, ""
    if kind == "px4":
        from ..tuning.uncertainty import format_table, table_ok, table_toml

        _print_px4_margins(res)
        rows = _px4_robustness(res, unc)
        robust_ok = table_ok(rows)
        click.echo(format_table(rows, unc, "robustness of the tuned parameters"))  # type: ignore[arg-type]
        if not robust_ok:
            header += ("\nNOT ROBUST: beyond the uncertainty set's limits: "
                       + ", ".join(f"{r['case']} / {r['loop']}" for r in rows if not r["ok"]))
        rob_file = out_file.with_name(out_file.stem + "-robustness.toml")
        rob_text = (f"# the parameters of {out_file.name} flown on the uncertainty set\n"
                    + table_toml(rows, unc))  # type: ignore[arg-type]
    with atomic_path(out_file) as tmp:
        if kind == "px4":  # PX4's parameters, as a QGroundControl .params file
            from ..config.px4params import write_params
            from ..controllers.px4 import allocator_geometry

            tuned = replace(res.experiments[0], controller_options=res.options).make_controller()
            write_params(tuned.params, tmp, comment=header.replace("\n", "; "),
                         geometry=allocator_geometry(tuned.vehicle))
        else:
            tmp.write_text(controller_options_toml(res, header), encoding="utf-8")
    if rob_file is not None:
        with atomic_path(rob_file) as tmp:
            tmp.write_text(rob_text, encoding="utf-8")
        click.echo(f"wrote {out_file} and {rob_file.name}")
    else:
        click.echo(f"wrote {out_file}")
    if not res.feasible:
        raise RunError(f"no parameters of '{kind}' met every constraint (the closest found "
                       "were written; relax a constraint)")
    if not robust_ok and not nominal:
        raise RunError("the tuned parameters go beyond the uncertainty set's limits (the "
                       f"table above, {rob_file.name if rob_file else ''}); they were written")


def _print_px4_margins(res: Any) -> None:
    """The tuned px4 parameters' margins, loop by loop, and the loop model they are of."""
    click.echo("margins (GM, PM, DM, Ms) of the loop model the constraints apply to: "
               + res.loop_model)
    for loop, m in (res.margins or {}).items():
        def num(v: float | None, fmt: str) -> str:
            return "inf" if v is None else format(v, fmt)

        click.echo(f"  {loop:<11}  GM {num(m.gain_margin_db, '.3g')} dB, PM "
                   f"{num(m.phase_margin_deg, '.3g')} deg, DM {num(m.delay_margin_s, '.3g')} s, "
                   f"Ms {m.peak_sensitivity:.2f}" + ("" if m.stable else "  UNSTABLE"))


def _px4_robustness(res: Any, unc: Any) -> list:
    """The robustness table of the tuned px4 parameters: each experiment's stepped channels
    flown on every case of the uncertainty set (:func:`quadlab.tuning.uncertainty.
    robustness_table`, the PID's).
    """
    from ..controllers.base import loop_of_channel
    from ..tuning.controllers import _steps, tracked_channels
    from ..tuning.optimize import LoopExperiment
    from ..tuning.uncertainty import STANDARD, robustness_table

    rows: list = []
    scs = res.experiments
    for sc in scs:
        steps = _steps(sc, tracked_channels("px4", sc.controller_options))
        exps = {}
        for ch, size in steps.items():
            loop = loop_of_channel(ch).name
            exps[loop if len(scs) == 1 else f"{sc.name}/{loop}"] = LoopExperiment(
                loop, sc.references, size, sc.x0, sc.config, sc.disturbances)
        tuned = replace(sc, controller_options=res.options).make_controller()
        rows += robustness_table(sc.vehicle, sc.frame, tuned, exps, unc or STANDARD)
    return rows
