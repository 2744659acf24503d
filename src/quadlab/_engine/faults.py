"""The compiled rotor faults: the one law (described in :mod:`quadlab.faults`, whose
``effectiveness_at`` calls :func:`fault_state`).

A lane's faults are packed in its actuator row (:func:`.layout.pack_faults`): ``A_NFAULT``
faults from ``A_FAULT``, ``FT_N`` entries each. :func:`fault_state` writes each rotor's
effectiveness and stuck flag at a time into rows of the group's lane work array, which
:func:`.loop.group_interval` reads at every physics step.
"""

from __future__ import annotations

from numba import njit

from .layout import A_FAULT, A_NFAULT, FT_EFF, FT_N, FT_ROTOR, FT_STUCK, FT_TIME


@njit(cache=True, error_model="numpy", inline="always")
def fault_state(act, ln, t, LW, r_eff, r_stuck, r_start):
    """The rotors' effectiveness (rows ``r_eff .. r_eff + 3`` of ``LW``, column ``ln``) and
    stuck flags (1/0, rows ``r_stuck ..``) of lane ``ln`` at time ``t`` from its packed
    faults: the fault started last on a rotor sets its effectiveness (equal starts: the later
    one), stuck from the first stuck fault on. Rows ``r_start ..`` are scratch (the start
    time of the fault in force).
    """
    for r in range(4):
        LW[r_eff + r, ln] = 1.0
        LW[r_stuck + r, ln] = 0.0
        LW[r_start + r, ln] = -1.0
    for j in range(int(act[ln, A_NFAULT])):
        o = A_FAULT + j * FT_N
        t0 = act[ln, o + FT_TIME]
        if t + 1e-9 >= t0:
            r = int(act[ln, o + FT_ROTOR])
            if t0 >= LW[r_start + r, ln]:
                LW[r_eff + r, ln] = act[ln, o + FT_EFF]
                LW[r_start + r, ln] = t0
            if act[ln, o + FT_STUCK] == 1.0:
                LW[r_stuck + r, ln] = 1.0
