"""The battery: a pack whose voltage sags with its current and its charge, and limits the rotors.

Model (``docs/faults.md``; compiled in :func:`quadlab._engine.power.battery_step`, the one
law, which this module's closed forms check):

* ``cells`` in series, capacity ``C = capacity_mAh * 3.6`` coulombs, internal resistance
  ``R`` (ohm, the pack's);
* open-circuit voltage linear in the state of charge ``s = s0 - Q / C`` (``Q`` the charge
  drawn): ``E(s) = cells * (v_empty + (v_full - v_empty) s)``;
* electrical power ``P = sum_k d w_k^3 / efficiency`` (the rotors' aerodynamic power, drag
  torque times speed, over the motors' and ESCs' efficiency) plus ``avionics_w``; the
  current solves ``P = (E - I R) I``: ``I = (E - sqrt(E^2 - 4 R P)) / (2 R)``;
* terminal voltage ``V = E - I R`` (the sag); ``dQ/dt = I`` (one explicit step per
  physics step);
* the rotors' reachable speed scales with it: ``w_max * V / V_full`` (``V_full =
  cells * v_full``), applied from the next control instant;
* the flight ends "battery empty" when ``s <= 0``, when ``V`` falls under ``cells *
  v_cutoff`` or when the pack cannot give the power (``E^2 < 4 R P``).

A run with a battery flies the rotor layer (as rotor faults: with "ideal" actuators, ideal
motors clipped to their limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import InputError

__all__ = ["Battery"]


@dataclass(frozen=True)
class Battery:
    """A battery pack (``[battery]`` of a scenario).

    Attributes
    ----------
    cells : int
        Cells in series.
    capacity_mAh : float
        Capacity, mAh.
    internal_resistance : float
        The pack's internal resistance, ohm.
    v_full, v_empty, v_cutoff : float
        Per cell: open-circuit voltage full and empty (V), and the terminal voltage under
        which the flight ends.
    efficiency : float
        Motors and ESCs, in (0, 1]: electrical power = aerodynamic power / efficiency.
    avionics_w : float
        Power of everything else, W.
    initial_charge : float
        State of charge at the start, in (0, 1].
    """

    cells: int = 3
    capacity_mAh: float = 2200.0
    internal_resistance: float = 0.03
    v_full: float = 4.2
    v_empty: float = 3.3
    v_cutoff: float = 3.0
    efficiency: float = 0.7
    avionics_w: float = 0.0
    initial_charge: float = 1.0

    def __post_init__(self) -> None:
        c = self.cells
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 100:
            raise InputError(f"battery 'cells' must be a whole number 1..100, got {c!r}")
        checks = (("capacity_mAh", 0.0, False), ("internal_resistance", 0.0, True),
                  ("v_full", 0.0, False), ("v_empty", 0.0, False), ("v_cutoff", 0.0, True),
                  ("efficiency", 0.0, False), ("avionics_w", 0.0, True),
                  ("initial_charge", 0.0, False))
        for name, low, inclusive in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not (v >= low if inclusive else v > low):
                raise InputError(f"battery '{name}' must be a finite number "
                                 f"{'>=' if inclusive else '>'} {low:g}, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not self.v_empty < self.v_full:
            raise InputError(f"battery 'v_empty' ({self.v_empty:g} V) must be below 'v_full' "
                             f"({self.v_full:g} V)")
        if self.efficiency > 1.0 or self.initial_charge > 1.0:
            raise InputError("battery 'efficiency' and 'initial_charge' must be at most 1")

    @property
    def coulombs(self) -> float:
        """Capacity, C."""
        return self.capacity_mAh * 3.6

    @property
    def v_full_pack(self) -> float:
        """The pack's full open-circuit voltage, V."""
        return self.cells * self.v_full

    def open_circuit(self, charge: float) -> float:
        """The pack's open-circuit voltage at a state of charge (0..1), V."""
        return self.cells * (self.v_empty + (self.v_full - self.v_empty) * charge)

    def constant_current(self, current: float, t: float) -> tuple[float, float]:
        """Closed form of a discharge at constant ``current`` (A): ``(state of charge,
        terminal voltage)`` at time ``t`` (s).
        """
        s = self.initial_charge - current * t / self.coulombs
        return s, self.open_circuit(s) - current * self.internal_resistance

    def time_to_empty_at_current(self, current: float) -> float:
        """Constant-current endurance (s): ``initial_charge * C / I`` when the charge runs
        out first, or when the terminal voltage falls to the cutoff.
        """
        s_cut = ((self.v_cutoff * self.cells + current * self.internal_resistance)
                 / self.cells - self.v_empty) / (self.v_full - self.v_empty)
        s_end = max(0.0, s_cut)
        return max(0.0, (self.initial_charge - s_end) * self.coulombs / current)

    def endurance(self, power: float) -> float:
        """Endurance (s) at a constant electrical power ``power`` (W), in closed form:
        with ``E`` falling linearly in the charge (``dE/dQ = -k``) and ``I(E) = (E -
        sqrt(E^2 - a^2)) / (2 R)``, ``a^2 = 4 R P``: ``t = (F(E0) - F(E1)) / (2 P k)``,
        ``F(E) = E^2/2 + (E s - a^2 ln(E + s)) / 2``, ``s = sqrt(E^2 - a^2)``, down to the
        larger of ``E`` empty and the cutoff's ``E1 = Vc + R P / Vc``.
        """
        if power <= 0:
            return math.inf
        R, P = self.internal_resistance, power
        k = self.cells * (self.v_full - self.v_empty) / self.coulombs
        e0 = self.open_circuit(self.initial_charge)
        vc = self.cells * self.v_cutoff
        e1 = self.open_circuit(0.0)
        if vc > 0:
            e1 = max(e1, vc + R * P / vc)
        a2 = 4.0 * R * P
        if e0 * e0 < a2 or e0 <= e1:
            return 0.0

        def F(E: float) -> float:  # noqa: N802 (the antiderivative's name)
            s = math.sqrt(max(E * E - a2, 0.0))
            return 0.5 * E * E + 0.5 * (E * s - (a2 * math.log(E + s) if a2 > 0 else 0.0))

        return (F(e0) - F(e1)) / (2.0 * P * k)

    def hover_power(self, vehicle: Any) -> float:
        """Electrical power of a hover, W: four rotors at ``w_h = sqrt(m g / (4 b))``,
        ``4 d w_h^3 / efficiency + avionics_w``.
        """
        w_h = math.sqrt(vehicle.m * vehicle.g / (4.0 * vehicle.b))
        return 4.0 * vehicle.d * w_h**3 / self.efficiency + self.avionics_w

    def hover_summary(self, vehicle: Any) -> str:
        """``battery 3S 2200 mAh: hover endurance ...`` (what ``quadlab simulate`` prints)."""
        p = self.hover_power(vehicle)
        t = self.endurance(p)
        e0 = self.open_circuit(self.initial_charge)
        R = self.internal_resistance
        i0 = p / e0 if R == 0 else (e0 - math.sqrt(max(e0 * e0 - 4 * R * p, 0.0))) / (2 * R)
        span = f"{t / 60:.3g} min" if t < 3600 * 48 else f"{t / 3600:.4g} h"
        return (f"battery {self.cells}S {self.capacity_mAh:g} mAh: hover endurance {span} "
                f"at {p:.3g} W (start: {i0:.3g} A, {e0 - i0 * R:.4g} V under load; closed "
                "form, docs/faults.md)")
