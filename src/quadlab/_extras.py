"""Install commands for quadlab's optional parts (the extras of ``pyproject.toml``).

quadlab is installed from its source (``pip install .``) and no package index serves it, so a
message that names a missing optional part gives the extra's own packages, which pip installs
anywhere, and the extra's form for a source checkout.
"""

from __future__ import annotations

import functools
import re
from importlib import metadata


@functools.cache
def extra_requirements(extra: str) -> tuple[str, ...]:
    """The requirements of ``extra`` in the installed metadata (e.g. ``('plotly>=5.18',
    'dash>=2.14')``); empty when quadlab runs from a source tree that is not installed.
    """
    try:
        requires = metadata.requires("quadlab") or []
    except metadata.PackageNotFoundError:
        return ()
    pattern = re.compile(r"""extra\s*==\s*["']""" + re.escape(extra) + r"""["']""")
    return tuple(spec.strip().replace(" ", "") for spec, _, marker in
                 (req.partition(";") for req in requires) if pattern.search(marker))


def install_hint(extra: str) -> str:
    """``pip install 'plotly>=5.18' 'dash>=2.14'``, and the source checkout's form."""
    source = f"pip install '.[{extra}]' in quadlab's source folder"
    packages = " ".join(f"'{r}'" for r in extra_requirements(extra))
    return f"pip install {packages} (or {source})" if packages else source
