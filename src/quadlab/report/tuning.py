"""Presentation of a tuning: the before/after table (text) and the step-response, Bode and
Nyquist figures.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..tuning.frequency import bode_phase_deg, frequency_response
from .figures import pyplot

__all__ = ["format_comparison", "plot_comparison", "plot_frequency"]


def _f(v: Any, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec)


def format_comparison(before: dict, after: dict, title: str, criterion: str = "itae") -> str:
    """A table of gains, structure, step metrics and margins, before and after.

    The criterion column is the tuner's criterion of the response, in the units the
    progress display shows.
    """
    crit = {"itae": "itae", "iae": "iae", "ise": "ise", "settling": "settling_time_2pct"}
    key = crit[criterion]
    head = {"itae": "ITAE", "iae": "IAE", "ise": "ISE", "settling": "ts2% s"}[criterion]
    lines = [title,
             f"  {'loop':<6}{'':7}{'kp':>10}{'ki':>10}{'kd':>9}{'N':>6}{'b':>5}{'c':>5}"
             f"{'OS %':>7}{'ts2% s':>8}{head:>10}{'GM dB':>7}{'PM deg':>7}{'DM s':>8}"
             f"{'Ms':>6}  rotors  status"]
    for loop in before:
        for label, rep in (("start", before[loop]), ("tuned", after[loop])):
            m = rep["metrics"]
            lines.append(
                f"  {loop if label == 'start' else '':<6}{label:7}{_f(rep['kp']):>10}"
                f"{_f(rep['ki']):>10}{_f(rep['kd']):>9}"
                f"{_f(rep['n'], '.3g') if rep['n'] is not None else 'none':>6}"
                f"{_f(rep['b'], '.2f'):>5}{_f(rep['c'], '.2f'):>5}"
                f"{_f(m['overshoot_pct'], '.1f'):>7}{_f(m['settling_time_2pct'], '.3g'):>8}"
                f"{_f(m[key], '.4g'):>10}{_f(rep['gain_margin_db'], '.1f'):>7}"
                f"{_f(rep['phase_margin_deg'], '.1f'):>7}{_f(rep['delay_margin_s'], '.3g'):>8}"
                f"{_f(rep['peak_sensitivity'], '.2f'):>6}"
                f"  {'ok' if rep['within_rotor_limits'] else 'beyond':6}"
                f"  {rep['status']}{'' if rep['stable'] else ' (UNSTABLE)'}"
            )
    return "\n".join(lines)


def plot_comparison(before: dict, after: dict, path: str | Path, title: str = "") -> Path:
    """Step responses before and after tuning, one panel per loop."""
    plt = pyplot()
    loops = list(before)
    fig, axes = plt.subplots(len(loops), 1, figsize=(7.5, 2.6 * len(loops) + 0.6),
                             squeeze=False)
    for ax, loop in zip(axes[:, 0], loops):
        t0, y0, r0 = before[loop]["_response"]
        t1, y1, _ = after[loop]["_response"]
        ax.plot(t0, r0, "k--", lw=1.0, label="reference")
        ax.plot(t0, y0, lw=1.4, label="start")
        ax.plot(t1, y1, lw=1.4, label="tuned")
        ts = [v for v in (before[loop]["metrics"]["settling_time_2pct"],
                          after[loop]["metrics"]["settling_time_2pct"]) if v is not None]
        span = max(1.0, 3 * max(ts)) if ts else t0[-1]
        ax.set_xlim(0, min(float(t0[-1]), span))
        ax.set_ylabel(loop)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_frequency(before: dict, after: dict, bode_path: str | Path,
                   nyquist_path: str | Path) -> tuple[Path, Path]:
    """Bode (magnitude and phase of ``L``) and Nyquist figures of each loop, start and
    tuned, with the unit circle and the circle ``|1 + L| = 1/Ms`` of the tuned loop.
    """
    plt = pyplot()
    loops = list(before)
    fig, axes = plt.subplots(2, len(loops), figsize=(3.6 * len(loops), 5.6), squeeze=False)
    fig2, axes2 = plt.subplots(1, len(loops), figsize=(3.6 * len(loops), 3.8), squeeze=False)
    for col, loop in enumerate(loops):
        ax_m, ax_p, ax_n = axes[0, col], axes[1, col], axes2[0, col]
        for label, rep in (("start", before[loop]), ("tuned", after[loop])):
            w, L = frequency_response(rep["_gains"], rep["_model"])
            ax_m.semilogx(w, 20 * np.log10(np.abs(L)), lw=1.3, label=label)
            ax_p.semilogx(w, bode_phase_deg(L, rep["_gains"], rep["_model"]), lw=1.3, label=label)
            inside = np.abs(L) < 20
            ax_n.plot(L.real[inside], L.imag[inside], lw=1.3, label=label)
        ax_m.axhline(0.0, color="k", lw=0.7)
        ax_p.axhline(-180.0, color="k", lw=0.7)
        ms = after[loop]["peak_sensitivity"]
        th = np.linspace(0, 2 * np.pi, 200)
        ax_n.plot(np.cos(th), np.sin(th), "k:", lw=0.7, label="|L| = 1")
        if ms and math.isfinite(ms):
            ax_n.plot(-1 + np.cos(th) / ms, np.sin(th) / ms, "r--", lw=0.8,
                      label=f"Ms = {ms:.2f}")
        ax_n.plot([-1], [0], "r+", ms=10)
        ax_n.set_xlim(-3, 1.5)
        ax_n.set_ylim(-2.5, 2.5)
        ax_n.set_aspect("equal")
        ax_n.set_title(loop, fontsize=9)
        ax_n.grid(True, alpha=0.3)
        ax_m.set_title(f"{loop}: {after[loop]['loop_model']}", fontsize=7)
        ax_m.set_ylabel("|L| [dB]")
        ax_p.set_ylabel("arg L [deg]")
        ax_p.set_xlabel("w [rad/s]")
        for ax in (ax_m, ax_p):
            ax.grid(True, which="both", alpha=0.3)
        ax_m.legend(fontsize=7)
        ax_n.legend(fontsize=6, loc="lower left")
    fig.suptitle("loop frequency responses L(exp(jwh)), start vs tuned", fontsize=10)
    fig2.suptitle("Nyquist curves of L (|L| < 20 shown), start vs tuned", fontsize=10)
    out = []
    for f, p in ((fig, bode_path), (fig2, nyquist_path)):
        f.tight_layout()
        p = Path(p)
        f.savefig(p, dpi=100)
        plt.close(f)
        out.append(p)
    return out[0], out[1]
