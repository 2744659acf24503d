"""The figure of docs/faults.md (issue 29): docs/img/faults.png.

Run from the repository root: ``python scripts/faults_figures.py`` (about a minute). Four
panels, each made by the code it shows:

1. examples/rotor_failure.toml flown: the rotor speeds around the fault at 3 s;
2. examples/studies/rotor_failure_study.toml run: P(failure) against the effectiveness;
3. the ground effect's gain (the compiled law) against z / R, with Cheeseman-Bennett's
   formula unclamped;
4. a constant-current discharge of the compiled battery against its closed form, and the
   hover of a small pack ending "battery empty" at its closed-form endurance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "img" / "faults.png"


def main() -> Path:
    """Draw the four panels into docs/img/faults.png; returns its path."""
    from quadlab import SimConfig, Vehicle, load_scenarios, simulate, simulate_loop
    from quadlab._engine import layout
    from quadlab._engine.aero import ground_effect_gain
    from quadlab._engine.power import battery_step
    from quadlab.battery import Battery
    from quadlab.report.figures import pyplot
    from quadlab.studies import load_study, run_study

    plt = pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(10.5, 7.2))

    (sc,) = load_scenarios(ROOT / "examples" / "rotor_failure.toml")
    r = simulate(sc)
    for k in range(4):
        ax[0, 0].plot(r.t, r.w[:, k], label=f"rotor {k + 1}")
    ax[0, 0].axvline(3.0, color="k", lw=0.8, ls="--")
    ax[0, 0].set(xlabel="t (s)", ylabel="rotor speed (rad/s)",
                 title=f"rotor 1 at 40 % from 3 s: {r.status.value}")
    ax[0, 0].legend(fontsize=8)

    res = run_study(load_study(ROOT / "examples" / "studies" / "rotor_failure_study.toml"),
                    "sweep")
    rows = [x for x in res.failure_table() if x["parameter"].endswith("effectiveness")]
    e = [x["low"] for x in rows]
    ax[0, 1].fill_between(e, [x["wilson_low"] for x in rows], [x["wilson_high"] for x in rows],
                          color="tab:red", alpha=0.2, label="95 % interval")
    ax[0, 1].plot(e, [x["failure_probability"] for x in rows], "o-", color="tab:red",
                  label="P(failure)")
    ax[0, 1].set(xlabel="effectiveness of rotor 1", ylabel="P(failure)",
                 title=f"the study: {res.n} flights (4 fault times)")
    ax[0, 1].legend(fontsize=8)

    zr = np.linspace(0.05, 3.0, 400)
    gain = [ground_effect_gain(z, 1.0) for z in zr]
    with np.errstate(divide="ignore"):
        raw = 1.0 / (1.0 - (1.0 / (4.0 * zr)) ** 2)
    ok = zr > 0.27
    ax[1, 0].plot(zr[ok], raw[ok], color="0.6", ls=":", label="1 / (1 - (R/4z)^2)")
    ax[1, 0].plot(zr, gain, color="tab:blue", label="quadlab (R/4z <= 1/2)")
    ax[1, 0].set(xlabel="z / R", ylabel="T / T_inf", ylim=(0.95, 1.6),
                 title="ground effect (Cheeseman-Bennett)")
    ax[1, 0].legend(fontsize=8)

    bat = Battery(cells=3, capacity_mAh=10.0, internal_resistance=0.05)
    act = np.zeros((1, layout.N_ACT))
    layout.pack_battery(act[0], bat, Vehicle.preset("benigno2015"))
    volts, t, dt = [], [], 1e-3
    while battery_step(act, 0, 8.0, dt) == layout.OK:
        volts.append(act[0, layout.A_BAT_V])
        t.append(len(t) * dt + dt)
    tc = np.linspace(0.0, bat.time_to_empty_at_current(8.0), 50)
    ax[1, 1].plot(t, volts, color="tab:green", label="compiled, 8 A")
    ax[1, 1].plot(tc, [bat.constant_current(8.0, x)[1] for x in tc], "k.", ms=3,
                  label="closed form E(s) - I R")
    v = Vehicle.preset("benigno2015")
    x0 = np.zeros(12)
    x0[4] = 1.0

    class Hover:
        def reset(self) -> None:
            pass

        def step(self, t: float, x: object, reference: object) -> list[float]:
            return [v.m * v.g, 0.0, 0.0, 0.0]

    h = simulate_loop(v, Hover(), config=SimConfig(duration=10.0, battery=bat), x0=x0)
    t_end = bat.endurance(bat.hover_power(v))
    ax[1, 1].axvline(h.t[-1], color="tab:purple", lw=1,
                     label=f"hover: {h.status.value} at {h.t[-1]:.3f} s")
    ax[1, 1].axvline(t_end, color="k", lw=0.8, ls="--", label=f"closed form {t_end:.3f} s")
    ax[1, 1].set(xlabel="t (s)", ylabel="pack voltage (V)", title="3S 10 mAh, R = 0.05 ohm")
    ax[1, 1].legend(fontsize=7)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=100)
    plt.close(fig)
    return OUT


if __name__ == "__main__":
    print(main())
