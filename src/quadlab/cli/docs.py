"""``quadlab docs``: the manual installed with quadlab."""

from __future__ import annotations

import click

from ..errors import QuadlabError
from ._common import _Fail, cli


@cli.command("docs")
@click.argument("topic", required=False, default=None)
def docs_command(topic: str | None) -> None:
    """Read quadlab's manual: without TOPIC, list its pages; with one, print it.

    The pages are the manual of quadlab's source, installed with it (e.g. quadlab docs
    reliability: the exit statuses and limits).
    """
    from .. import _manual

    if topic is None:
        found = _manual.pages()
        if not found:
            raise _Fail("this installation of quadlab has no manual pages")
        click.echo(f"quadlab's manual ({_manual.folder()}); read a page with quadlab docs TOPIC:")
        for name, path in found.items():
            click.echo(f"  {name:<16} {_manual.title(path)}")
        return
    try:
        click.echo(_manual.page(topic), nl=False)
    except QuadlabError as exc:
        raise click.BadParameter(str(exc), param_hint="TOPIC") from None
