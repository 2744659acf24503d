"""No typed timing creeps back into the pages whose run numbers are generated blocks.

A time with its unit (``12.8 ms``, ``about 7 s``, ``3 minutes``) outside the generated blocks
(``<!-- numbers: NAME ... -->``, written by scripts/docs_numbers.py) and outside code fences
is refused unless it is one of the page's definitional uses listed in ``ALLOWED`` below: a
parameter, a default, a limit or a test's bound, each written with the words around it so
that the same number elsewhere on the page is still refused. A measured time belongs in a
generated block (or the sentence says it without the number).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: a number with a unit of time (a range such as ``20-50 ms`` too)
TIMING = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?(?:-\d+(?:\.\d+)?)?\s?"
                    r"(?:ms|us|µs|ns|s|sec|seconds|min|minutes|h|hours)\b")
_BLOCK = re.compile(r"<!-- numbers: ([\w-]+) \(written by.*?<!-- /numbers: \1 -->", re.S)
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)

#: per page, the definitional times (parameters, defaults, limits, tests' bounds), as written
ALLOWED: dict[str, tuple[str, ...]] = {
    "README.md": (
        "against a budget of\n200 ms",              # the lab's budget (bench_lab.py)
        "(one 10 s position flight",                # bench_engine's workload
    ),
    "docs/batch.md": (
        "(`> 10 s`)", "printed as `> 10 s`",        # the study's horizon, as printed
    ),
    "docs/tuning.md": (
        "zero-order hold, h = 0.01 s",              # the thesis's sample time
        "(h = 0.01 s, a = 10 rad/s)",
        "motor lag 10, 20 and\n40 ms (real motors have 20-50 ms",  # STANDARD's motor lags
        "at least 20 ms of\n  motor lag",           # Constraints.model_motor_tau
        "(roll lost at 20 ms)",                     # the STANDARD case's name
        "simulates **5 s of each 10 s experiment**",  # tune(..., horizon=5.0), the thesis run
        "settle in under 3 s",                      # the tested claim on the horizon's cut
    ),
    "docs/controllers.md": (
        "boundary layer in < 0.5 s",                # tests/test_controller_laws.py's bound
        "a 1 m circle (10 s per lap)",              # the compare circle
        "(1 m radius, 10 s per lap, the first 5 s skipped)",
        "20 ms time constant",                      # the rate loop's default kp = 50 1/s
        "to 1e-9 m for 5 s",                        # tests/test_commands.py's hover
        "(r = 1 m, 10 s per lap), a 2 N x 1 N gust for 1 s",  # the compare cases
        "30 steps = 0.3 s horizon",                 # MPC's default horizon
    ),
    "docs/lab.md": (
        "sample time 0.01 s",                       # the scenario's
        "h = 0.01 s`",
        "10 minutes old",                           # the lab's stale-file age
        "a change redrawn within 200 ms",           # the budget
    ),
    "docs/reliability.md": (
        "within 20 s (in",                          # test_reliability_fuzz.py's SECONDS
        "| 0 to 60 s |", "`motor_tau` <= 60 s",     # the schema's range
        "within 10 s is exit 4",                    # the scheduler's timeout
        "exit 4 within 15 s",
        "no worker for 30 s",
        "at most 1 s ahead of its step",            # sitl's MAX_AHEAD_USEC
        "within 10 s.",                             # test_fuzz_surfaces.py's SECONDS
    ),
    "docs/identification.md": (
        "`motor_tau = 0.035 s`",                    # examples/make_motor_log.py's truth
        "at 2000 µs",                               # its PWM range
        "is 24 s at 100 Hz",                        # examples/vehicle_log.csv
        "`motor_tau = 0.03 s`",                     # examples/make_vehicle_log.py's truth
        "on a 60 s log", "(60 s at 200 Hz",   # the tests' logs
        "(a 30 ms lag)",
        "(a 31 s SITL flight, 11 s airborne)",      # pyulog's test log, as it is
        "0.06 s by default",                        # --window's default
        "`--horizon` (1 s)",                        # its default
        "40 seeds of 12 s logs",
        "under 3 s,",                               # the refusal's limit
    ),
    "docs/reproduction.md": (
        "10 s each", "h = 0.01 s",
    ),
    "docs/reports.md": (),
}


def _prose(page: str) -> str:
    """The page without its generated blocks and code fences (their lines kept, empty)."""
    text = (ROOT / page).read_text(encoding="utf-8")
    for pattern in (_BLOCK, _FENCE):
        text = pattern.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    return text


def typed_timings(page: str) -> list[str]:
    """The times with a unit in the page's prose that ``ALLOWED`` does not list, as
    ``page:line: time | line``."""
    text = _prose(page)
    for phrase in ALLOWED[page]:  # blanked, keeping the lines
        text = text.replace(phrase, re.sub(r"[^\n]", " ", phrase))
    lines = text.splitlines()
    out = []
    for m in TIMING.finditer(text):
        line = text.count("\n", 0, m.start())
        out.append(f"{page}:{line + 1}: {m.group(0)} | {lines[line].strip()}")
    return out


@pytest.mark.parametrize("page", sorted(ALLOWED))
def test_no_typed_timing_outside_the_generated_blocks(page):
    found = typed_timings(page)
    assert found == [], (
        "a typed time: write it with scripts/docs_numbers.py (a generated block), say it "
        "without the number, or, if it is a parameter, a default or a limit, add its phrase "
        "to ALLOWED:\n" + "\n".join(found))


@pytest.mark.parametrize("page", sorted(ALLOWED))
def test_every_allowed_phrase_is_still_on_its_page(page):
    """An allowed phrase that left its page is removed from the list, not kept as a hole."""
    text = _prose(page)
    assert [p for p in ALLOWED[page] if p not in text] == []


def test_the_check_finds_a_typed_timing_and_ignores_blocks_and_fences(tmp_path, monkeypatch):
    page = ("the single flight went from 4.9 ms to 2.1 ms; h = 0.01 s.\n"
            "<!-- numbers: x (written by scripts/docs_numbers.py; do not edit) -->\n"
            "took 23 s here\n<!-- /numbers: x -->\n```text\n  in 7.00 s\n```\n"
            "the four loops in about 7 s on 2 cores, 3 to 20 s when busy, 10 minutes\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "x.md").write_text(page, encoding="utf-8")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setitem(ALLOWED, "docs/x.md", ("h = 0.01 s",))
    found = [f.split(": ", 1)[1].split(" |")[0] for f in typed_timings("docs/x.md")]
    assert found == ["4.9 ms", "2.1 ms", "7 s", "20 s", "10 minutes"], found
