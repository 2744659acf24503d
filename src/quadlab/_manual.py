"""The manual (``docs/*.md``) where an installed quadlab can read it: ``quadlab docs``.

The wheel carries the pages in ``quadlab/docs/`` (``setup.py`` copies them at build time);
a source checkout or an editable install reads the repository's ``docs/`` folder.
"""

from __future__ import annotations

from pathlib import Path

from .errors import InputError

_PACKAGE = Path(__file__).resolve().parent
#: where the pages are looked for, in order: the installed copy, then the source tree's
PLACES = (_PACKAGE / "docs", _PACKAGE.parents[1] / "docs")


def folder() -> Path | None:
    """The folder the pages are read from, or None if quadlab has none."""
    return next((p for p in PLACES if (p / "conventions.md").is_file()), None)


def pages() -> dict[str, Path]:
    """``{topic: file}`` of every page (topic: the file name without ``.md``)."""
    where = folder()
    return {p.stem: p for p in sorted(where.glob("*.md"))} if where else {}


def title(path: Path) -> str:
    """The page's first heading."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return path.stem


def page(topic: str) -> str:
    """The text of the page ``topic`` (``reliability`` or ``reliability.md``)."""
    found = pages()
    name = topic.removesuffix(".md").removeprefix("docs/")
    if name not in found:
        raise InputError(f"no page {topic!r} in quadlab's manual; the pages: "
                         f"{', '.join(found) or 'none (this installation has no docs)'}")
    return found[name].read_text(encoding="utf-8")
