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
