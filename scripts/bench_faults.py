"""Do rotor faults, the battery and the ground effect slow the flights that use none of them?

Run from the repository root: ``python scripts/bench_faults.py [--base REV] [--rounds N]``.
The source of ``REV`` (default ``6ae1206``, the tree before issue 29) is extracted into a
temporary folder with ``git archive``; then the same workload is timed in fresh processes
on the two trees, alternately (``--rounds`` times each, the best kept), so that both see the
same machine in the same run: the thesis scenario's flights one by one (compiled cascade,
ideal actuators), the same with the rotor layer and a motor lag, and a batch of 256
members. Times are CPU times (``time.process_time``, the best of several repeats): on a
machine shared with other processes they vary far less than wall-clock times. The first
process of each tree compiles its engine (not timed). Prints the times and the ratio
new / base (1.00: no slowdown). Only a ratio measured in one run carries from
machine to machine (/work/shared/PERFORMANCE-NOTES.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys, time
from dataclasses import replace
import numpy as np
from quadlab import load_scenarios, simulate
from quadlab.simulation import BatchMember, simulate_batch

def best(fn, n):
    out = []
    for _ in range(n):
        t0 = time.process_time(); fn(); out.append(time.process_time() - t0)
    return min(out)

scs = load_scenarios("thesis")
rotors = [replace(s, config=replace(s.config, actuators="rotors", motor_tau=0.02)) for s in scs]
for s in scs + rotors:  # compile and warm
    simulate(s)
z = scs[0]
members = [BatchMember(z.vehicle.replace(m=z.vehicle.m * (1 + 0.001 * k)), z.controller,
                       z.references, z.x0) for k in range(256)]
simulate_batch(members[:16], frame=z.frame, config=z.config)
res = {
    "thesis flights (ideal)": best(lambda: [simulate(s) for s in scs], 5),
    "thesis flights (rotors, lag)": best(lambda: [simulate(s) for s in rotors], 5),
    "batch of 256 (z step)": best(lambda: simulate_batch(members, frame=z.frame,
                                                         config=z.config), 3),
}
print(json.dumps(res))
"""


def _extract(rev: str, into: Path) -> Path:
    tar = into / "src.tar"
    with tar.open("wb") as fh:
        subprocess.run(["git", "archive", rev, "src"], cwd=ROOT, stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(into, filter="data")
    return into / "src"


def _run(src: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, "-c", WORKER], env=env, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Time both trees; returns the ratios new / base per workload."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="6ae1206")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base_src = _extract(args.base, Path(tmp))
        new_src = ROOT / "src"
        best: dict[str, dict[str, float]] = {"base": {}, "new": {}}
        for _ in range(args.rounds):
            for name, src in (("base", base_src), ("new", new_src)):
                for k, v in _run(src).items():
                    best[name][k] = min(v, best[name].get(k, float("inf")))
    ratios = {}
    print(f"{'workload':<32} {'base ' + args.base:>14} {'this tree':>12} {'ratio':>7}")
    for k in best["base"]:
        b, n = best["base"][k], best["new"][k]
        ratios[k] = n / b
        print(f"{k:<32} {1e3 * b:>11.2f} ms {1e3 * n:>9.2f} ms {n / b:>7.3f}")
    return ratios


if __name__ == "__main__":
    main()
