"""The margins ``quadlab tune`` prints are those of the loop model its constraints apply to
(the robust loop model: at least 20 ms of motor lag, one more period of delay), and it says
so; with ``--nominal`` they are the scenario's own loop model's."""

import re

import pytest

from quadlab import Vehicle, load_scenarios
from quadlab.cli import main
from quadlab.config.gains import load_gains_file
from quadlab.tuning import Constraints
from quadlab.tuning.frequency import loop_model, margins

V = Vehicle.preset("benigno2015")


def _tune(tmp_path, capsys, *args):
    out = tmp_path / "gains.toml"
    code = main(["tune", "--loops", "roll", *args, "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    (g,) = [load_scenarios("thesis", load_gains_file(out))[0].controller.roll]
    # the tuned row of the table: tuned kp ki kd N b c OS ts2 ITAE GM PM DM Ms rotors status
    (row,) = [ln.split() for ln in text.splitlines() if ln.split()[:1] == ["tuned"]]
    (said,) = [ln for ln in text.splitlines() if ln.startswith("margins (GM, PM, DM, Ms)")]
    return g, row, said


@pytest.mark.parametrize("nominal", [False, True])
def test_the_printed_margins_are_of_the_constrained_loop_model(tmp_path, capsys, nominal):
    g, row, said = _tune(tmp_path, capsys, *(["--nominal"] if nominal else []))
    own = loop_model(V, "roll", "ENU", g.h)  # the thesis scenario: ideal actuators, no delay
    constraints = Constraints.nominal() if nominal else Constraints()
    model = constraints.robust_model(own)
    expected = margins(g, model)
    assert model.describe() in said
    assert row[12] == format(expected.delay_margin_s, ".3g")
    assert row[13] == format(expected.peak_sensitivity, ".2f")
    if nominal:
        assert model == own and not re.search("motor lag|control delay", said)
    else:
        # the constrained model is not the scenario's (whose margins the table printed
        # before), and the printed margins meet the limits the search applied to them
        assert "motor lag 0.02 s" in said and "control delay 1 sample(s)" in said
        assert format(margins(g, own).delay_margin_s, ".3g") != row[12]
        assert expected.delay_margin_s >= constraints.min_delay_margin_periods * g.h - 1e-12
        assert expected.peak_sensitivity <= constraints.max_sensitivity + 1e-9
