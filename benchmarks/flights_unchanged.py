"""Record flights of every built-in controller with one tree, compare them with another.

    PYTHONPATH=OLD/src python benchmarks/flights_unchanged.py record flights.npz
    PYTHONPATH=NEW/src python benchmarks/flights_unchanged.py compare flights.npz

The flights: the comparison cases of ``quadlab compare`` (thesis steps, position, circle,
gust, mass mismatch) in ENU and NED for each compiled controller, single runs and the same
flights as one batch; each controller's Python path (a subclass, which the simulator calls
from Python at the control rate); SE(3) at its other command levels; the shipped examples;
``step`` called directly on states drawn at random. ``compare`` prints, per flight, whether
it is equal bit for bit or its largest difference relative to the flight's scale, and
exits 1 when a flight differs by more than 1e-12 (``--tol``) and is not listed as meant to
change (``--changed NAME``...).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

import quadlab
from quadlab.controllers import BUILTIN, REGISTRY
from quadlab.simulation import BatchMember, Disturbances, simulate_batch, simulate_loop
from quadlab.studies.compare import _controller, default_cases

COMPILED = [n for n, info in REGISTRY.items() if info.compiled]


def _arrays(res) -> np.ndarray:
    return np.concatenate([res.t[:, None], res.x, res.u, res.u_cmd, res.w,
                           res.reference], axis=1)


def _fly(case, ctrl, **kw):
    return simulate_loop(case.vehicle, ctrl, case.references, frame=case.frame,
                         config=case.config, x0=case.x0, controller_vehicle=case.model,
                         trajectory=case.trajectory, disturbances=case.disturbances, **kw)


def _python_twin(ctrl):
    """The same controller through the simulator's Python path (a subclass)."""
    sub = type(f"Py{type(ctrl).__name__}", (type(ctrl),), {})
    twin = object.__new__(sub)
    twin.__dict__.update(ctrl.__dict__)
    return twin


def flights() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    v = quadlab.Vehicle.preset("benigno2015")
    for frame in ("ENU", "NED"):
        cases = default_cases(v, frame)
        for name in COMPILED:
            members = []
            for case in cases:
                ctrl = _controller(name, case)
                res = _fly(case, ctrl)
                out[f"single/{frame}/{name}/{case.name}"] = _arrays(res)
                if name != "pid" and case.name in ("position", "circle", "gust"):
                    res = _fly(case, _python_twin(ctrl))
                    out[f"python/{frame}/{name}/{case.name}"] = _arrays(res)
                if case.name in ("position", "circle"):  # through the rotors, with their limits
                    rotors = replace(case, config=replace(case.config, actuators="rotors"))
                    out[f"rotors/{frame}/{name}/{case.name}"] = _arrays(_fly(rotors, ctrl))
                if case.trajectory is None and case.name != "gust":
                    members.append(BatchMember(case.vehicle, ctrl, case.references, x0=case.x0,
                                               controller_vehicle=case.model))
            cfg = cases[0].config
            b = simulate_batch(members, frame=frame, config=cfg, record="full")
            out[f"batch/{frame}/{name}"] = b.records
            out[f"batch-summary/{frame}/{name}"] = np.concatenate(
                [b.final_state, b.peak_commands, b.saturation_fraction[:, None]], axis=1)
        # SE(3) at its other command levels (Python path), and the LQG with sensor noise
        case = cases[2]
        for output in ("rates", "rotors"):
            ctrl = BUILTIN["se3"](v, frame, output=output)
            out[f"se3-{output}/{frame}"] = _arrays(_fly(case, ctrl))
        noisy = replace(case, disturbances=Disturbances(
            sensor_noise_std=(0.01, 0, 0.01, 0, 0.01, 0, 0.002, 0.01, 0.002, 0.01, 0.002, 0.01),
            seed=3))
        for name in ("lqg", "lqr", "se3"):
            out[f"noisy/{frame}/{name}"] = _arrays(_fly(noisy, _controller(name, noisy)))
        delayed = replace(case, disturbances=Disturbances(control_delay=2))
        for name in ("lqg", "lqr"):
            out[f"delayed/{frame}/{name}"] = _arrays(_fly(delayed, _controller(name, delayed)))
        # FL with another damping (its position loop: one of the oddities)
        ctrl = BUILTIN["fl"](v, frame, damping=0.7)
        out[f"fl-damping/{frame}"] = _arrays(_fly(case, ctrl))
    for example in ("circle_se3", "upset_recovery_se3", "pidnn_mismatch", "thesis_ned",
                    "takeoff_landing"):
        for sc in quadlab.load_scenarios(f"examples/{example}.toml"):
            out[f"example/{example}/{sc.name}"] = _arrays(quadlab.simulate(sc))
    # step() called directly, on random states, ten calls each (state kept between calls)
    rng = np.random.default_rng(1)
    xs = rng.normal(scale=0.3, size=(10, 12))
    refs = rng.normal(scale=0.5, size=(10, 6))
    for frame in ("ENU", "NED"):
        for name in COMPILED:
            ctrl = BUILTIN[name](v, frame)
            ctrl.reset()
            out[f"step/{frame}/{name}"] = np.array(
                [np.asarray(ctrl.step(0.01 * k, xs[k], refs[k]), dtype=float)
                 for k in range(10)])
    return out


def compare(ref: dict[str, np.ndarray], new: dict[str, np.ndarray], tol: float,
            changed: list[str]) -> int:
    bad = 0
    for key in sorted(set(ref) | set(new)):
        if key not in ref or key not in new:
            print(f"{key}: only in {'the record' if key in ref else 'this tree'}")
            continue
        a, b = ref[key], new[key]
        meant = any(key.startswith(c) for c in changed)
        if a.shape != b.shape:
            print(f"{key}: shape {a.shape} -> {b.shape}" + (" (meant)" if meant else ""))
            bad += not meant
            continue
        same = np.array_equal(a, b, equal_nan=True)
        if same:
            print(f"{key}: bit for bit")
            continue
        scale = max(float(np.nanmax(np.abs(a))), 1.0)
        diff = float(np.nanmax(np.abs(a - b))) / scale
        verdict = "ok" if diff <= tol else ("meant to change" if meant else "DIFFERS")
        print(f"{key}: max relative difference {diff:.3g} ({verdict})")
        bad += diff > tol and not meant
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("record", "compare"))
    ap.add_argument("file")
    ap.add_argument("--tol", type=float, default=1e-12)
    ap.add_argument("--changed", nargs="*", default=[],
                    help="prefixes of the flights meant to change")
    args = ap.parse_args(argv)
    got = flights()
    if args.action == "record":
        np.savez_compressed(args.file, **{k.replace("/", "|"): a for k, a in got.items()})
        print(f"{len(got)} flights recorded in {args.file}")
        return 0
    with np.load(args.file) as z:
        ref = {k.replace("|", "/"): z[k] for k in z.files}
    return compare(ref, got, args.tol, args.changed)


if __name__ == "__main__":
    sys.exit(main())
