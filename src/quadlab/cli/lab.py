"""``quadlab lab``: the interactive PID lab in the browser."""

from __future__ import annotations

import click

from ._common import cli


@cli.command()
@click.argument("scenario", required=False, default="thesis")
@click.option("--experiment", default=None,
              help="The experiment of SCENARIO to fly [default: its first, z-step].")
@click.option("--port", default="8050", show_default=True, metavar="PORT",  # serve checks it
              help="Port of the local web server (1-65535).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on (127.0.0.1: this machine only).")
@click.option("--no-browser", is_flag=True, help="Print the URL without opening a browser.")
def lab(scenario: str, experiment: str | None, port: str, host: str, no_browser: bool) -> None:
    """An interactive PID lab in the browser: gains, response, metrics, Bode, tuning.

    Needs Dash and Plotly (the 'lab' extra; without them the message says how to install
    them).
    """
    from ..lab import serve

    serve(scenario, experiment, host=host, port=port, open_browser=not no_browser,
          echo=click.echo)
