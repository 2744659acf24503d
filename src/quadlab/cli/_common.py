"""What every command of ``quadlab`` shares: the click group ``cli`` (quadlab's errors
turned into a message and their exit status), the user error ``_Fail``, ``load_vehicle``
and the checks of an output file.
"""

from __future__ import annotations

import os
import traceback
from pathlib import Path

import click

from .._extras import install_hint
from ..errors import (
    EXIT_INFRASTRUCTURE,
    EXIT_INTERNAL,
    QuadlabError,
)
from ..limits import ENV_MAX_MEMORY, parse_size
from ..vehicle import Vehicle, VehicleError

#: the install command of the reports' and the lab's packages, for the help texts
_LAB = install_hint("lab")


def load_vehicle(spec: str, overrides: tuple[str, ...] = ()) -> Vehicle:
    """Resolve ``--vehicle NAME|FILE`` and ``--set FIELD=VALUE`` into a Vehicle."""
    path = Path(spec)
    if spec.endswith(".toml") or path.exists():
        vehicle = Vehicle.from_toml(path)
    else:
        vehicle = Vehicle.preset(spec)
    if overrides:
        changes: dict[str, str] = {}
        fields = {f for f in Vehicle.field_names()}
        for item in overrides:
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise VehicleError(f"--set expects FIELD=VALUE, got {item!r}")
            if key not in fields:
                raise VehicleError(
                    f"--set: unknown vehicle field {key!r}; fields: {', '.join(sorted(fields))}",
                    key,
                )
            changes[key] = value.strip()
        data = {k: v for k, v in vehicle.to_dict().items()}
        for key, value in changes.items():
            try:
                data[key] = float(value)
            except ValueError:
                data[key] = value
        vehicle = Vehicle.from_mapping(data, origin="--set")
    return vehicle


class _Fail(click.ClickException):
    """A user error: message on stderr, exit status 2, no traceback."""

    exit_code = 2

    def show(self, file: object = None) -> None:
        click.echo(f"error: {self.format_message()}", err=True)


class _Group(click.Group):
    """The main group: quadlab's errors become a message and their exit status."""

    def invoke(self, ctx: click.Context) -> object:
        debug = bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except click.ClickException as exc:
            if debug and exc.__context__ is not None:  # the error a command turned into this
                traceback.print_exception(exc.__context__)
            raise
        except (click.exceptions.Exit, click.Abort):
            raise
        except QuadlabError as exc:
            if debug:
                traceback.print_exc()
            click.echo(f"error: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except MemoryError:
            if debug:
                traceback.print_exc()
            click.echo("error: out of memory (lower the run's size, or its limit: quadlab "
                       "--max-memory SIZE)", err=True)
            ctx.exit(EXIT_INFRASTRUCTURE)
        except Exception as exc:  # noqa: BLE001 - a bug: one line, not a traceback
            from ..outputs import write_error

            err = write_error(exc, "quadlab") if isinstance(exc, OSError) else None
            if err is not None:  # a full disk, a read-only file system: the machine's
                if debug:
                    traceback.print_exc()
                click.echo(f"error: {err}", err=True)
                ctx.exit(EXIT_INFRASTRUCTURE)
            if debug:
                raise
            click.echo(f"internal error: {type(exc).__name__}: {exc} (a bug in quadlab; "
                       "'quadlab --debug ...' shows the traceback)", err=True)
            ctx.exit(EXIT_INTERNAL)
        return None


def _max_memory(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
    if value is not None:
        try:
            os.environ[ENV_MAX_MEMORY] = repr(parse_size(value))
        except QuadlabError as exc:
            raise click.BadParameter(str(exc)) from None


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quadlab")
@click.option("--debug", is_flag=True, help="Show the traceback of an error.")
@click.option("--max-memory", callback=_max_memory, expose_value=False, metavar="SIZE",
              help="Memory limit of one run (e.g. 16G) [default: 4G, or QUADLAB_MAX_MEMORY].")
def cli(debug: bool) -> None:
    """quadlab: model, analyse and simulate quadrotors (thesis: Benigno, UFERSA 2015).

    Exit status: 0 success, 2 invalid input, 3 a run that did not succeed, 4 an output,
    scheduler or link that failed (quadlab docs reliability).
    """
    from .._jitcache import announce_compilation

    announce_compilation()  # one line on stderr if the engine compiles (no valid cache)


def _check_out_file(path: Path, option: str) -> None:
    """An OutputError (exit status 4) naming ``option`` unless ``path`` can be written: its
    folder exists or can be made, takes a new file, and ``path`` is not a folder.
    """
    import tempfile

    from ..errors import OutputError

    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.stem}.probe-"):
            pass
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"{option} {path}: cannot make its folder {path.parent} (a part of "
                          "that path is a file)") from None
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot write into {path.parent} "
                          f"({exc.strerror or exc})") from None
