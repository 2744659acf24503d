"""``python -m quadlab.cli``: the ``quadlab`` command (:func:`quadlab.cli.main`)."""

import sys

from . import main

sys.exit(main())
