"""Rotor faults: a rotor that loses part or all of its effectiveness, or sticks at its speed.

A :class:`RotorFault` acts in the rotor layer (``docs/faults.md``). From its ``time`` on,
rotor ``k``'s thrust ``b w_k^2`` and drag torque ``d w_k^2`` are both scaled by its
``effectiveness`` ``e`` (0: the rotor is lost, 1: healthy): the input the model sees is

    U = M diag(e_1, e_2, e_3, e_4) w^2

with ``M`` the mixer (:func:`quadlab.mixer.mixing_matrix`) and ``w`` the rotor speeds,
while the controller still commands through the healthy mixer (it does not know). A
``stuck`` rotor keeps the speed it had at ``time``, whatever it is commanded. Several
faults may hit one rotor (the latest one started sets its effectiveness; stuck from the
first stuck fault on).

The faults need per-rotor thrusts: a run with ``actuators = "ideal"`` and a rotor fault flies
the rotor layer with ideal motors (no lag), its speeds clipped to ``[w_min, w_max]``
(:func:`quadlab._engine.layout.pack_faults`). The compiled engine applies them at every
physics step (:func:`quadlab._engine.loop.group_interval`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .errors import InputError

__all__ = ["MAX_FAULTS", "RotorFault", "check_faults", "effectiveness_at", "fault_note"]

#: At most this many rotor faults in one run (the engine's packed slots).
MAX_FAULTS = 4


@dataclass(frozen=True)
class RotorFault:
    """One rotor fault.

    Attributes
    ----------
    rotor : int
        The rotor, 1..4 (``docs/conventions.md``, motor numbering).
    time : float
        When it starts, s (>= 0).
    effectiveness : float or None
        Its thrust and drag torque are scaled by this from ``time`` on, in [0, 1] (0: lost).
        None: 1.0 for a ``stuck`` rotor (it keeps its thrust), else 0.0 (lost).
    stuck : bool
        The rotor keeps the speed it had at ``time``.
    """

    rotor: int
    time: float
    effectiveness: float | None = None
    stuck: bool = False

    def __post_init__(self) -> None:
        r = self.rotor
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= 4:
            raise InputError(f"rotor fault 'rotor' must be 1, 2, 3 or 4, got {r!r}")
        t = self.time
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) \
                or t < 0:
            raise InputError(f"rotor fault 'time' must be a finite number >= 0 s, got {t!r}")
        object.__setattr__(self, "time", float(t))
        if not isinstance(self.stuck, bool):
            raise InputError(f"rotor fault 'stuck' must be true or false, got {self.stuck!r}")
        e = self.effectiveness
        if e is None:
            e = 1.0 if self.stuck else 0.0
        if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0.0 <= e <= 1.0:
            raise InputError(f"rotor fault 'effectiveness' must be a number in [0, 1], got {e!r}")
        object.__setattr__(self, "effectiveness", float(e))

    @property
    def gain(self) -> float:
        """The effectiveness as a float (never None after construction)."""
        return float(self.effectiveness if self.effectiveness is not None else 0.0)

    def describe(self) -> str:
        """``rotor 1 fell to 50 %`` / ``rotor 1 stuck`` (the words of the outcome)."""
        what = f"rotor {self.rotor}"
        if self.stuck:
            what += " stuck" + ("" if self.gain == 1.0 else f" at {100 * self.gain:.0f} %")
            return what
        return f"{what} fell to {100 * self.gain:.0f} %"


def check_faults(faults: Any) -> tuple[RotorFault, ...]:
    """A checked tuple of rotor faults (at most :data:`MAX_FAULTS`)."""
    if isinstance(faults, RotorFault):
        faults = (faults,)
    if not isinstance(faults, Sequence) or isinstance(faults, str):
        raise InputError(f"rotor_faults must be a sequence of quadlab.RotorFault, got "
                         f"{type(faults).__name__}")
    out = tuple(faults)
    for f in out:
        if not isinstance(f, RotorFault):
            raise InputError(f"rotor_faults entries must be quadlab.RotorFault, got "
                             f"{type(f).__name__}")
    if len(out) > MAX_FAULTS:
        raise InputError(f"at most {MAX_FAULTS} rotor faults in a run, got {len(out)}")
    return out


def effectiveness_at(faults: Sequence[RotorFault], t: float) -> tuple[float, ...]:
    """The effectiveness of rotors 1..4 at time ``t``: the engine's own law
    (:func:`quadlab._engine.faults.fault_state` on the packed faults; the fault started last
    on a rotor sets it; faults that start together: the later in the list).
    """
    import numpy as np

    from ._engine.faults import fault_state
    from ._engine.layout import N_ACT, pack_faults

    act = pack_faults(np.zeros(N_ACT), list(faults))[None, :]
    work = np.zeros((12, 1))
    fault_state(act, 0, float(t), work, 0, 4, 8)
    return tuple(float(e) for e in work[0:4, 0])


def fault_note(faults: Sequence[RotorFault], t_stop: float) -> str:
    """``1.2 s after rotor 1 fell to 0 %``: the last fault started before ``t_stop`` (empty if
    none had).
    """
    started = [f for f in faults if f.time <= t_stop + 1e-9]
    if not started:
        return ""
    last = max(started, key=lambda f: f.time)
    return f"{t_stop - last.time:.3g} s after {last.describe()}"
