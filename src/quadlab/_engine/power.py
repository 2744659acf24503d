"""The compiled battery (the model and its closed forms: :mod:`quadlab.battery`).

A lane's battery sits in its actuator row (:func:`.layout.pack_battery`), with its state: the
charge drawn ``A_BAT_Q`` and the last terminal voltage ``A_BAT_V``, updated in place.
"""

from __future__ import annotations

import math

from numba import njit

from .layout import (
    A_BAT_AUX,
    A_BAT_C,
    A_BAT_D,
    A_BAT_E0,
    A_BAT_E1,
    A_BAT_ETA,
    A_BAT_Q,
    A_BAT_R,
    A_BAT_S0,
    A_BAT_V,
    A_BAT_VCUT,
    A_BAT_W2MAX,
    A_W2MAX,
    BATTERY,
    BATTERY_CUTOFF,
    BATTERY_POWER,
    OK,
)


@njit(cache=True, error_model="numpy", inline="always")
def pack_current(E, R, P):
    """The current (A) that gives the power ``P`` (W) from a source ``E`` (V) behind ``R``
    (ohm): the smaller root of ``R I^2 - E I + P = 0``; NaN when it cannot (``E^2 < 4 R P``).
    """
    if R == 0.0:
        return P / E
    disc = E * E - 4.0 * R * P
    if disc < 0.0:
        return math.nan
    return 2.0 * P / (E + math.sqrt(disc))  # (E - sqrt(disc)) / (2 R), without cancellation


@njit(cache=True, error_model="numpy", inline="always")
def battery_step(act, ln, current, dt):
    """One step ``dt`` of lane ``ln``'s battery at ``current`` (A): the charge drawn grows by
    ``current dt``, the terminal voltage is ``E(s) - I R``, the rotors' squared limit becomes
    ``w_max^2 (V / V_full)^2``. Returns BATTERY when its charge is out, BATTERY_CUTOFF
    when the voltage is under the cutoff, BATTERY_POWER when it cannot give the power (a
    NaN current), else OK.
    """
    if not math.isfinite(current):
        return BATTERY_POWER
    q = act[ln, A_BAT_Q] + current * dt
    act[ln, A_BAT_Q] = q
    s = act[ln, A_BAT_S0] - q / act[ln, A_BAT_C]
    e0, e1 = act[ln, A_BAT_E0], act[ln, A_BAT_E1]
    v = e0 + (e1 - e0) * s - current * act[ln, A_BAT_R]
    act[ln, A_BAT_V] = v
    if s <= 0.0:
        return BATTERY
    if v < act[ln, A_BAT_VCUT]:
        return BATTERY_CUTOFF
    ratio = v / e1
    act[ln, A_W2MAX] = act[ln, A_BAT_W2MAX] * ratio * ratio
    return OK


@njit(cache=True, error_model="numpy", inline="always")
def rotor_current(act, ln, w_state):
    """The pack's current (A) for lane ``ln``'s rotor speeds: electrical power ``sum_k d
    |w_k|^3 / efficiency + avionics`` from the open-circuit voltage of its charge.
    """
    p = 0.0
    for r in range(4):
        w = abs(w_state[ln, r])
        p += w * w * w
    p = p * act[ln, A_BAT_D] / act[ln, A_BAT_ETA] + act[ln, A_BAT_AUX]
    s = act[ln, A_BAT_S0] - act[ln, A_BAT_Q] / act[ln, A_BAT_C]
    e0, e1 = act[ln, A_BAT_E0], act[ln, A_BAT_E1]
    return pack_current(e0 + (e1 - e0) * s, act[ln, A_BAT_R], p)
