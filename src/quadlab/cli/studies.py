"""``quadlab montecarlo``, ``sweep``, ``compare`` and ``report``: studies of many runs and
the report of an output folder.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .._extras import install_hint
from ..errors import QuadlabError, RunError
from ..frames import FRAMES
from ..outputs import OutputDir
from ..units import UnitError
from ..vehicle import VehicleError
from ._common import _LAB, _Fail, cli, load_vehicle

if TYPE_CHECKING:  # annotations only (the studies load when a study command runs)
    from ..studies import Study, StudyResult


def _study_command(kind: str, study_file: Path, out_dir: Path, samples: int | None,
                   seed: int | None, scheduler: str | None, no_figures: bool,
                   resume: bool = False, with_report: bool = False) -> None:
    """Shared body of ``quadlab montecarlo`` and ``quadlab sweep``."""
    import dataclasses

    from ..studies.run import check_scheduler, run_study
    from ..studies.schema import check_study_size, load_study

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
        from ..report.html import building_report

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
    if "estimation" in summary:  # docs/estimation.md: the estimate over the members
        e = summary["estimation"]
        click.echo(f"  estimation over {e['members']} completed members (errors from "
                   f"{e['converge_time']:g} s on; p5, median, p95 over the members):")
        for label, q in (("mean NEES (9 dof)", e["nees_mean"]),
                         ("RMS horizontal [m]", e["rms_horizontal"]),
                         *((f"RMS {s}", e["rms"][s]) for s in ("x", "y", "z", "xd", "yd",
                                                               "zd", "phi", "theta", "psi"))):
            click.echo(f"    {label:<19} " + "  ".join(f"{k} {_stat_text(q, k, '-')}"
                                                       for k in ("p5", "median", "p95")))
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
    for row in summary.get("failure_probability", []):  # rotor-fault parameters
        span = (f"{row['low']:.4g}" if row["low"] == row["high"]
                else f"{row['low']:.4g}..{row['high']:.4g}")
        click.echo(f"  P(failure) {row['parameter']} = {span}: {row['failure_probability']:.3f} "
                   f"({row['failed']} of {row['members']}; 95 % {row['wilson_low']:.3f}.."
                   f"{row['wilson_high']:.3f})")
    written = result.write_table(folder)
    if "failure_probability" in summary:
        from ..studies.failure import failure_grid, failure_series, write_failure_csv

        written.append(write_failure_csv(summary["failure_probability"],
                                         folder / "failure.csv"))
        if not no_figures:
            from ..report.figures import plot_failure

            written.append(plot_failure(failure_series(summary["failure_probability"]),
                                        failure_grid(result.names, result.values,
                                                     result.status),
                                        folder / "failure.png", f"{study.name}: rotor faults"))
    (folder / "summary.json").write_text(json.dumps(summary, indent=2, default=float),
                                         encoding="utf-8")
    completed = summary["completed"]
    envelope = None
    if (with_report or not no_figures) and completed:
        from ..report.html import write_envelope

        try:
            envelope = result.envelope(k=100)
            written.append(write_envelope(folder / "envelope.csv", *envelope))  # for reports
        except ValueError as exc:
            click.echo(f"note: no envelope figure: {exc}")
    if not no_figures and completed:
        from ..report.figures import plot_envelope, plot_heatmap, plot_histograms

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


def _run_options(command: Callable[..., None]) -> Callable[..., None]:
    """--scheduler, --no-figures and --resume: how montecarlo and sweep run a study."""
    for option in reversed((
            _scheduler_option,
            click.option("--no-figures", is_flag=True, help="Skip the PNG figures."),
            click.option("--resume", is_flag=True, help="Continue an interrupted run of the "
                         "same study into the same --out from the chunks it finished."))):
        command = option(command)  # as if stacked in this order above it
    return command


@cli.command()
@click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("quadlab-montecarlo"), show_default=True, help="Output folder.")
@click.option("--samples", type=int, default=None, help="Override [study] samples.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=None,
              help="Override [study] seed.")
@_run_options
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
@_run_options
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
    from ..report.html import write_report

    click.echo(f"wrote {write_report(path)}")


def _compare_default_help() -> str:
    """The help of ``compare --controllers``: its default, every registered controller."""
    from ..controllers import REGISTRY

    names = [n if i.requires is None else f"{n} (when {i.requires} is installed)"
             for n, i in REGISTRY.items() if i.compared]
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
    from ..config.scenarios import load_scenarios
    from ..errors import ScenarioError
    from ..report.tables import format_compare_table
    from ..studies.compare import (
        CONTROLLERS,
        RETUNED,
        cases_from_scenarios,
        default_cases,
        run_comparison,
    )

    if controllers is None:
        from ..controllers import REGISTRY

        names = tuple(name for name, info in REGISTRY.items()
                      if info.available() and info.compared)
        for name, info in REGISTRY.items():
            if not info.available() and info.compared:  # said, not silently dropped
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
    from ..report.figures import plot_compare_case
    from ..report.html import building_report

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
