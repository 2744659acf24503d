"""The compiled rotor layer: squared speeds from U through the inverse mixer, clipped to the
rotors' limits. The law is written here once: :meth:`quadlab.mixer.Mixer.rotor_speeds` (one
command from Python) calls :func:`rotor_command_core`, the compiled loops call it or
:func:`rotor_command_at`.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, error_model="numpy", _nrt=False)
def rotor_command_at(U, MINV, ln, w2_min, w2_max, W, SAT, clip=True):
    """Rotor speeds for the command ``U[ln]`` (``w^2 = MINV[ln] U[ln]``), rotor by rotor.

    Writes the speeds (rad/s) into ``W[ln]`` and 1/0 flags into ``SAT[ln]`` (1 where the
    squared speed fell outside ``[w2_min, w2_max]``); returns the number of such rotors.
    With ``clip=False`` the speeds are the ones the command needs (only a negative square
    is floored at 0), and ``SAT`` still marks the limit violations. The arrays are
    indexed in place (the compiled loop makes no views).
    """
    n_sat = 0
    for k in range(4):
        w2 = (MINV[ln, k, 0] * U[ln, 0] + MINV[ln, k, 1] * U[ln, 1] + MINV[ln, k, 2] * U[ln, 2]
              + MINV[ln, k, 3] * U[ln, 3])
        s = 0
        if w2 < w2_min:
            s = 1
            if clip:
                w2 = w2_min
        elif w2 > w2_max:
            s = 1
            if clip:
                w2 = w2_max
        if w2 < 0.0:
            w2 = 0.0
        SAT[ln, k] = s
        n_sat += s
        W[ln, k] = math.sqrt(w2)
    return n_sat


@njit(cache=True, error_model="numpy")
def rotor_command_core(u, Minv, w2_min, w2_max, w_out, sat, clip=True):
    """:func:`rotor_command_at` for one vehicle (1-D ``u``, ``w_out``, ``sat``)."""
    return rotor_command_at(u.reshape((1, 4)), Minv.reshape((1, 4, 4)), 0, w2_min, w2_max,
                            w_out.reshape((1, 4)), sat.reshape((1, 4)), clip)
