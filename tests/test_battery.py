"""The battery (issue 29): its closed forms (constant-current discharge, constant-power
endurance), the compiled law that flies, the rotors' limit that follows the voltage, the
"battery empty" outcome and the scenario table's validation."""

import math

import numpy as np
import pytest

from quadlab import SimConfig, SimStatus, Vehicle, simulate_loop
from quadlab._engine import layout
from quadlab._engine.power import battery_step, pack_current
from quadlab.battery import Battery
from quadlab.cli import main
from quadlab.errors import InputError

V = Vehicle.preset("benigno2015")


class Thrust:
    def __init__(self, u1):
        self.u = [u1, 0.0, 0.0, 0.0]

    def reset(self):
        pass

    def step(self, t, x, reference):
        return self.u


def _row(bat):
    act = np.zeros((1, layout.N_ACT))
    act[0, layout.A_W2MAX] = V.w_max**2
    layout.pack_battery(act[0], bat, V)
    return act


def test_constant_current_discharge_matches_its_closed_form():
    bat = Battery(cells=4, capacity_mAh=50.0, internal_resistance=0.04, v_cutoff=3.0)
    act = _row(bat)
    current, dt = 12.0, 1e-3
    t_empty = bat.time_to_empty_at_current(current)
    assert t_empty == pytest.approx(50.0 * 3.6 / 12.0)  # the charge runs out first: C / I
    k, volts = 0, []
    while (code := battery_step(act, 0, current, dt)) == layout.OK:
        k += 1
        volts.append(act[0, layout.A_BAT_V])
        assert k < 10**6
    assert code == layout.BATTERY  # its charge
    t = np.arange(1, k + 1) * dt
    closed = np.array([bat.constant_current(current, ti)[1] for ti in t])
    assert np.allclose(volts, closed, rtol=0, atol=1e-9)  # V(t) = E(s0 - I t / C) - I R
    assert abs((k + 1) * dt - t_empty) <= dt
    # the voltage limit: v_cutoff above the empty cell's voltage under load ends it earlier
    high = Battery(cells=4, capacity_mAh=50.0, internal_resistance=0.04, v_cutoff=3.6)
    s_cut = ((3.6 * 4 + 12 * 0.04) / 4 - 3.3) / (4.2 - 3.3)
    assert high.time_to_empty_at_current(12.0) == pytest.approx((1 - s_cut) * 180 / 12)
    act = _row(high)
    k = 0
    while (code := battery_step(act, 0, current, dt)) == layout.OK:
        k += 1
    assert abs((k + 1) * dt - high.time_to_empty_at_current(12.0)) <= dt
    assert code == layout.BATTERY_CUTOFF


def test_pack_current_solves_the_power_balance():
    E, R, P = 12.0, 0.1, 200.0
    i = pack_current(E, R, P)
    assert (E - i * R) * i == pytest.approx(P, rel=1e-12)
    assert i < E / (2 * R)  # the smaller root
    assert math.isnan(pack_current(E, R, E * E / (4 * R) * 1.01))  # beyond what it can give
    assert pack_current(E, 0.0, P) == P / E
    bat = Battery(cells=3, internal_resistance=1.0)  # 12.6^2 / 4 = 39.7 W at most
    r = simulate_loop(V, Thrust(V.m * V.g), config=SimConfig(duration=1.0, battery=bat))
    assert r.status is SimStatus.BATTERY_EMPTY and "cannot give the power" in r.message


@pytest.mark.parametrize("resistance", [0.0, 0.05, 0.2])
def test_hover_ends_battery_empty_at_the_closed_form_endurance(resistance):
    bat = Battery(cells=3, capacity_mAh=10.0, internal_resistance=resistance)
    x0 = np.zeros(12)
    x0[4] = 1.0
    r = simulate_loop(V, Thrust(V.m * V.g), config=SimConfig(duration=20.0, battery=bat),
                      x0=x0)
    t_end = bat.endurance(bat.hover_power(V))
    assert r.status is SimStatus.BATTERY_EMPTY
    assert r.message.startswith("battery empty at t = ")
    assert "charge ran out" in r.message or "below its cutoff" in r.message
    assert abs(r.t[-1] - t_end) <= 2 * r.config.dt
    # the speeds of a hover are the rotors', so the power is 4 d w^3 / efficiency
    w = r.w[5, 0]
    assert 4 * V.d * w**3 / bat.efficiency == pytest.approx(bat.hover_power(V), rel=1e-12)


def test_rotor_limit_follows_the_sagging_voltage():
    bat = Battery(cells=3, capacity_mAh=40.0, internal_resistance=0.02)
    x0 = np.zeros(12)
    x0[4] = 1.0
    cfg = SimConfig(duration=2.0, battery=bat)
    r = simulate_loop(V, Thrust(4 * V.m * V.g), config=cfg, x0=x0)  # beyond the limits
    assert r.saturated[5].all()
    # replay the documented law over the recorded speeds, then check the limit they met
    q, dt, n_sub = 0.0, cfg.dt, cfg.n_sub
    for k in range(len(r.t) - 1):
        if k % n_sub == 0 and k > 0:
            v_term = e - i * bat.internal_resistance  # noqa: F821 (set below, step k - 1)
            assert r.w[k, 0] == pytest.approx(V.w_max * v_term / bat.v_full_pack, rel=1e-9)
        p = 4 * V.d * r.w[k, 0] ** 3 / bat.efficiency
        e = bat.open_circuit(1.0 - q / bat.coulombs)
        i = (e - math.sqrt(e * e - 4 * bat.internal_resistance * p)) / (
            2 * bat.internal_resistance)
        q += i * dt
        e = bat.open_circuit(1.0 - q / bat.coulombs)
    assert r.w[0, 0] == pytest.approx(V.w_max)  # a full pack at rest: V = V_full
    assert r.w[-2, 0] < 0.95 * V.w_max


def test_no_battery_changes_nothing():
    x0 = np.zeros(12)
    x0[4] = 1.0
    a = simulate_loop(V, Thrust(V.m * V.g), config=SimConfig(duration=0.5, actuators="rotors"),
                      x0=x0)
    big = Battery(capacity_mAh=1e9, internal_resistance=0.0, v_full=4.2, v_empty=4.19999)
    b = simulate_loop(V, Thrust(V.m * V.g), x0=x0,
                      config=SimConfig(duration=0.5, actuators="rotors", battery=big))
    assert np.allclose(a.x, b.x, rtol=0, atol=1e-12)


@pytest.mark.parametrize("table, word", [
    ("cells = 0", "battery.cells"), ("capacity_mAh = -1", "battery.capacity_mAh"),
    ("v_empty = 4.3", "v_empty"), ("efficiency = 1.5", "battery.efficiency"),
    ("volts = 12", "volts"),
])
def test_cli_rejects_a_bad_battery(tmp_path, capsys, table, word):
    f = tmp_path / "b.toml"
    f.write_text(f"duration = 1.0\n[battery]\n{table}\n", encoding="utf-8")
    code = main(["simulate", str(f), "--out", str(tmp_path / "o"), "--no-figures"])
    assert code == 2 and word in capsys.readouterr().err


def test_cli_prints_the_hover_endurance_and_exits_3_when_empty(tmp_path, capsys):
    f = tmp_path / "b.toml"
    f.write_text("duration = 5.0\n[initial]\nposition = [0, 0, 1]\n[references]\n"
                 "z = [[0.0, 1.0]]\n[battery]\ncells = 3\ncapacity_mAh = 10\n", encoding="utf-8")
    code = main(["simulate", str(f), "--out", str(tmp_path / "o"), "--no-figures"])
    out = capsys.readouterr().out
    assert "hover endurance" in out and "battery empty at t = " in out
    assert code == 3


def test_battery_api_validation():
    with pytest.raises(InputError, match="cells"):
        Battery(cells=0)
    with pytest.raises(InputError, match="v_empty"):
        Battery(v_empty=4.5)
    with pytest.raises(InputError, match="battery"):
        SimConfig(battery="3S")
