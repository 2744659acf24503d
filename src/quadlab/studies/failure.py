"""Failure probability of a study against its rotor-fault parameters (``faults.rotor.N.FIELD``).

A member fails when it does not complete (crashed, lost control, out of bounds, diverged);
invalid members (parameters outside their range) are left out. For each fault parameter the
members are grouped by its value (a sweep, or at most :data:`MAX_LEVELS` distinct values) or
into :data:`N_BINS` bins of equal counts (a Monte Carlo draw); each group gets its failure
probability ``failed / members`` with the 95 % Wilson score interval. Two fault parameters
on a grid also get the joint table (a heat map of the success rate).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

#: at most this many distinct values are grouped value by value
MAX_LEVELS = 20
#: bins of a parameter with more distinct values (equal counts)
N_BINS = 8


def fault_parameters(names: list[str]) -> list[str]:
    """The study's rotor-fault parameters, in their order."""
    return [n for n in names if n.startswith("faults.")]


def wilson(failed: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``failed / n`` (95 % for ``z`` 1.96)."""
    if n == 0:
        return math.nan, math.nan
    p = failed / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _groups(v: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
    """(low, high, mask) of each group of the values ``v``."""
    levels = np.unique(v)
    if levels.size <= MAX_LEVELS:
        return [(float(x), float(x), v == x) for x in levels]
    edges = np.unique(np.quantile(v, np.linspace(0.0, 1.0, N_BINS + 1)))
    out = []
    for j in range(edges.size - 1):
        lo, hi = edges[j], edges[j + 1]
        mask = (v >= lo) & ((v < hi) if j < edges.size - 2 else (v <= hi))
        out.append((float(lo), float(hi), mask))
    return out


def _row(parameter: str, lo: float, hi: float, failed: np.ndarray) -> dict[str, Any]:
    n, k = int(failed.size), int(failed.sum())
    w_lo, w_hi = wilson(k, n)
    return {"parameter": parameter, "low": lo, "high": hi, "members": n, "failed": k,
            "failure_probability": k / n if n else math.nan, "wilson_low": w_lo,
            "wilson_high": w_hi}


def failure_table(names: list[str], values: np.ndarray, status: list[str]) -> list[dict[str, Any]]:
    """Rows of the failure probability against each fault parameter (see the module); the
    members' parameter ``values`` (one row each) and ``status`` words. Empty without a fault
    parameter.
    """
    params = fault_parameters(names)
    valid = np.array([s != "invalid" for s in status], dtype=bool)
    failed = np.array([s not in ("completed", "invalid") for s in status], dtype=bool)
    rows = []
    for name in params:
        v = values[valid, names.index(name)]
        for lo, hi, mask in _groups(v):
            rows.append(_row(name, lo, hi, failed[valid][mask]))
    return rows


def failure_grid(names: list[str], values: np.ndarray, status: list[str]
                 ) -> tuple[str, str, np.ndarray, np.ndarray, np.ndarray] | None:
    """The success rate over two fault parameters on a grid: ``(a, b, a values, b values,
    rate (len(a values) x len(b values), NaN where no valid member))``, or None.
    """
    params = fault_parameters(names)
    if len(params) != 2:
        return None
    a, b = params
    valid = np.array([s != "invalid" for s in status], dtype=bool)
    ok = np.array([s == "completed" for s in status], dtype=bool)
    va, vb = values[:, names.index(a)], values[:, names.index(b)]
    la, lb = np.unique(va[valid]), np.unique(vb[valid])
    if not (1 < la.size <= MAX_LEVELS and 1 < lb.size <= MAX_LEVELS):
        return None
    rate = np.full((la.size, lb.size), np.nan)
    for i, x in enumerate(la):
        for j, y in enumerate(lb):
            m = valid & (va == x) & (vb == y)
            if m.any():
                rate[i, j] = ok[m].mean()
    return a, b, la, lb, rate


def write_failure_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """The table as CSV."""
    path = Path(path)
    keys = list(rows[0]) if rows else ["parameter"]
    lines = [",".join(keys)]
    for r in rows:
        lines.append(",".join(f'"{r[k]}"' if isinstance(r[k], str) else f"{r[k]:.10g}"
                              for k in keys))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def failure_series(rows: list[dict[str, Any]]
                   ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per fault parameter of :func:`failure_table`'s rows, what its figure draws: each
    group's midpoint, failure probability and 95 % Wilson interval (low, high).
    """
    out = {}
    for name in dict.fromkeys(r["parameter"] for r in rows):
        rs = [r for r in rows if r["parameter"] == name]
        out[name] = (np.array([0.5 * (r["low"] + r["high"]) for r in rs]),
                     np.array([r["failure_probability"] for r in rs]),
                     np.array([r["wilson_low"] for r in rs]),
                     np.array([r["wilson_high"] for r in rs]))
    return out
