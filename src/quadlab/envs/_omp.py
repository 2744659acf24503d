"""The process-wide ``OMP_WAIT_POLICY`` default of :mod:`quadlab.envs` (docs/envs.md,
"Throughput").

The vector environment enters the engine's parallel region once per control period (a few
ms) and returns to Python in between. OpenMP's default lets its idle threads spin for a
while after a region; they then compete with the Python thread for the cores, which cost
2.5-6x in env-steps/s on a loaded 2-core machine (``benchmarks/bench_envs.py``, which prints
the setting it ran with). So, unless the variable is already set, importing
:mod:`quadlab.envs` sets ``OMP_WAIT_POLICY=PASSIVE``: idle threads sleep at once. It is a
process-wide setting: it applies to every OpenMP runtime the process starts afterwards
(numba's ``omp`` threading layer, and any other library that starts OpenMP later), and only
if OpenMP has not started yet. An explicit setting wins: ``OMP_WAIT_POLICY=ACTIVE`` in the
environment, or ``os.environ["OMP_WAIT_POLICY"] = "ACTIVE"`` before the import, is kept.
"""

from __future__ import annotations

import os

#: ``"environment"`` if ``OMP_WAIT_POLICY`` was set before the import, else ``"quadlab.envs"``.
SOURCE = "environment" if "OMP_WAIT_POLICY" in os.environ else "quadlab.envs"
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
