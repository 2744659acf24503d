"""A study's results: per-member parameters, statuses and metrics, their statistics and
tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers.cascade import LOOPS as LOOP_NAMES
from ..errors import InputError
from ..frames import STATE_NAMES
from ..metrics import METRIC_NAMES
from ..simulation import simulate_batch
from .members import apply_member
from .schema import Study, member_seeds


@dataclass
class StudyResult:
    """Per-member results of a study, with the parameters that produced them."""

    study: Study
    kind: str
    names: list[str]
    values: np.ndarray
    status: list[str]
    messages: list[str]
    t_end: np.ndarray
    saturation_fraction: np.ndarray
    peak_commands: np.ndarray
    final_state: np.ndarray
    metrics: dict[str, dict[str, np.ndarray]]
    seconds: float
    executor: str = "in-process"
    stepped_loops: list[str] = field(default_factory=list)
    #: a study of a scenario with an estimator: per member the mean NEES (n,), and per
    #: state (n, 12, thesis order) the RMS error after convergence (``rms``) and the
    #: two-sigma coverage (``coverage_2sigma``); NaN for a member that did not run
    estimation: dict[str, np.ndarray] | None = None

    @property
    def n(self) -> int:
        """Number of members."""
        return len(self.status)

    def success_rate(self) -> float:
        """Fraction of members that completed."""
        return float(np.mean([s == "completed" for s in self.status])) if self.n else 0.0

    def failure_table(self) -> list[dict[str, Any]]:
        """Failure probability against each rotor-fault parameter
        (:func:`quadlab.studies.failure.failure_table`; empty without one).
        """
        from .failure import failure_table

        return failure_table(self.names, self.values, self.status)

    def columns(self) -> dict[str, Any]:
        """Flat columns: member, parameters, status, message, metrics of every loop."""
        cols: dict[str, Any] = {"member": np.arange(self.n)}
        for j, name in enumerate(self.names):
            cols[name] = self.values[:, j]
        cols["status"] = np.array(self.status)
        cols["message"] = np.array(self.messages)
        cols["t_end"] = self.t_end
        cols["saturation_fraction"] = self.saturation_fraction
        for j, u in enumerate(("U1", "U2", "U3", "U4")):
            cols[f"peak_{u}"] = self.peak_commands[:, j]
        for loop in LOOP_NAMES:
            for m in METRIC_NAMES:
                cols[f"{loop}.{m}"] = self.metrics[loop][m]
        if self.estimation is not None:
            cols["estimation.nees_mean"] = self.estimation["nees_mean"]
            for j, s in enumerate(STATE_NAMES):
                cols[f"estimation.rms.{s}"] = self.estimation["rms"][:, j]
        return cols

    def write_table(self, folder: Path) -> list[Path]:
        """Write ``members.csv`` (and ``members.parquet`` if pandas and pyarrow are there)."""
        cols = self.columns()
        names = list(cols)
        path = folder / "members.csv"
        with path.open("w", encoding="utf-8") as fh:
            fh.write(",".join(names) + "\n")
            for i in range(self.n):
                row = []
                for nm in names:
                    v = cols[nm][i]
                    if isinstance(v, (str, np.str_)):
                        row.append('"' + str(v).replace('"', "'") + '"')
                    else:
                        row.append(f"{float(v):.10g}")
                fh.write(",".join(row) + "\n")
        out = [path]
        try:
            import pandas as pd

            pd.DataFrame(cols).to_parquet(folder / "members.parquet")
            out.append(folder / "members.parquet")
        except Exception:  # noqa: BLE001 - parquet is optional (needs pyarrow)
            pass
        return out

    def summary(self, worst: int = 5) -> dict[str, Any]:
        """Success rate, percentiles of the main metrics per stepped loop, worst cases."""
        ok = np.array([s == "completed" for s in self.status])
        out: dict[str, Any] = {"members": self.n, "completed": int(ok.sum()),
                               "success_rate": self.success_rate(), "seconds": self.seconds,
                               "executor": self.executor, "loops": {}, "worst": []}
        counts: dict[str, int] = {}
        for s in self.status:
            counts[s] = counts.get(s, 0) + 1
        out["status_counts"] = counts
        horizon = float(self.study.base.config.duration)
        out["horizon"] = horizon
        for loop in self.stepped_loops:
            d = {}
            for m in ("overshoot_pct", "settling_time_2pct", "itae"):
                d[m] = _stats(self.metrics[loop][m][ok], m.startswith("settl"))
            out["loops"][loop] = d
        key = self.stepped_loops[0] if self.stepped_loops else None
        out["worst_by"] = f"{key}.itae" if key else None
        if key:
            score = np.where(ok, self.metrics[key]["itae"], -np.inf)
            score = np.where(np.isnan(score), -np.inf, score)
            for i in np.argsort(-score, kind="stable")[:worst]:
                if not np.isfinite(score[i]):
                    break
                out["worst"].append(self._case(int(i), float(score[i])))
        out["failures"] = [self._case(i) for i in range(self.n) if not ok[i]][:worst]
        if self.estimation is not None:
            out["estimation"] = self.estimation_summary(ok)
        failure = self.failure_table()
        if failure:  # a study of rotor faults: P(failure) against their parameters
            out["failure_probability"] = failure
        return out

    def estimation_summary(self, ok: np.ndarray) -> dict[str, Any]:
        """The estimation statistics over the completed members ``ok``: percentiles (p5,
        median, p95, max) of the mean NEES, of the RMS error of each state after
        convergence and of the horizontal RMS error, and the median two-sigma coverage
        per state (:func:`_stats`: a member without a value is counted, not dropped).
        """
        est = self.estimation
        assert est is not None
        rms = est["rms"][ok]
        ix, iy = STATE_NAMES.index("x"), STATE_NAMES.index("y")
        cover = est["coverage_2sigma"][ok]
        return {
            "members": int(ok.sum()),
            "converge_time": float(self.study.base.estimation.estimator.converge_time),
            "nees_dof": 9,
            "nees_mean": _stats(est["nees_mean"][ok], False),
            "rms_horizontal": _stats(np.hypot(rms[:, ix], rms[:, iy]), False),
            "rms": {s: _stats(rms[:, j], False) for j, s in enumerate(STATE_NAMES)},
            "coverage_2sigma_median": {
                s: _pct(cover[np.isfinite(cover[:, j]), j], 50)
                for j, s in enumerate(STATE_NAMES)},
        }

    def _case(self, i: int, itae: float | None = None) -> dict[str, Any]:
        case = {"member": i, "status": self.status[i], "message": self.messages[i],
                "parameters": {n: float(self.values[i, j]) for j, n in enumerate(self.names)}}
        if itae is not None:
            case["itae"] = itae
        return case

    def envelope(self, k: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """Time series of the first ``k`` completed members' main stepped loop, re-run at
        the control rate: ``(t, responses (k x n), reference, loop)``.
        """
        loop = self.stepped_loops[0] if self.stepped_loops else "z"
        col = {"x": 0, "y": 2, "z": 4, "roll": 6, "pitch": 8, "yaw": 10}[loop]
        rcol = {"x": 0, "y": 1, "z": 2, "roll": 3, "pitch": 4, "yaw": 5}[loop]
        names, values = self.names, self.values
        seeds = member_seeds(self.study.seed, self.n)
        members = []
        for i in range(self.n):
            if self.status[i] != "completed":
                continue
            values_i = dict(zip(names, values[i]))
            members.append(apply_member(self.study.base, values_i, int(seeds[i])))
            if len(members) >= k:
                break
        if not members:
            raise InputError("no completed member to draw")
        cfg = self.study.base.config
        from ..limits import max_memory

        res = simulate_batch(members, frame=self.study.base.frame, config=cfg, record="full",
                             record_every=cfg.n_sub, max_record_bytes=max_memory())
        rec = res.records
        assert rec is not None  # record="full"
        return rec[0, :, 0], rec[:, :, 1 + col], rec[0, :, 29 + rcol], loop


def _pct(v: np.ndarray, q: float) -> float | None:
    return float(np.percentile(v, q)) if v.size else None


def _stats(v: np.ndarray, settling: bool) -> dict[str, Any]:
    """Percentiles of one metric over the completed members, none dropped silently.

    ``members`` completed members, ``undefined`` of them with no value (not settled: a
    response that does not end within its band). Settling times count an unsettled member
    as beyond the horizon: the percentiles are over every member, and one that falls among
    the unsettled is None with its name in ``beyond_horizon``. The other metrics are
    percentiles of the ``defined`` members, ``undefined`` stating how many are not.
    """
    undefined = int(np.sum(~np.isfinite(v)))
    out: dict[str, Any] = {"members": int(v.size), "defined": int(v.size - undefined),
                           "undefined": undefined}
    if settling:
        w = np.sort(np.where(np.isfinite(v), v, np.inf))
        beyond = []
        for name, q in (("p5", 5), ("median", 50), ("p95", 95)):
            val = None
            if w.size:
                rank = q / 100 * (w.size - 1)  # numpy's linear percentile, by hand
                lo, hi = int(np.floor(rank)), int(np.ceil(rank))
                if np.isfinite(w[hi]):
                    val = float(w[lo] + (rank - lo) * (w[hi] - w[lo]))
                else:
                    beyond.append(name)
            out[name] = val
        out["max"] = None if undefined or not w.size else float(w.max())
        if undefined:
            beyond.append("max")
        out["beyond_horizon"] = beyond
        out["not_settled"] = undefined
        return out
    fin = v[np.isfinite(v)]
    out.update({"p5": _pct(fin, 5), "median": _pct(fin, 50), "p95": _pct(fin, 95),
                "max": float(fin.max()) if fin.size else None})
    return out


