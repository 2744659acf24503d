"""Figures of simulation results (matplotlib, headless). Presentation only.

The model and the simulator never import this module.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..frames import INPUT_NAMES
from ..simulation import SimResult

__all__ = ["pyplot", "shown", "stepped_loops", "plot_response", "plot_inputs", "plot_trajectory",
           "save_figures", "save_all_figures", "plot_loop_frequency", "plot_histograms",
           "plot_envelope", "plot_heatmap", "robust_limits", "plot_compare_case",
           "histogram_bars"]

_LABELS = {"x": ("x", "m"), "y": ("y", "m"), "z": ("z", "m"), "roll": ("roll phi", "rad"),
           "pitch": ("pitch theta", "rad"), "yaw": ("yaw psi", "rad")}
_UNITS = ("N", "N", "N", "N m")


def pyplot() -> Any:
    """``matplotlib.pyplot`` on a non-interactive backend (Agg unless one is already set):
    every quadlab figure is drawn through this.
    """
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: points per line a figure draws at most: about two per pixel column of its width
_MAX_POINTS = 1600


def shown(t: np.ndarray, y: np.ndarray, t_max: float | None = None,
          n: int = _MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """The points of a line worth drawing: those up to ``t_max`` (all by default), and
    beyond ``n`` of them, the first, the last and each bucket's minimum and maximum in time
    order, so the drawn envelope (peaks, steps, chattering) is the full line's.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    if t_max is not None:
        k = int(np.searchsorted(t, t_max, side="right")) + 1
        t, y = t[:k], y[:k]
    if t.size <= n:
        return t, y
    size = -(-2 * t.size // n)  # samples per bucket (two points kept per bucket)
    m = t.size // size * size
    seg = y[:m].reshape(-1, size)
    base = np.arange(0, m, size)
    idx = np.unique(np.concatenate(([0, t.size - 1], base + np.argmin(seg, axis=1),
                                    base + np.argmax(seg, axis=1), np.arange(m, t.size))))
    return t[idx], y[idx]


def robust_limits(y: np.ndarray, limits: tuple[float | None, float | None] = (None, None),
                  spike: float = 4.0) -> tuple[float, float, bool]:
    """Axis limits for a command whose few extreme samples (a derivative kick: the thesis
    position experiment's U1 peaks at ~832 N for one sample against the m g = 1.2 x 9.81 =
    11.8 N of hover) would flatten the rest: ``(low, high, clipped)``.

    The core range is the 0.5-99.5 percentile of ``y`` widened to the finite ``limits``
    (what the rotors can deliver); when the full range reaches beyond the core by more
    than ``spike`` times its span, the axis is clipped to the core (plus 8 %) and
    ``clipped`` is True: the caller marks the peak with an annotation. Otherwise the
    axis holds the whole line and the limits.
    """
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if not y.size:
        return -1.0, 1.0, False
    lo, hi = float(np.percentile(y, 0.5)), float(np.percentile(y, 99.5))
    for v in limits:
        if v is not None and math.isfinite(v):
            lo, hi = min(lo, v), max(hi, v)
    span = hi - lo
    full_lo, full_hi = float(y.min()), float(y.max())
    clipped = span > 0 and (full_hi - hi > spike * span or lo - full_lo > spike * span)
    if not clipped:  # the whole line, and the limits
        lo, hi = min(lo, full_lo), max(hi, full_hi)
        span = hi - lo
    pad = 0.08 * span if span > 0 else max(1e-9, 0.1 * abs(hi))
    return lo - pad, hi + pad, bool(clipped)


def stepped_loops(result: SimResult) -> list[str]:
    """Loops whose reference steps during the run (the ones a response figure shows)."""
    out = []
    for loop, (rc, sc) in SimResult.LOOP_CHANNELS.items():
        if loop in ("roll", "pitch") and result.position_loop:
            continue
        r = result.reference[:, rc]
        if r.size and (np.any(np.abs(np.diff(r)) > 0) or r[-1] != result.x[0, sc]):
            out.append(loop)
    return out


def rotors_clipped(result: SimResult) -> bool:
    """Whether the run held its rotors to their limits (the rotor layer: "rotors" actuators,
    or "ideal" ones flown through it for a rotor fault or a battery), rather than applying
    commands beyond them as the thesis's ideal actuators do.

    A result does not carry its faults, so an "ideal" run is judged from its record: through
    the rotor layer the recorded speeds are the flown ones, within ``[w_min, w_max]``, and the
    applied inputs are ``M (e w^2)``, needing no negative square; without it the recorded
    speeds are the commanded ones, outside the limits where flagged, and a negative square
    (speed 0 there) is applied as commanded.
    """
    if result.config.actuators == "rotors":
        return True
    v = result.vehicle
    if not math.isfinite(v.w_max) or not len(result.t):
        return False
    from ..mixer import Mixer

    tol = 1e-9 * v.w_max
    w = result.w[result.saturated]
    within = bool(np.all((w >= v.w_min - tol) & (w <= v.w_max + tol)))
    squares = result.u @ Mixer(v, result.frame).inverse.T
    return within and bool(np.all(squares >= -1e-9 * v.w_max**2))


def plot_response(result: SimResult, path: str | Path, loops: list[str] | None = None) -> Path:
    """Response, reference, 2 % band, overshoot and settling time of the stepped loops
    (in the style of thesis Figs. 5.4-5.6).
    """
    plt = pyplot()
    loops = loops or stepped_loops(result) or ["z"]
    metrics = result.metrics()
    fig, axes = plt.subplots(len(loops), 1, figsize=(7.5, 2.8 * len(loops) + 0.6), squeeze=False)
    for ax, loop in zip(axes[:, 0], loops):
        rc, sc = SimResult.LOOP_CHANNELS[loop]
        t, y, r = result.t, result.x[:, sc], result.reference[:, rc]
        m = metrics[loop]
        ref = float(r[-1])
        delta = ref - float(y[0])
        ts = m.settling_time_2pct
        span = max(1.0, 3.0 * ts) if not math.isnan(ts) else t[-1]
        ax.plot(*shown(t, r, span), "k--", lw=1.0, label="reference")
        ax.plot(*shown(t, y, span), lw=1.6, label=_LABELS[loop][0])
        if delta != 0:
            band = 0.02 * abs(delta)
            ax.axhspan(ref - band, ref + band, color="tab:green", alpha=0.15, label="2 % band")
        if not math.isnan(m.peak_time) and m.overshoot_pct > 0:
            kp = int(np.argmin(np.abs(t - m.peak_time)))
            ax.plot(t[kp], y[kp], "rv")
            ax.annotate(f"overshoot {m.overshoot_pct:.1f} %", (t[kp], y[kp]),
                        textcoords="offset points", xytext=(8, 4), fontsize=8, color="r")
        if not math.isnan(ts):
            ax.axvline(ts, color="tab:purple", lw=1.0, ls=":")
            ax.annotate(f"settling (2 %) {ts:.2f} s", (ts, ref), textcoords="offset points",
                        xytext=(5, -14), fontsize=8, color="tab:purple")
        ax.set_xlim(0, min(float(t[-1]), span))
        ax.set_ylabel(f"{_LABELS[loop][0]} [{_LABELS[loop][1]}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{result.name}: {result.status.value} ({result.frame})", fontsize=10)
    fig.subplots_adjust(left=0.11, right=0.965, top=1 - 0.45 / fig.get_figheight(),
                        bottom=0.5 / fig.get_figheight(), hspace=0.35)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_inputs(result: SimResult, path: str | Path) -> Path:
    """Commands U1..U4 (applied and commanded) and rotor speeds with their limits."""
    plt = pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(7.5, 10), sharex=True)
    t = result.t
    peaks = result.peak_commands()
    for i, ax in enumerate(axes[:4]):
        u = result.u_cmd[:, i]
        rng = peaks[INPUT_NAMES[i]]
        ax.axhspan(rng["rotor_min"], rng["rotor_max"], color="tab:green", alpha=0.08, lw=0,
                   label="rotor range")
        ax.plot(*shown(t, u), lw=1.0, label="commanded")
        if not np.allclose(result.u[:, i], u):
            ax.plot(*shown(t, result.u[:, i]), lw=1.0, label="applied")
        # a one-sample derivative kick would flatten the panel: clip it and say so
        lo, hi, clipped = robust_limits(u, (rng["rotor_min"], rng["rotor_max"]))
        ax.set_ylim(lo, hi)
        if clipped:
            k = int(np.argmax(np.abs(u)))
            edge = hi if u[k] > 0 else lo
            ax.annotate(f"peak {u[k]:.4g} {_UNITS[i]} at t = {t[k]:.3g} s (axis clipped)",
                        (t[k], edge), xytext=(30, -14 if u[k] > 0 else 14),
                        textcoords="offset points", fontsize=8, color="tab:red",
                        va="center", arrowprops={"arrowstyle": "->", "color": "tab:red"})
        ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel(f"{INPUT_NAMES[i]} [{_UNITS[i]}]")
        ax.grid(True, alpha=0.3)
    ax = axes[4]
    for k in range(4):
        ax.plot(*shown(t, result.w[:, k]), lw=1.0, label=f"w{k + 1}")
    v = result.vehicle
    if math.isfinite(v.w_max):
        ax.axhline(v.w_max, color="r", ls="--", lw=1.0, label="w_max")
    if v.w_min > 0:
        ax.axhline(v.w_min, color="r", ls=":", lw=1.0, label="w_min")
    sat = result.saturated.any(axis=1)
    if sat.any():
        ax.fill_between(t, 0, 1, where=sat, color="r", alpha=0.15,
                        transform=ax.get_xaxis_transform(),
                        label="saturated (clipped)" if rotors_clipped(result)
                        else "beyond rotor limits")
    ax.set_ylabel("rotor speed [rad/s]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    fig.suptitle(f"{result.name}: inputs ({result.config.actuators} actuators)", fontsize=10)
    # fixed margins: tight_layout would draw the whole figure once more
    fig.subplots_adjust(left=0.11, right=0.98, top=0.955, bottom=0.05, hspace=0.12)
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_trajectory(result: SimResult, path: str | Path) -> Path:
    """3-D path of the centre of mass with the reference waypoints, in a right-handed
    frame with up up (a NED flight as East, North, Up).
    """
    plt = pyplot()
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ned = result.frame == "NED"
    # a right-handed display with up up: NED drawn as East, North, Up = y, x, -z (a
    # rotation; reversing z alone would mirror the flight), as the HTML report draws it
    cols, sign = ((2, 0, 4), (1.0, 1.0, -1.0)) if ned else ((0, 2, 4), (1.0, 1.0, 1.0))
    x, y, z = (sign[i] * result.x[:, c] for i, c in enumerate(cols))
    step = max(1, x.size // _MAX_POINTS)  # a smooth path: every step-th point, and the last
    idx = np.r_[np.arange(0, x.size, step), x.size - 1]
    ax.plot(x[idx], y[idx], z[idx], lw=1.5, label="path")
    ax.scatter([x[0]], [y[0]], [z[0]], color="k", label="start")
    ref = result.reference
    pts = np.unique(ref[:, :3], axis=0)
    if ned:
        pts = np.column_stack([pts[:, 1], pts[:, 0], -pts[:, 2]])
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], color="r", marker="x", label="reference")
    labels = (("East = y_NED [m]", "North = x_NED [m]", "Up = -z_NED [m]") if ned
              else ("x [m]", "y [m]", "z [m]"))
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_zlabel(labels[2])
    ax.legend(fontsize=8)
    ax.set_title(f"{result.name}: trajectory ({result.frame})", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_figures(result: SimResult, folder: str | Path) -> list[Path]:
    """All figures of one result into ``folder``; returns their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = [plot_response(result, folder / f"{result.name}-response.png"),
           plot_inputs(result, folder / f"{result.name}-inputs.png")]
    if (result.position_loop or result.trajectory is not None
            or any(lp in stepped_loops(result) for lp in ("x", "y"))):
        out.append(plot_trajectory(result, folder / f"{result.name}-trajectory.png"))
    return out


def _figures_of(args: tuple[SimResult, str]) -> list[Path]:
    return save_figures(args[0], args[1])


def _worker_signals() -> None:
    """Initializer of the figure workers: the default signal handlers, not the ones the
    forked parent (the CLI) installed. The pool ends its workers with SIGTERM; under the
    CLI's handler each would raise KeyboardInterrupt and print a traceback. Ctrl-C is the
    parent's to handle: the workers ignore SIGINT and end with the pool.
    """
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: Seconds the parallel figure workers get (plus 10 s per result) before they are given up
#: and the figures drawn in this process.
FIGURE_TIMEOUT_S = 60.0


def save_all_figures(results: list[SimResult], folder: str | Path,
                     workers: int | None = None) -> list[Path]:
    """:func:`save_figures` of several results, drawn in parallel processes (``workers``,
    default: the cores, at most one per result; 1 draws them here, one after the other).
    matplotlib draws on one core, so the thesis's 11 figures take about half the time on
    two cores.
    """
    import os

    folder = Path(folder)
    n = len(results)
    if workers is None:
        workers = min(n, os.cpu_count() or 1)
    import multiprocessing as mp
    import threading

    # fork: the workers start with matplotlib and quadlab already imported. A fork while
    # other Python threads run (a web server, a test harness) can copy a lock one of them
    # holds, and the child then waits on it for ever: draw here, one after the other.
    if (workers <= 1 or n <= 1 or threading.active_count() > 1
            or "fork" not in mp.get_all_start_methods()):
        return [p for r in results for p in save_figures(r, folder)]
    ctx = mp.get_context("fork")
    with ctx.Pool(workers, initializer=_worker_signals) as pool:
        pending = pool.map_async(_figures_of, [(r, str(folder)) for r in results], chunksize=1)
        try:  # a worker that never answers must not hang the command: draw here instead
            paths = pending.get(timeout=FIGURE_TIMEOUT_S + 10.0 * n)
        except mp.TimeoutError:
            pool.terminate()
            return [p for r in results for p in save_figures(r, folder)]
    return [p for ps in paths for p in ps]


#: Units of the metrics a study histogram shows, per loop (ITAE: s^2 times the loop's unit).
_METRICS = (("overshoot_pct", "overshoot", "%"), ("settling_time_2pct", "settling time 2 %", "s"),
            ("itae", "ITAE", None))


def histogram_bars(ax: Any, v: np.ndarray, label_missing: str = "not settled") -> tuple[int, int]:
    """Histogram of the finite values of ``v`` on ``ax`` and, right of it beyond a break,
    one bar (red) of the members without a value, so none is left out. That bar is a
    category, not a value: the value axis's ticks stop at the largest value, a dashed line
    and a break mark separate the bar, and its tick is labelled ``label_missing``.
    Returns ``(finite, missing)``.
    """
    from matplotlib.ticker import MaxNLocator

    v = np.asarray(v, dtype=float)
    fin = v[np.isfinite(v)]
    missing = int(v.size - fin.size)
    lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    if hi <= lo:
        lo, hi = lo - 0.5 * max(abs(lo), 1e-9), hi + 0.5 * max(abs(hi), 1e-9)
    if fin.size:
        ax.hist(fin, bins=min(50, max(5, int(np.sqrt(fin.size)))), range=(lo, hi),
                color="tab:blue", alpha=0.8, label=f"{fin.size} with a value")
    if missing:
        width = (hi - lo) / 8
        x = hi + 2.0 * width
        ax.bar([x], [missing], width=width, color="tab:red", alpha=0.85,
               label=f"{missing} {label_missing}")
        ax.annotate(f"{missing}", (x, missing), textcoords="offset points", xytext=(0, 3),
                    ha="center", fontsize=7, color="tab:red")
        ax.set_xlim(lo - 0.05 * (hi - lo), x + width)
        cut = hi + 0.9 * width  # the break between the value axis and the category
        ax.axvline(cut, color="0.4", ls="--", lw=0.8)
        ax.annotate("//", (cut, 0.0), xycoords=("data", "axes fraction"), ha="center",
                    va="center", fontsize=9, color="0.3", annotation_clip=False)
        ticks = [float(t) for t in MaxNLocator(5).tick_values(lo, hi)
                 if lo - 1e-9 * (hi - lo) <= t <= hi + 1e-9 * (hi - lo)]
        ax.set_xticks([*ticks, x], labels=[f"{t:.4g}" for t in ticks] + [label_missing])
        ax.get_xticklabels()[-1].set_color("tab:red")
    ax.set_ylabel("members")
    return int(fin.size), missing


def plot_histograms(result: Any, path: str | Path) -> Path:
    """Histograms of overshoot, 2 % settling time and ITAE of the stepped loops of a study,
    over its completed members; the members without a value (never settled) are their
    own red bar, labelled, not left out.
    """
    plt = pyplot()
    loops = result.stepped_loops or ["z"]
    fig, axes = plt.subplots(len(loops), 3, figsize=(10.5, 3.0 * len(loops) + 0.7),
                             squeeze=False)
    ok = np.array([s == "completed" for s in result.status])
    for r, loop in enumerate(loops):
        unit = _LABELS[loop][1]
        for c, (m, label, u) in enumerate(_METRICS):
            ax = axes[r, c]
            v = result.metrics[loop][m][ok]
            missing_label = "not settled" if m.startswith("settl") else "no value"
            histogram_bars(ax, v, missing_label)
            u = u or f"s^2 {unit}"
            ax.set_xlabel(f"{label} [{u}]")
            ax.set_title(f"{loop}: {label}, {v.size} completed members", fontsize=9)
            ax.legend(fontsize=7)
            ax.grid(True, alpha=0.3)
    fig.suptitle(f"{result.study.name}: {result.n} members, "
                 f"{100 * result.success_rate():.1f} % completed (histograms: the completed "
                 "ones)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_envelope(t: np.ndarray, ys: np.ndarray, ref: np.ndarray, path: str | Path,
                  label: str, title: str) -> Path:
    """Min-max and 5-95 % envelope of many responses (``ys``: members x samples), with the
    median and the reference; ``label`` is the loop (its unit goes on the axis) and the
    legend says how many members the envelope is drawn from.
    """
    plt = pyplot()
    n = int(np.asarray(ys).shape[0])
    name, unit = _LABELS.get(label, (label, "-"))
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    ax.fill_between(t, np.nanmin(ys, axis=0), np.nanmax(ys, axis=0), color="tab:blue",
                    alpha=0.15, label=f"min-max of {n} members")
    ax.fill_between(t, np.nanpercentile(ys, 5, axis=0), np.nanpercentile(ys, 95, axis=0),
                    color="tab:blue", alpha=0.35, label="5-95 %")
    ax.plot(t, np.nanmedian(ys, axis=0), color="tab:blue", lw=1.5, label="median")
    ax.plot(t, ref, "k--", lw=1.0, label="reference")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [{unit}]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_heatmap(result: Any, loop: str, metric: str, path: str | Path) -> Path:
    """A metric over a two-parameter sweep (failed members shown in grey)."""
    plt = pyplot()
    a, b = result.names[:2]
    va = np.unique(result.values[:, 0])
    vb = np.unique(result.values[:, 1])
    grid = np.full((vb.size, va.size), np.nan)
    for i in range(result.n):
        ia = int(np.searchsorted(va, result.values[i, 0]))
        ib = int(np.searchsorted(vb, result.values[i, 1]))
        if result.status[i] == "completed":
            grid[ib, ia] = result.metrics[loop][metric][i]
    fig, ax = plt.subplots(figsize=(6.5, 5))
    ax.set_facecolor("0.75")
    mesh = ax.pcolormesh(va, vb, np.ma.masked_invalid(grid), shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=f"{loop} {metric}")
    ax.set_xlabel(a)
    ax.set_ylabel(b)
    ax.set_title(f"{result.study.name}: {loop} {metric} (grey: failed or not settled)",
                 fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_failure(series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                 grid: Any, path: str | Path, title: str = "") -> Path:
    """Failure probability (with its 95 % interval) against each fault parameter
    (:func:`quadlab.studies.failure.failure_series`), and the success-rate map of a
    two-parameter grid (:func:`quadlab.studies.failure.failure_grid`, or None).
    """
    plt = pyplot()
    n = len(series) + (1 if grid is not None else 0)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.4), squeeze=False)
    for ax, (name, (x, p, lo, hi)) in zip(axes[0], series.items()):
        ax.fill_between(x, lo, hi, color="tab:red", alpha=0.2, label="95 % interval")
        ax.plot(x, p, "o-", color="tab:red", label="failure probability")
        ax.set_xlabel(name)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("P(failure)")
    axes[0, 0].legend(fontsize=8)
    if grid is not None:
        a, b, la, lb, rate = grid
        ax = axes[0, -1]
        im = ax.imshow(rate.T, origin="lower", aspect="auto", vmin=0.0, vmax=1.0, cmap="RdYlGn",
                       extent=(-0.5, la.size - 0.5, -0.5, lb.size - 0.5))
        ax.set_xticks(range(la.size), [f"{x:g}" for x in la], fontsize=7)
        ax.set_yticks(range(lb.size), [f"{y:g}" for y in lb], fontsize=7)
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        fig.colorbar(im, ax=ax, label="success rate")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_loop_frequency(rows: list[dict], path: str | Path, title: str = "") -> Path:
    """Per loop (from :func:`quadlab.tuning.frequency.scenario_loops`): Bode magnitude of
    ``L``, ``|S| = |1/(1+L)|`` and ``|T| = |L/(1+L)|``; the phase of ``L``; and the Nyquist
    curve with the unit circle and the ``1/Ms`` circle around -1.
    """
    from ..tuning.frequency import bode_phase_deg, frequency_response

    plt = pyplot()
    fig, axes = plt.subplots(3, len(rows), figsize=(3.8 * len(rows), 9.0), squeeze=False)
    th = np.linspace(0, 2 * np.pi, 200)
    for col, r in enumerate(rows):
        w, L = frequency_response(r["_gains"], r["_model"])
        ax_m, ax_p, ax_n = axes[0, col], axes[1, col], axes[2, col]
        ax_m.semilogx(w, 20 * np.log10(np.abs(L)), lw=1.3, label="L")
        ax_m.semilogx(w, 20 * np.log10(np.abs(1 / (1 + L))), lw=1.1, label="S")
        ax_m.semilogx(w, 20 * np.log10(np.abs(L / (1 + L))), lw=1.1, label="T")
        ax_m.axhline(0.0, color="k", lw=0.6)
        ax_m.set_ylim(-60, 60)
        ax_m.set_title(f"{r['loop']}: {r['loop_model']}", fontsize=7)
        ax_m.set_ylabel("dB")
        ax_m.legend(fontsize=7)
        ax_p.semilogx(w, bode_phase_deg(L, r["_gains"], r["_model"]), lw=1.3)
        ax_p.axhline(-180.0, color="k", lw=0.6)
        ax_p.set_ylabel("arg L [deg]")
        ax_p.set_xlabel("w [rad/s]")
        inside = np.abs(L) < 20
        ax_n.plot(L.real[inside], L.imag[inside], lw=1.3)
        ax_n.plot(np.cos(th), np.sin(th), "k:", lw=0.7)
        ms = r["peak_sensitivity"]
        ax_n.plot(-1 + np.cos(th) / ms, np.sin(th) / ms, "r--", lw=0.8, label=f"Ms = {ms:.2f}")
        ax_n.plot([-1], [0], "r+", ms=10)
        ax_n.set_xlim(-3, 1.5)
        ax_n.set_ylim(-2.5, 2.5)
        ax_n.set_aspect("equal")
        ax_n.legend(fontsize=7, loc="lower left")
        for ax in (ax_m, ax_p, ax_n):
            ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title or "loop frequency responses", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


#: The smallest span of a compare panel's axis, in its unit (m or rad): a flat response
#: (LQR holds x, y and yaw at 1e-14 of numerical noise) stays a flat line, not a
#: full-height curve.
MIN_SPAN = 1e-3


def _step_size(result: Any, col: int, rc: int) -> float:
    """The size of the reference step of one channel: final reference minus initial state."""
    r = np.asarray(result.reference[:, rc], dtype=float)
    if not r.size:
        return 0.0
    return float(np.nanmax(np.abs(r - float(result.x[0, col]))))


def _floored_limits(y: np.ndarray, step: float = 0.0) -> tuple[float, float]:
    """Axis limits of ``y`` (5 % margins) spanning at least ``max(MIN_SPAN, 1e-3 x step)``,
    centred on the data: numerical noise is drawn flat.
    """
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if not y.size:
        return -0.5 * MIN_SPAN, 0.5 * MIN_SPAN
    lo, hi = float(y.min()), float(y.max())
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    floor = max(MIN_SPAN, 1e-3 * abs(step))
    if hi - lo < floor:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * floor, mid + 0.5 * floor
    return lo, hi


def plot_compare_case(case: Any, results: dict, controllers: tuple[str, ...] | list[str],
                      path: str | Path) -> Path:
    """Overlay the controllers' responses of one ``quadlab compare`` case: x, y, z and yaw
    against time, the path seen from above, and U1 (its axis clipped, with the peak
    annotated, when a derivative kick would flatten it). Every axis carries its unit; a
    time axis spans at least :data:`MIN_SPAN` (or 1e-3 of the channel's reference step),
    so numerical noise on a held channel stays flat.
    """
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    labels = (("x [m]", 0, 0), ("y [m]", 2, 1), ("z [m]", 4, 2), ("yaw psi [rad]", 10, 5))
    first = results[(case.name, controllers[0])]
    for ax, (lab, col, rc) in zip(axes.flat[:4], labels):
        drawn = []
        for name in controllers:
            res = results[(case.name, name)]
            ax.plot(*shown(res.t, res.x[:, col]), lw=1.2, label=name)
            drawn.append(res.x[:, col])
        ref = first.reference[:, rc]
        ax.plot(*shown(first.t, ref), "k--", lw=0.8, label="reference")
        ax.set_ylim(*_floored_limits(np.concatenate([*drawn, ref]),
                                     _step_size(first, col, rc)))
        ax.set_ylabel(lab)
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
    ax = axes.flat[4]
    for name in controllers:
        res = results[(case.name, name)]
        ax.plot(res.x[:, 0], res.x[:, 2], lw=1.0, label=name)
    paths = [results[(case.name, name)].x for name in controllers]
    # equal scales: both spans widened to the larger, centred, and the box (not the limits)
    # adjusted, so that matplotlib has no fixed limits to ignore (and nothing to warn about)
    limits = [_floored_limits(np.concatenate([p[:, k] for p in paths])) for k in (0, 2)]
    half = 0.5 * max(hi - lo for lo, hi in limits)
    (x_lo, x_hi), (y_lo, y_hi) = limits
    ax.set_xlim(0.5 * (x_lo + x_hi) - half, 0.5 * (x_lo + x_hi) + half)
    ax.set_ylim(0.5 * (y_lo + y_hi) - half, 0.5 * (y_lo + y_hi) + half)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)
    ax = axes.flat[5]
    u_all = []
    for name in controllers:
        res = results[(case.name, name)]
        ax.plot(*shown(res.t, res.u_cmd[:, 0]), lw=1.0, label=name)
        u_all.append(res.u_cmd[:, 0])
    rng = first.peak_commands()["U1"]
    u = np.concatenate(u_all)
    lo, hi, clipped = robust_limits(u, (rng["rotor_min"], rng["rotor_max"]))
    ax.set_ylim(lo, hi)
    if clipped:
        ax.text(0.98, 0.97, f"axis clipped: peak {u[np.argmax(np.abs(u))]:.4g} N",
                transform=ax.transAxes, ha="right", va="top", fontsize=7, color="tab:red")
    ax.set_ylabel("U1 [N]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"{case.name}: {case.description}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
