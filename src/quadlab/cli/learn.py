"""``quadlab train pid-nn``: the learning controllers trained."""

from __future__ import annotations

from pathlib import Path

import click

from ..outputs import atomic_path
from ._common import _check_out_file, _Fail, cli


@cli.group()
def train() -> None:
    """Train the learning controllers (quadlab docs pid-nn)."""


@train.command("pid-nn")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("pid_nn.npz"), show_default=True,
              help="Weights file (.npz, with the settings and seed inside).")
@click.option("--budget-s", type=click.FloatRange(min=0, min_open=True), default=360.0,
              show_default=True, help="Wall-clock budget, s.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seeds flights and search (>= 0).")
@click.option("--generations", type=click.IntRange(min=1), default=120, show_default=True,
              help="Most generations.")
@click.option("--population", type=click.IntRange(min=2), default=32, show_default=True,
              help="Candidates per generation (even).")
@click.option("--flights", type=click.IntRange(min=1), default=32, show_default=True,
              help="Randomised training flights.")
@click.option("--hidden", type=click.IntRange(1, 32), default=8, show_default=True,
              help="Hidden units per network.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=8.0,
              show_default=True, help="Length of each flight, s.")
def train_pidnn_command(out_file: Path, budget_s: float, seed: int, generations: int,
                        population: int, flights: int, hidden: int, duration: float) -> None:
    """Train pid-nn's networks (evolution strategy over compiled batches of randomised
    flights) and write their weights.

    The budget stops it after as many generations as fit on this machine; --generations 92
    --budget-s 3000 reproduces the shipped weights (quadlab docs pid-nn). --out is checked
    before the training. Ctrl+C (or SIGTERM) stops it and writes nothing: an interrupted
    training's weights are lost (exit status 130).
    """
    from ..controllers.pidnn import save_weights
    from ..learn.pidnn import TrainSettings, check_training_memory, train_pidnn

    if out_file.suffix != ".npz":
        raise _Fail(f"--out must name a .npz file, got {out_file}")
    try:
        settings = TrainSettings(seed=seed, generations=generations, population=population,
                                 flights=flights, hidden=hidden, duration=duration,
                                 budget_s=budget_s)
    except ValueError as exc:  # name the option: "budget_s must ..." -> "--budget-s: ..."
        field = str(exc).split(" ", 1)[0]
        raise _Fail(f"--{field.replace('_', '-')}: {exc}") from None
    check_training_memory(settings, "--duration (with --population and --flights)")
    _check_out_file(out_file, "--out")  # before minutes of training, not after
    click.echo(f"pid-nn: {settings.population} candidates x {settings.flights} flights per "
               f"generation, at most {settings.generations} generations or {budget_s:g} s")
    result = train_pidnn(settings, progress=lambda e: click.echo(
        f"  generation {int(e['generation']):3d}  J(mean) {e['objective']:.4f}  best "
        f"{e['best']:.4f}  ({e['elapsed_s']:.0f} s)"))
    click.echo(f"objective {result.objective:.4f} (the PID: {result.baseline_objective:.4f}); "
               f"RMS position error {result.rms_ratio:.3f} x the PID's on the training "
               f"flights; {len(result.history)} generations in {result.elapsed_s:.0f} s "
               f"(stopped by {result.stopped})")
    with atomic_path(out_file) as tmp:
        save_weights(tmp, result.params, result.provenance())
    click.echo(f"wrote {out_file}")
