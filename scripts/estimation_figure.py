"""The figure of docs/estimation.md: python scripts/estimation_figure.py [OUT.png]

The thesis position flight on the EKF with the example sensors (examples/position_ekf.toml):
the true and estimated x, z and roll, pitch with the estimate's two-sigma band, and the NEES
against its 95 % chi-square band (9 degrees of freedom).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.stats import chi2  # noqa: E402

import quadlab  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(out: str = str(ROOT / "docs" / "img" / "estimation-ekf.png")) -> None:
    """Fly the example and write the figure."""
    (sc,) = quadlab.load_scenarios(str(ROOT / "examples" / "position_ekf.toml"))
    r = quadlab.simulate(sc)
    tr = r.estimation_trace
    t = tr["t"]
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    for ax, (c, name, scale, unit) in zip(axes, [(0, "x", 1, "m"), (4, "z", 1, "m"),
                                                 (6, "roll", 180 / np.pi, "deg"),
                                                 (8, "pitch", 180 / np.pi, "deg")]):
        e, s = tr["estimate"][:, c] * scale, tr["std"][:, c] * scale
        ax.fill_between(t, e - 2 * s, e + 2 * s, color="C1", alpha=0.3, label="estimate +-2 sigma")
        ax.plot(t, tr["x"][:, c] * scale, "k", lw=1, label="true")
        ax.plot(t, e, "C1", lw=1, label="EKF estimate")
        ax.set_ylabel(f"{name} ({unit})")
    axes[0].legend(loc="lower right", fontsize=8)
    lo, hi = chi2.ppf([0.025, 0.975], 9)
    axes[4].semilogy(t, tr["nees"], "C0", lw=0.7, label="NEES (position, velocity, attitude)")
    axes[4].axhspan(lo, hi, color="C2", alpha=0.2, label="95 % chi-square(9) band")
    axes[4].set_ylabel("NEES")
    axes[4].set_xlabel("t (s)")
    axes[4].legend(loc="upper right", fontsize=8)
    fig.suptitle("Thesis position flight on the EKF (examples/position_ekf.toml)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
