"""Studies over many runs: Monte Carlo and sweeps (the study file's ``schema``, its
``members``, ``run`` in process or on Dask, ``results``), and the ``compare`` of
controllers on the same cases.
"""

from ..errors import StudyError
from .results import StudyResult
from .run import run_study
from .schema import Distribution, Grid, Study, load_study

__all__ = ["Distribution", "Grid", "Study", "StudyError", "StudyResult", "load_study",
           "run_study"]
