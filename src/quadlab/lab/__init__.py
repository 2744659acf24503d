"""``quadlab lab``: an interactive PID lab in the browser (Dash), or inline in Jupyter.

Needs the ``lab`` extra (Dash and Plotly: ``pip install plotly dash``), imported on
first use; the rest of quadlab never imports it::

    from quadlab.lab import create_app, show
    app = create_app("thesis", "z-step")     # a dash.Dash; app.run(port=8050) serves it
    show("thesis", "roll-step")              # in a notebook: the lab inline, below the cell

The lab's work (fields to gains, the flight, the figures, the metrics, the optimisation
jobs) is in :mod:`quadlab.lab.compute`, without Dash; :mod:`quadlab.lab.app` is the page
and its callbacks. See ``docs/lab.md``.
"""

from __future__ import annotations

import errno
import logging
import socket
import threading
import webbrowser
from collections.abc import Callable
from typing import Any

from .._extras import install_hint
from ..errors import InfrastructureError, InputError

__all__ = ["create_app", "show", "serve", "parse_port", "require_dash", "LabDependencyError",
           "INSTALL_HINT"]

INSTALL_HINT = f"install it with: {install_hint('lab')}"


class LabDependencyError(InputError):
    """The ``lab`` extra (Dash, Plotly) is not installed; exit status 2."""


def require_dash() -> None:
    """Raise :class:`LabDependencyError` (naming the extra) unless Dash and Plotly import."""
    try:
        import dash  # noqa: F401
        import plotly  # noqa: F401
    except ImportError as exc:
        raise LabDependencyError(f"quadlab lab needs Dash and Plotly ({exc.name or exc} is "
                                 f"missing): {INSTALL_HINT}") from None


def create_app(scenario: str | None = None, experiment: str | None = None) -> Any:
    """The lab's Dash app for one experiment (see :func:`quadlab.lab.app.create_app`)."""
    require_dash()
    from .app import create_app as _create

    return _create(scenario, experiment)


def show(scenario: str | None = None, experiment: str | None = None, *,
         port: int = 8050, height: int = 1400, mode: str = "inline") -> Any:
    """Show the lab in a Jupyter notebook, below the cell (Dash's ``jupyter_mode``).

    Parameters
    ----------
    scenario, experiment : str, optional
        As for :func:`create_app` (default: the thesis's z step).
    port : int
        The local port of the app's server (127.0.0.1).
    height : int
        Height of the inline frame, px.
    mode : str
        Dash's ``jupyter_mode``: "inline" (default), "jupyterlab", "tab" or "external".

    Returns
    -------
    dash.Dash
        The app (outside a notebook Dash serves it until interrupted).
    """
    app = create_app(scenario, experiment)
    app.run(jupyter_mode=mode, jupyter_height=height, host="127.0.0.1", port=port,
            debug=False)
    return app


def _check_port(host: str, port: int) -> None:
    """Fail early, naming --port, when the address cannot be bound."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise InfrastructureError(f"--port {port}: the port is in use on {host}; "
                                          "choose another with --port N") from None
            raise InfrastructureError(f"--host {host} --port {port}: cannot listen there: "
                                      f"{exc.strerror or exc}") from None


def parse_port(port: int | str) -> int:
    """The port of ``--port`` as a number, or an :class:`~quadlab.errors.InputError`
    (exit 2) naming ``--port`` and the range.
    """
    try:
        value = int(port.strip()) if isinstance(port, str) else port
    except ValueError:
        value = None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 < value < 65536:
        shown = repr(port)[:40]
        raise InputError(f"--port: a port number 1-65535, got {shown} (for example "
                         "--port 8051)")
    return value


def serve(scenario: str | None = None, experiment: str | None = None, *,
          host: str = "127.0.0.1", port: int | str = 8050, open_browser: bool = True,
          echo: Callable[[str], Any] = print) -> None:
    """Serve the lab on ``host:port`` until interrupted (the ``quadlab lab`` command).

    Prints the URL with ``echo`` and opens it in the default browser unless
    ``open_browser`` is false.

    Raises
    ------
    LabDependencyError
        Without the ``lab`` extra.
    quadlab.errors.InputError
        For a scenario or experiment the lab cannot show, or a bad port.
    quadlab.errors.InfrastructureError
        When the address cannot be bound (a port in use).
    """
    port = parse_port(port)
    app = create_app(scenario, experiment)
    _check_port(host, port)
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    shown = f"[{shown}]" if ":" in shown and not shown.startswith("[") else shown
    url = f"http://{shown}:{port}/"
    echo(f"quadlab lab: {app.quadlab_spec.description}")
    echo(f"serving on {url} (Ctrl+C stops it)")
    if open_browser:
        threading.Timer(0.8, webbrowser.open, args=(url,)).start()
    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # not a line per request
    app.run(host=host, port=port, debug=False)
