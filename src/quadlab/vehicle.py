"""Vehicle parameters: a frozen dataclass in SI units, loaded from TOML.

The thesis's vehicle (Table 4.1) ships as the preset ``"benigno2015"``::

    >>> from quadlab import Vehicle
    >>> v = Vehicle.preset("benigno2015")
    >>> v.m, v.l, v.Ixx
    (1.2, 0.31, 0.0098)

Every field is validated when the object is made, so ``dataclasses.replace``
checks its result too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .config.toml import parse_toml, read_toml
from .errors import VehicleError
from .units import UnitError, parse_quantity

__all__ = ["Vehicle", "VehicleError", "LAYOUTS"]

#: Rotor layouts the mixer knows: "+" (the thesis's, arms along the body axes) and "x".
LAYOUTS = ("+", "x")

#: Upper ends of the physical ranges (SI; the lower ends are > 0 or >= 0, see the
#: checks): far beyond any multirotor, they keep the model's arithmetic finite.
#: Documented in docs/reliability.md.
UPPER_LIMITS = {"m": 1e4, "l": 100.0, "Ixx": 1e5, "Iyy": 1e5, "Izz": 1e5, "g": 1e3,
                "b": 1e3, "d": 1e3, "Jr": 1e3, "w_min": 1e6, "w_max": 1e6, "motor_tau": 60.0}


def _q(unit: str, dimension: str, doc: str, default: Any = dataclasses.MISSING) -> Any:
    """Make a dataclass field that carries its unit, dimension and meaning."""
    meta = {"unit": unit, "dimension": dimension, "doc": doc}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of a quadrotor, SI units.

    The body frame is FLU (x forward, y left, z up) with its origin at the centre
    of mass; the principal axes of inertia are the body axes (a diagonal inertia
    tensor, thesis eq. 3.25). See ``docs/conventions.md``.

    Attributes
    ----------
    m : float
        Total mass, kg.
    l : float
        Arm length: distance from the centre of mass to each rotor axis, m.
    Ixx, Iyy, Izz : float
        Principal moments of inertia about body x, y, z, kg m^2.
    g : float
        Gravitational acceleration, m/s^2 (9.81 unless a file says otherwise).
    b : float
        Rotor thrust factor: thrust of one rotor = b w^2, N s^2 (w in rad/s).
    d : float
        Rotor drag factor: reaction torque of one rotor = d w^2, N m s^2.
    Jr : float
        Inertia of one rotor (motor and propeller) about its spin axis, kg m^2.
    w_min, w_max : float
        Rotor speed limits, rad/s.
    motor_tau : float
        Time constant of the first-order motor lag, s (0 means ideal motors).
    layout : str
        Rotor layout for the mixer: "+" (thesis) or "x".
    name : str
        A label (preset name or file stem); not a physical quantity.
    source : str
        Where the numbers come from.
    """

    m: float = _q("kg", "mass", "total mass")
    l: float = _q("m", "length", "arm length, centre of mass to rotor axis")  # noqa: E741
    Ixx: float = _q("kg m^2", "inertia", "moment of inertia about body x")
    Iyy: float = _q("kg m^2", "inertia", "moment of inertia about body y")
    Izz: float = _q("kg m^2", "inertia", "moment of inertia about body z")
    g: float = _q("m/s^2", "acceleration", "gravitational acceleration", 9.81)
    b: float = _q("N s^2", "thrust_factor", "rotor thrust factor (T = b w^2)", 1e-5)
    d: float = _q("N m s^2", "drag_factor", "rotor drag factor (Q = d w^2)", 1e-7)
    Jr: float = _q("kg m^2", "inertia", "rotor inertia about its spin axis", 0.0)
    w_min: float = _q("rad/s", "angular_speed", "minimum rotor speed", 0.0)
    w_max: float = _q("rad/s", "angular_speed", "maximum rotor speed", math.inf)
    motor_tau: float = _q("s", "time", "first-order motor time constant (0: ideal)", 0.0)
    layout: str = field(default="+", metadata={"doc": "rotor layout: '+' or 'x'"})
    name: str = field(default="custom", metadata={"doc": "label"})
    source: str = field(default="", metadata={"doc": "where the numbers come from"})

    # ------------------------------------------------------------------ checks
    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if "unit" not in f.metadata:
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise VehicleError(
                    f"Vehicle field '{f.name}' ({f.metadata['doc']}, {f.metadata['unit']}) "
                    f"must be a number, got {value!r}",
                    f.name,
                )
            if math.isnan(value) or (math.isinf(value) and f.name != "w_max"):
                raise VehicleError(
                    f"Vehicle field '{f.name}' ({f.metadata['doc']}, {f.metadata['unit']}) "
                    f"must be finite, got {value!r}",
                    f.name,
                )
            object.__setattr__(self, f.name, float(value))
        for name in ("m", "l", "Ixx", "Iyy", "Izz", "g", "b", "d"):
            value = getattr(self, name)
            if value <= 0.0:
                meta = self.__dataclass_fields__[name].metadata
                raise VehicleError(
                    f"Vehicle field '{name}' ({meta['doc']}, {meta['unit']}) must be > 0, "
                    f"got {value!r}",
                    name,
                )
        for name in ("Jr", "w_min", "motor_tau"):
            if getattr(self, name) < 0.0:
                meta = self.__dataclass_fields__[name].metadata
                raise VehicleError(
                    f"Vehicle field '{name}' ({meta['doc']}, {meta['unit']}) must be >= 0, "
                    f"got {getattr(self, name)!r}",
                    name,
                )
        for name, top in UPPER_LIMITS.items():
            value = getattr(self, name)
            if value > top and not (name == "w_max" and math.isinf(value)):
                meta = self.__dataclass_fields__[name].metadata
                raise VehicleError(
                    f"Vehicle field '{name}' ({meta['doc']}, {meta['unit']}) must be <= "
                    f"{top:g}, got {value!r}" + (" (or inf: no limit)" if name == "w_max" else ""),
                    name,
                )
        for name in ("name", "source", "layout"):
            if not isinstance(getattr(self, name), str):
                raise VehicleError(f"Vehicle field '{name}' must be a string, got "
                                   f"{getattr(self, name)!r}", name)
        if not self.w_max > self.w_min:
            raise VehicleError(
                f"Vehicle field 'w_max' ({self.w_max} rad/s) must be greater than "
                f"'w_min' ({self.w_min} rad/s)",
                "w_max",
            )
        ixx, iyy, izz = self.Ixx, self.Iyy, self.Izz
        tol = 1e-12 * (ixx + iyy + izz)
        for a, b_, c, (na, nb, nc) in (
            (ixx, iyy, izz, ("Ixx", "Iyy", "Izz")),
            (iyy, izz, ixx, ("Iyy", "Izz", "Ixx")),
            (izz, ixx, iyy, ("Izz", "Ixx", "Iyy")),
        ):
            if a + b_ < c - tol:
                raise VehicleError(
                    f"Vehicle inertia violates the triangle inequality: {na} + {nb} = "
                    f"{a + b_:.6g} < {nc} = {c:.6g} kg m^2; no rigid body has these principal "
                    f"moments (check the values and their units)",
                    nc,
                )
        if self.layout not in LAYOUTS:
            raise VehicleError(
                f"Vehicle field 'layout' must be one of {', '.join(map(repr, LAYOUTS))}, "
                f"got {self.layout!r}",
                "layout",
            )
        if self.hover_rotor_speed > self.w_max:
            raise VehicleError(
                f"Vehicle cannot hover: hover rotor speed sqrt(m g / (4 b)) = "
                f"{self.hover_rotor_speed:.4g} rad/s exceeds w_max = {self.w_max:.4g} rad/s "
                f"(raise w_max or b, or lower m)",
                "w_max",
            )

    # ----------------------------------------------------------- derived values
    @property
    def hover_thrust(self) -> float:
        """Total thrust that balances gravity, m g, N."""
        return self.m * self.g

    @property
    def hover_rotor_speed(self) -> float:
        """Rotor speed at hover with four equal rotors, sqrt(m g / (4 b)), rad/s."""
        return math.sqrt(self.m * self.g / (4.0 * self.b))

    @property
    def max_thrust(self) -> float:
        """Total thrust with every rotor at w_max, N."""
        return 4.0 * self.b * self.w_max**2

    # --------------------------------------------------------------- I/O
    @classmethod
    def field_names(cls) -> list[str]:
        """Names of all fields a vehicle file may set."""
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def presets(cls) -> list[str]:
        """Names of the vehicle presets shipped with quadlab."""
        folder = resources.files("quadlab") / "presets"
        return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))

    @classmethod
    def preset(cls, name: str) -> Vehicle:
        """Return a shipped preset, for example ``"benigno2015"`` (thesis Table 4.1).

        Raises
        ------
        VehicleError
            If there is no preset of that name (the message lists the presets).
        """
        available = cls.presets()
        if name not in available:
            raise VehicleError(
                f"unknown vehicle preset {name!r}; available presets: {', '.join(available)}",
                "name",
            )
        ref = resources.files("quadlab") / "presets" / f"{name}.toml"
        text = ref.read_text(encoding="utf-8")
        data = parse_toml(text, f"preset '{name}'", VehicleError)
        return cls.from_mapping(data, origin=f"preset '{name}'", name=name)

    @classmethod
    def from_toml(cls, path: str | Path) -> Vehicle:
        """Load a vehicle file (TOML).

        Keys are the field names of :class:`Vehicle`; a value is a number in SI or
        a string with a unit (``l = "310 mm"``). The keys may sit at the top level
        or inside a ``[vehicle]`` table.

        Raises
        ------
        VehicleError
            If the file is missing or unreadable, or a key or value is invalid; the
            message names the file and the field.
        """
        path = Path(path)
        data = read_toml(path, "vehicle file", VehicleError, max_bytes=1_000_000)
        if set(data) == {"vehicle"} and isinstance(data["vehicle"], dict):
            data = data["vehicle"]
        return cls.from_mapping(data, origin=str(path), name=path.stem)

    @classmethod
    def from_mapping(
        cls, data: dict[str, Any], origin: str = "mapping", name: str | None = None
    ) -> Vehicle:
        """Build a vehicle from a mapping of field names to numbers or unit strings."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        if not isinstance(data, dict):
            raise VehicleError(f"{origin}: a vehicle is a table of fields, got {data!r:.60}")
        unknown = sorted(map(str, set(data) - set(known)))
        if unknown:
            raise VehicleError(
                f"{origin}: unknown vehicle key(s) {', '.join(map(repr, unknown))}; "
                f"allowed keys: {', '.join(known)}",
                unknown[0],
            )
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            meta = known[key].metadata
            if "dimension" in meta:
                try:
                    kwargs[key] = parse_quantity(value, meta["dimension"], key)
                except UnitError as exc:
                    raise VehicleError(f"{origin}: {exc}", key) from None
                except OverflowError:
                    raise VehicleError(f"{origin}: field '{key}': {value!r:.40} is beyond the "
                                       "range of a floating-point number", key) from None
            else:
                if not isinstance(value, str):
                    raise VehicleError(f"{origin}: field '{key}' must be a string", key)
                kwargs[key] = value
        if name is not None and "name" not in kwargs:
            kwargs["name"] = name
        missing = [
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.name not in kwargs
        ]
        if missing:
            raise VehicleError(
                f"{origin}: missing required vehicle key(s) {', '.join(missing)}", missing[0]
            )
        try:
            return cls(**kwargs)
        except VehicleError as exc:
            raise VehicleError(f"{origin}: {exc}", exc.field) from None

    def replace(self, **changes: Any) -> Vehicle:
        """Return a copy with some fields changed (validated, like ``dataclasses.replace``)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise VehicleError(f"unknown vehicle field(s) {', '.join(map(repr, unknown))}; "
                               f"fields: {', '.join(sorted(names))}", unknown[0])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (SI numbers), e.g. for JSON."""
        return dataclasses.asdict(self)
