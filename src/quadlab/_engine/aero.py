"""Compiled aerodynamic effects of the rotor layer: the ground effect.

Cheeseman and Bennett's image-rotor model (1955) of a rotor at height ``z`` above the
ground, radius ``R``: its thrust at the same speed is

    T / T_inf = 1 / (1 - (R / (4 z))^2)

which grows without bound as ``z -> R/4``. quadlab clamps ``R / (4 z)`` at
:data:`GE_RATIO_MAX` (``z <= R/2``: at most 4/3, also on the ground), where the model leaves
the range it was fitted to. ``docs/faults.md``.
"""

from __future__ import annotations

from numba import njit

#: the largest R / (4 z) used (z at least R / 2): a gain of at most 1 / (1 - 1/4) = 4/3
GE_RATIO_MAX = 0.5


@njit(cache=True, error_model="numpy", inline="always")
def ground_effect_gain(height, radius):
    """``T / T_inf`` of a rotor of ``radius`` (m) at ``height`` (m) above the ground
    (Cheeseman-Bennett, clamped: see the module).
    """
    if height <= 0.0:
        ratio = GE_RATIO_MAX
    else:
        ratio = min(radius / (4.0 * height), GE_RATIO_MAX)
    return 1.0 / (1.0 - ratio * ratio)
