"""What a figure draws of a long line keeps the line's envelope."""

import numpy as np

from quadlab.report.figures import shown


def test_shown_keeps_every_peak_and_the_ends():
    rng = np.random.default_rng(4)
    t = np.linspace(0.0, 10.0, 10_001)
    y = np.sin(3 * t) + 0.01 * rng.standard_normal(t.size)
    y[4321] = 7.0  # a one-sample spike (a derivative kick) must survive
    ts, ys = shown(t, y, n=1600)
    assert ts.size <= 1600 + 8
    assert np.all(np.diff(ts) > 0)  # in time order, no duplicates
    assert ys.max() == y.max() and ys.min() == y.min()
    assert (ts[0], ts[-1]) == (t[0], t[-1])
    # over any stretch of 40 samples (longer than a bucket) the drawn line reaches the
    # stretch's extremes somewhere near it: the envelope is the full line's
    for a in range(0, t.size - 40, 997):
        near = (ts >= t[max(a - 15, 0)]) & (ts <= t[min(a + 55, t.size - 1)])
        assert ys[near].max() >= y[a:a + 40].max()
        assert ys[near].min() <= y[a:a + 40].min()


def test_shown_cuts_at_t_max_and_leaves_short_lines_alone():
    t = np.linspace(0.0, 10.0, 101)
    y = t**2
    ts, ys = shown(t, y, t_max=2.0)
    assert ts[-1] == t[21] and ts.size == 22  # one point beyond the window
    ts, ys = shown(t, y)
    np.testing.assert_array_equal(ys, y)


def test_figures_drawn_in_parallel_are_the_ones_drawn_alone(tmp_path):
    from quadlab import load_scenarios, simulate
    from quadlab.report.figures import save_all_figures

    results = [simulate(sc) for sc in load_scenarios("thesis")[:2]]
    alone = save_all_figures(results, tmp_path / "alone", workers=1)
    parallel = save_all_figures(results, tmp_path / "parallel", workers=2)
    assert [p.name for p in alone] == [p.name for p in parallel] and len(alone) >= 4
    for a, b in zip(alone, parallel):
        assert a.read_bytes() == b.read_bytes(), a.name


def _capture(monkeypatch):
    """The matplotlib figures a plot function saves (not written to disk)."""
    from matplotlib.figure import Figure

    saved = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: saved.append(self))
    return saved


def test_study_histograms_show_the_unsettled_members_as_their_own_bar(monkeypatch):
    from types import SimpleNamespace

    from quadlab.report.figures import plot_histograms

    nan = float("nan")
    settle = np.array([0.8, 0.9, nan, 1.0, nan, nan, 7.0])  # 3 never settle; 7 = failed
    metrics = {"z": {"overshoot_pct": np.array([10.0, 12, 11, 9, 13, 12, 50]),
                     "settling_time_2pct": settle, "itae": np.array([0.1, 0.2, 0.3, 0.2, 0.1,
                                                                    0.4, 9.0])}}
    result = SimpleNamespace(stepped_loops=["z"], metrics=metrics, n=7,
                             status=["completed"] * 6 + ["crashed"],
                             study=SimpleNamespace(name="s"), success_rate=lambda: 6 / 7)
    saved = _capture(monkeypatch)
    plot_histograms(result, "unused.png")
    overshoot, settling, itae = saved[0].axes
    bars = [c for c in settling.containers if c.get_label() == "3 not settled"]
    assert bars and bars[0].patches[0].get_height() == 3  # the failed member is not counted
    assert sum(p.get_height() for p in settling.containers[0].patches) == 3  # the settled
    assert any(t.get_text() == "not settled" for t in settling.texts)
    assert settling.get_xlabel() == "settling time 2 % [s]"
    assert overshoot.get_xlabel() == "overshoot [%]" and itae.get_xlabel() == "ITAE [s^2 m]"
    assert "6 completed members" in settling.get_title()
    assert all(ax.get_ylabel() == "members" for ax in saved[0].axes)


def test_envelope_says_its_members_and_units(monkeypatch):
    from quadlab.report.figures import plot_envelope

    saved = _capture(monkeypatch)
    t = np.linspace(0, 1, 11)
    plot_envelope(t, np.vstack([t, 2 * t, 3 * t]), t, "unused.png", "roll", "three")
    ax = saved[0].axes[0]
    assert ax.get_xlabel() == "t [s]" and ax.get_ylabel() == "roll phi [rad]"
    assert "min-max of 3 members" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_u1_panel_is_clipped_around_the_derivative_kick(monkeypatch):
    from types import SimpleNamespace

    from quadlab import load_scenarios, simulate
    from quadlab.report.figures import plot_compare_case, plot_inputs, robust_limits

    res = simulate([s for s in load_scenarios("thesis") if s.name == "z-step"][0])
    u1 = res.u_cmd[:, 0]
    assert u1.max() > 800  # the one-sample kick, against ~20 N hover
    lo, hi, clipped = robust_limits(u1, (0.0, 34.6))
    assert clipped and 34.6 < hi < 50 and lo < 0
    assert robust_limits(np.sin(np.linspace(0, 9, 500)), (-2.0, 2.0))[2] is False
    saved = _capture(monkeypatch)
    plot_inputs(res, "unused.png")
    ax = saved[0].axes[0]
    assert ax.get_ylim()[1] < 50
    assert any("peak 831.8 N" in t.get_text() and "axis clipped" in t.get_text()
               for t in ax.texts)
    case = SimpleNamespace(name="z-step", description="z step")
    plot_compare_case(case, {("z-step", "a"): res, ("z-step", "b"): res}, ("a", "b"),
                      "unused.png")
    axes = saved[1].axes
    time_axes = [a for a in axes if a.get_xlabel() != "x [m]"]  # all but the path from above
    assert len(time_axes) == 5 and all(a.get_xlabel() == "t [s]" for a in time_axes)
    assert all("[" in a.get_ylabel() for a in axes)  # every quantity with its unit
