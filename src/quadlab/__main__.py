"""``python -m quadlab``: the ``quadlab`` command (:func:`quadlab.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
