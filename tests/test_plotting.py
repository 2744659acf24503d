"""What a figure draws of a long line keeps the line's envelope."""

import numpy as np
import pytest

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
    # the bar is a category beyond a break, not a value: right of every value, its own tick
    x_bar = bars[0].patches[0].get_x() + 0.5 * bars[0].patches[0].get_width()
    assert bars[0].patches[0].get_x() > 1.0  # the largest settling time
    ticks = dict(zip(settling.get_xticks(), (t.get_text() for t in settling.get_xticklabels())))
    assert ticks[x_bar] == "not settled"
    assert all(x <= 1.0 + 1e-9 for x, text in ticks.items() if text != "not settled")
    assert settling.get_xlim()[1] > x_bar
    assert any(line.get_linestyle() == "--" and 1.0 < line.get_xdata()[0] < x_bar
               for line in settling.get_lines())  # the break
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
    assert u1.max() > 800  # the one-sample kick, against m g = 11.8 N at hover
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


def test_compare_panels_draw_numerical_noise_flat(monkeypatch):
    from types import SimpleNamespace

    from quadlab.report.figures import MIN_SPAN, plot_compare_case

    t = np.linspace(0.0, 5.0, 501)
    x = np.zeros((t.size, 12))
    x[:, 0] = 1e-14 * np.sin(7 * t)  # LQR's noise on x, y and yaw
    x[:, 2] = -3e-15 * np.cos(5 * t)
    x[:, 10] = 2e-14 * np.sin(3 * t)
    x[:, 4] = 1.0 - np.exp(-3 * t)  # the z step
    ref = np.zeros((t.size, 6))
    ref[:, 2] = 1.0
    res = SimpleNamespace(t=t, x=x, reference=ref, u_cmd=np.full((t.size, 4), 11.8),
                          peak_commands=lambda: {"U1": {"rotor_min": 0.0, "rotor_max": 34.6}})
    saved = _capture(monkeypatch)
    plot_compare_case(SimpleNamespace(name="z-step", description="z step"),
                      {("z-step", "lqr"): res}, ("lqr",), "unused.png")
    ax_x, ax_y, ax_z, ax_yaw, ax_path = saved[0].axes[:5]
    for ax in (ax_x, ax_y, ax_yaw):
        lo, hi = ax.get_ylim()
        assert hi - lo >= MIN_SPAN and lo < -1e-14 and hi > 2e-14  # the noise is a flat line
    assert ax_path.get_xlim()[1] - ax_path.get_xlim()[0] >= MIN_SPAN
    lo, hi = ax_z.get_ylim()
    assert lo <= 0.0 and 1.0 <= hi < 1.2  # a real response keeps its own range


def test_simulate_with_figures_prints_no_worker_traceback(tmp_path):
    """The figure workers of two experiments must not inherit the CLI's SIGTERM handler
    (the pool's shutdown would print 'KeyboardInterrupt' tracebacks from each).
    """
    import subprocess
    import sys

    code = "import sys; from quadlab.cli import main; sys.exit(main())"
    out = tmp_path / "results"
    for _ in range(2):  # the race shows often, not always: twice
        proc = subprocess.run([sys.executable, "-c", code, "simulate", "--out", str(out),
                               "--experiment", "z-step", "--experiment", "position"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr and "KeyboardInterrupt" not in proc.stderr
    assert (out / "position-response.png").is_file() and (out / "z-step-inputs.png").is_file()


def _handlers(args):
    import signal

    return [(signal.getsignal(signal.SIGTERM) == signal.SIG_DFL,
             signal.getsignal(signal.SIGINT) == signal.SIG_IGN)]


def test_figure_workers_have_the_default_signal_handlers(monkeypatch, tmp_path):
    import multiprocessing as mp
    import signal
    import threading

    import quadlab.report.figures as figures

    if "fork" not in mp.get_all_start_methods() or threading.active_count() > 1:
        pytest.skip("no fork pool here (no fork, or other threads: figures drawn in-process)")
    monkeypatch.setattr(figures, "_figures_of", _handlers)  # what each worker has

    def on_term(signum, frame):  # like the CLI's
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        got = figures.save_all_figures([object(), object()], tmp_path, workers=2)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert got == [(True, True)] * 2  # SIGTERM default, SIGINT ignored, in each worker


def test_ned_trajectory_is_drawn_east_north_up(monkeypatch):
    from types import SimpleNamespace

    from quadlab.report.figures import plot_trajectory

    x = np.zeros((50, 12))
    x[:, 0] = np.linspace(0.0, 2.0, 50)  # north
    x[:, 2] = np.linspace(0.0, 1.0, 50)  # east
    x[:, 4] = -np.linspace(0.0, 3.0, 50)  # climbing (z down)
    ref = np.zeros((50, 6))
    res = SimpleNamespace(x=x, reference=ref, frame="NED", name="n")
    saved = _capture(monkeypatch)
    plot_trajectory(res, "unused.png")
    ax = saved[0].axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == (
        "East = y_NED [m]", "North = x_NED [m]", "Up = -z_NED [m]")
    xs, ys, zs = ax.get_lines()[0].get_data_3d()
    assert xs[-1] == 1.0 and ys[-1] == 2.0 and zs[-1] == 3.0  # up is up, not mirrored
