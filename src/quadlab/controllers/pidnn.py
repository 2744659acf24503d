"""``pid-nn``: the thesis's PID cascade complemented by a small neural network (section 6.1).

The cascade (:mod:`quadlab.controllers.cascade`, all six loops) stays as it is; two small
multilayer perceptrons add a bounded residual to the outputs of its position loops, the
desired world accelerations ``a_x``, ``a_y`` and the thrust correction ``u_z``, before
they become tilt set-points and ``U1``::

        r --(+)-- e --> PID_x ----------(+)--> a_x --> tilt set-points --> roll/pitch PIDs
             |   |                        ^
             |   +--> [e, ev, s] --> NN --+  (A tanh(.), m/s^2)
             y

    a_x = PID_x(x_ref, x) + ff_x + A   tanh(MLP_xy(k * [e_x, ev_x, s_x]))    (a_y alike)
    u_z = PID_z(z_ref, z) + ff_z + m T tanh(MLP_z (k * [e_z, ev_z, s_z]))    (z up)
    MLP(f) = w2 . (tanh(W1 f + b1) - tanh(b1))        (zero at f = 0)

per axis: ``e`` the position error (m), ``ev`` the velocity error (m/s: the reference
velocity, zero for a set-point, minus the velocity), ``s`` the integral of ``e`` (m s,
clipped to ``+-integral_max``), ``k`` the input scales; ``A`` (``accel_max``) and ``T``
(``thrust_accel_max``) bound the residuals; ``m`` is the controller's model mass. One
network serves x and y (the same weights: the law stays symmetric under the swap of x and
y, so one set of weights flies ENU and NED alike), the other z, in "z up" coordinates
(``sigma (z_ref - z)``), so the same weights serve both frames.

Why there: the outer loops are where the thesis's PID is weakest (a PD on position with
no integral, an altitude integral of ``Ki = 0.75`` that takes tens of seconds to absorb a
wrong mass), while the attitude loops are fast and well damped. A residual there keeps the
PID's structure, its limits (``tilt_max`` still clips the set-points) and its tuning, and
with every weight zero the controller is exactly the PID.

The law is written once, in the engine's kernel (:func:`quadlab._engine.ctrl_nn.pidnn_kernel`,
which :meth:`PIDNN.step` calls), so ``pid-nn`` flies in single runs, batches, Monte Carlo
studies and sweeps at compiled speed. No
deep-learning framework is involved at run time: the network's inference is numpy here and
plain compiled arithmetic in the engine (quadlab itself still loads numba and scipy). The
shipped weights (``controllers/weights/pid_nn.npz``) come from ``quadlab train pid-nn``
(:mod:`quadlab.learn.pidnn`) on the thesis gains; docs/pid-nn.md has their evaluation.

In a scenario, ``[controller] type = "pid-nn"`` flies the residual on the scenario's own
cascade (``[controller.gains]``, ``[controller.pid]``, ``tilt_max``, the control rate), with
all six loops; :func:`scenario_options` checks its ``options`` table.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine.control import register
from .._engine.layout import pack_pidnn
from ..errors import InputError
from ..frames import check_frame
from ..vehicle import Vehicle
from .cascade import LOOPS, CascadeGains, thesis_gains
from .compiled import CompiledController

__all__ = ["MLP", "PIDNNParams", "PIDNN", "load_weights", "save_weights",
           "shipped_weights_path", "scenario_options", "SCENARIO_OPTIONS", "N_INPUTS"]

#: inputs of each network: position error, velocity error, error integral
N_INPUTS = 3
#: the largest hidden layer the compiled row holds (``quadlab._engine.layout.NN_HMAX``)
MAX_HIDDEN = 32


def _frozen(a: ArrayLike, shape: tuple[int, ...], what: str) -> NDArray[np.float64]:
    arr = np.array(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class MLP:
    """One network: ``N_INPUTS`` inputs, ``H`` tanh hidden units, one tanh output,
    ``tanh(w2 . (tanh(W1 f + b1) - tanh(b1)))``: each hidden unit is shifted to be zero at
    ``f = 0``, so the network adds nothing at the reference at rest (no output bias).

    Attributes
    ----------
    w1 : numpy.ndarray, shape (H, N_INPUTS)
    b1 : numpy.ndarray, shape (H,)
    w2 : numpy.ndarray, shape (H,)
    """

    w1: NDArray[np.float64]
    b1: NDArray[np.float64]
    w2: NDArray[np.float64]

    def __post_init__(self) -> None:
        w1 = np.asarray(self.w1, dtype=float)
        if w1.ndim != 2 or w1.shape[1] != N_INPUTS or not 1 <= w1.shape[0] <= MAX_HIDDEN:
            raise ValueError(f"w1 must be H x {N_INPUTS} with 1 <= H <= {MAX_HIDDEN}, "
                             f"got shape {w1.shape}")
        hidden = w1.shape[0]
        object.__setattr__(self, "w1", _frozen(w1, (hidden, N_INPUTS), "w1"))
        object.__setattr__(self, "b1", _frozen(self.b1, (hidden,), "b1"))
        object.__setattr__(self, "w2", _frozen(self.w2, (hidden,), "w2"))

    @property
    def hidden(self) -> int:
        """The number of hidden units H."""
        return int(self.w1.shape[0])

    @property
    def size(self) -> int:
        """The number of weights."""
        return self.hidden * (N_INPUTS + 2)

    @classmethod
    def zeros(cls, hidden: int) -> MLP:
        """A network whose output is exactly zero."""
        return cls(np.zeros((hidden, N_INPUTS)), np.zeros(hidden), np.zeros(hidden))

    def vector(self) -> NDArray[np.float64]:
        """The weights as one vector: ``w1`` (row-major), ``b1``, ``w2``."""
        return np.concatenate([self.w1.ravel(), self.b1, self.w2])

    @classmethod
    def from_vector(cls, theta: ArrayLike, hidden: int) -> MLP:
        """The network of a vector laid out as :meth:`vector`."""
        v = np.asarray(theta, dtype=float)
        n = hidden * N_INPUTS
        if v.shape != (hidden * (N_INPUTS + 2),):
            raise ValueError(f"a network of {hidden} hidden units has "
                             f"{hidden * (N_INPUTS + 2)} weights, got shape {v.shape}")
        return cls(v[:n].reshape(hidden, N_INPUTS), v[n:n + hidden], v[n + hidden:])


def _all_loops(frame: str) -> CascadeGains:
    return thesis_gains(frame).replace(loops=LOOPS)


@dataclass(frozen=True, eq=False)
class PIDNNParams:
    """The parameters of ``pid-nn``: the base cascade and the two networks.

    Attributes
    ----------
    base : CascadeGains
        The PID cascade (all six loops active: the networks act on the position loops).
    xy, z : MLP
        The horizontal network (x and y alike) and the vertical one (z up); the same hidden
        size.
    input_scale : tuple of 3 float
        Scales of the inputs: position error (1/m), velocity error (s/m), integral (1/(m s)).
    accel_max : float
        Bound of the x and y residuals, m/s^2.
    thrust_accel_max : float
        Bound of the z residual as an acceleration, m/s^2 (times the model mass: N).
    integral_max : float
        The error integrals are clipped to ``+-integral_max``, m s.
    """

    base: CascadeGains
    xy: MLP
    z: MLP
    input_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    accel_max: float = 3.0
    thrust_accel_max: float = 3.0
    integral_max: float = 2.0

    def __post_init__(self) -> None:
        if set(self.base.loops) != set(LOOPS):
            raise ValueError(f"pid-nn needs every loop of its base cascade active "
                             f"({', '.join(LOOPS)}), got {', '.join(self.base.loops)}")
        if self.xy.hidden != self.z.hidden:
            raise ValueError(f"both networks need the same hidden size, got {self.xy.hidden} "
                             f"(xy) and {self.z.hidden} (z)")
        scale = tuple(float(s) for s in self.input_scale)
        if len(scale) != N_INPUTS or not all(math.isfinite(s) and s > 0 for s in scale):
            raise ValueError(f"input_scale needs {N_INPUTS} positive finite values, got "
                             f"{self.input_scale!r}")
        object.__setattr__(self, "input_scale", scale)
        for name in ("accel_max", "thrust_accel_max", "integral_max"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, name, v)

    @property
    def hidden(self) -> int:
        """The hidden size of both networks."""
        return self.xy.hidden

    @classmethod
    def zeros(cls, base: CascadeGains | None = None, hidden: int = 8,
              **options: Any) -> PIDNNParams:
        """Zero weights: exactly the PID cascade ``base`` (default: the thesis gains, all
        loops, ENU).
        """
        return cls(base or _all_loops("ENU"), MLP.zeros(hidden), MLP.zeros(hidden), **options)

    def vector(self) -> NDArray[np.float64]:
        """Every weight as one vector: the xy network's, then the z network's."""
        return np.concatenate([self.xy.vector(), self.z.vector()])

    def with_vector(self, theta: ArrayLike) -> PIDNNParams:
        """A copy with the weights of a vector laid out as :meth:`vector`."""
        v = np.asarray(theta, dtype=float)
        n = self.xy.size
        if v.shape != (2 * n,):
            raise ValueError(f"pid-nn with {self.hidden} hidden units has {2 * n} weights, "
                             f"got shape {v.shape}")
        return replace(self, xy=MLP.from_vector(v[:n], self.hidden),
                       z=MLP.from_vector(v[n:], self.hidden))

    def replace(self, **changes: Any) -> PIDNNParams:
        """A validated copy with some fields changed."""
        return replace(self, **changes)


# ------------------------------------------------------------------ the weights file
def shipped_weights_path() -> Path:
    """The weights that ship with quadlab (``controllers/weights/pid_nn.npz``)."""
    return Path(str(resources.files("quadlab.controllers") / "weights" / "pid_nn.npz"))


def save_weights(path: str | Path, params: PIDNNParams, provenance: dict[str, Any]) -> None:
    """Write the networks, their scales and ``provenance`` (JSON: the training settings,
    seed, objective) to an ``.npz`` file. The base cascade is not stored: the weights fly
    on the cascade :func:`load_weights` is given (default the thesis gains of the frame, all
    loops, the gains they were trained on).
    """
    with open(path, "wb") as fh:  # a file object: np.savez adds no suffix
        np.savez(fh, xy_w1=params.xy.w1, xy_b1=params.xy.b1, xy_w2=params.xy.w2,
                 z_w1=params.z.w1, z_b1=params.z.b1, z_w2=params.z.w2,
                 input_scale=np.array(params.input_scale),
                 accel_max=params.accel_max, thrust_accel_max=params.thrust_accel_max,
                 integral_max=params.integral_max,
                 provenance=_text_bytes(json.dumps(provenance, sort_keys=True)))


def _text_bytes(text: str) -> NDArray[np.uint8]:
    """``text`` as its UTF-8 bytes (numpy stores a ``str`` array as UTF-32: four bytes a
    character, which made the provenance 45 of the file's 50 kB).
    """
    return np.frombuffer(text.encode("utf-8"), dtype=np.uint8)


def _text_of(entry: np.ndarray) -> str:
    """The text of an entry written by :func:`_text_bytes`, or of an older file's ``str``
    array.
    """
    if entry.dtype == np.uint8:
        return entry.tobytes().decode("utf-8")
    if entry.dtype.kind == "U" and entry.ndim == 0:
        return str(entry)
    raise ValueError(f"provenance is neither UTF-8 bytes nor a text, got dtype {entry.dtype}")


#: what a weights file is, for the messages about one that is not
_WEIGHTS_FILE = "a pid-nn weights file (.npz written by quadlab train pid-nn)"


def load_weights(path: str | Path | None = None, frame: str = "ENU",
                 base: CascadeGains | None = None) -> tuple[PIDNNParams, dict[str, Any]]:
    """``(params, provenance)`` of a weights file (default: the shipped one), on ``base``
    (default: the thesis gains of ``frame``, all loops). The file is read with
    ``allow_pickle=False``: a weights file holds plain arrays only.

    Raises
    ------
    InputError (a ValueError)
        For a missing file or one that is not a pid-nn weights file (the message names the
        file and, for an ``.npz`` of other arrays, the missing or bad entry).
    """
    if path is not None and not isinstance(path, (str, Path)):
        raise InputError(f"weights: a file name is needed, got {path!r}")
    path = shipped_weights_path() if path is None else Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such weights file" + (" (a folder)" if path.is_dir()
                                                             else ""))
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception:  # noqa: BLE001 - numpy raises many kinds; none is worth showing
        # (for a pickle or a text file numpy's own message suggests unsafe loading)
        raise InputError(f"{path}: not {_WEIGHTS_FILE}") from None
    try:
        nets = {n: MLP(data[f"{n}_w1"], data[f"{n}_b1"], data[f"{n}_w2"]) for n in ("xy", "z")}
        params = PIDNNParams(base or _all_loops(check_frame(frame)), nets["xy"], nets["z"],
                             tuple(float(v) for v in data["input_scale"]),  # type: ignore[arg-type]
                             float(data["accel_max"]), float(data["thrust_accel_max"]),
                             float(data["integral_max"]))
        provenance = json.loads(_text_of(data["provenance"])) if "provenance" in data else {}
    except KeyError as exc:
        raise InputError(f"{path}: not {_WEIGHTS_FILE}: no entry {exc}") from None
    except (ValueError, TypeError) as exc:
        raise InputError(f"{path}: not {_WEIGHTS_FILE}: {exc}") from None
    return params, provenance


#: the options of ``[controller] type = "pid-nn"`` a scenario file may set, and what they are
SCENARIO_OPTIONS = {
    "weights": "a file written by quadlab train pid-nn, relative to the scenario file",
    "feedforward": "true or false, as [controller] feedforward",
}


def scenario_options(options: dict[str, Any], base_dir: Path | None = None) -> dict[str, Any]:
    """The ``[controller] options`` of a pid-nn scenario, checked, with ``weights`` resolved
    relative to ``base_dir`` (the scenario file's folder, as vehicle files are).

    Raises
    ------
    ValueError
        For an option other than :data:`SCENARIO_OPTIONS` or a value of the wrong kind (the
        message names ``options.KEY``).
    """
    unknown = sorted(set(options) - set(SCENARIO_OPTIONS))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for controller "
                         f"'pid-nn'; options: " + "; ".join(
                             f"{k} ({v})" for k, v in SCENARIO_OPTIONS.items()))
    out = dict(options)
    if "weights" in out:
        w = out["weights"]
        if not isinstance(w, str) or not w.strip():
            raise ValueError(f"options.weights: a file name (a string) is needed, got {w!r}")
        path = Path(w).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        out["weights"] = str(path.absolute())  # the same file if the cwd changes later
    if "feedforward" in out and not isinstance(out["feedforward"], bool):
        raise ValueError(f"options.feedforward: true or false, got {out['feedforward']!r}")
    return out


class PIDNN(CompiledController):
    """``pid-nn`` as a :class:`~quadlab.controllers.base.Controller`: the thesis's PID
    cascade (all six loops) plus the networks of :class:`PIDNNParams`; its ``step`` calls
    the engine's kernel (:func:`quadlab._engine.ctrl_nn.pidnn_kernel`).

    Parameters
    ----------
    vehicle : Vehicle
        The controller's model (hover thrust ``m g``, the residual thrust scale ``m``).
    frame : {"ENU", "NED"}
    params : PIDNNParams, optional
        Default: the shipped weights on ``base``.
    weights : str or path, optional
        A weights file of ``quadlab train pid-nn`` instead of the shipped one.
    base : CascadeGains, optional
        The PID cascade the networks complement (every loop active; a scenario passes its
        own ``[controller]`` gains). Default: the thesis gains of ``frame``. The shipped
        weights were trained on the thesis gains: on other gains the residual is untested.
    trajectory : Trajectory, optional
        Position, heading and feed-forward from it, as :class:`CascadePID` does.
    feedforward : bool
        Use a trajectory's velocity and acceleration (the cascade's ``feedforward``).
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *,
                 params: PIDNNParams | None = None, weights: str | Path | None = None,
                 trajectory: Any = None, feedforward: bool = True,
                 base: CascadeGains | None = None) -> None:
        super().__init__()
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        if params is None:
            params, _ = load_weights(weights, self.frame, base)
        elif weights is not None or base is not None:
            raise ValueError("give pid-nn either params, or weights and/or base, not both")
        self.params = params.replace(base=params.base.replace(feedforward=bool(feedforward)))
        self.trajectory = trajectory
        self.feedforward = bool(feedforward)

    @property
    def h(self) -> float:
        """The sample time of the loops, s."""
        return self.params.base.h

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_pidnn` (the controller's model m, g)."""
        return pack_pidnn(self.params, self.vehicle.m, self.vehicle.g, self.frame)


register(PIDNN, PIDNN.pack)
