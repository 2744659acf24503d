"""The numbers the docs show from a run are what the current code gives (scripts/docs_numbers.py
writes them; here a fresh run must agree within its stated tolerance, timings masked)."""

from __future__ import annotations

import functools
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("docs_numbers",
                                               ROOT / "scripts" / "docs_numbers.py")
numbers = importlib.util.module_from_spec(_spec)
sys.modules["docs_numbers"] = numbers  # its dataclasses look their module up
_spec.loader.exec_module(numbers)


@pytest.mark.parametrize("name", sorted(n for n, g in numbers.GENERATORS.items() if g.in_tests))
def test_a_page_block_agrees_with_a_fresh_run(name):
    for module in numbers.GENERATORS[name].needs:  # an optional dependency (osqp for MPC)
        pytest.importorskip(module)
    page = numbers.read_block(name)
    fresh = numbers.GENERATORS[name].make()
    assert numbers.differences(name, page, fresh) == [], (
        "regenerate with: python scripts/docs_numbers.py " + name)


def test_every_marked_block_has_a_generator():
    marked = set()
    for page in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]:
        marked |= set(re.findall(r"<!-- numbers: ([\w-]+) \(written by",
                                  page.read_text(encoding="utf-8")))
    assert marked == set(numbers.GENERATORS)


def test_the_comparison_catches_a_changed_number_and_ignores_a_timing():
    head = ("case      controller         ts2% max   OS % rms err m max err m    effort  sat s  "
            "chatter  us/step  status")
    row = ("circle    pid                       -      -   0.00315   0.00322       174   0.02"
           "     71.8       12  completed")
    page = f"```text\n{head}\n{row}\n```\n"
    assert numbers.differences("compare", page, page.replace("     12  ", "   1700  ")) == []
    assert numbers.differences("compare", page, page.replace("0.00315", "0.00316")) == []
    changed = numbers.differences("compare", page, page.replace("0.00315", "0.00415"))
    assert changed and "0.00315" in changed[0] and "0.00415" in changed[0]
    assert numbers.differences("compare", page, page.replace("completed", "crashed"))
    tuned = "of 2,000 members (the `--robust` tune took 23 s here):\n| a | 21.34 |\n"
    assert numbers.differences("robust-tuning", tuned, tuned.replace("23 s", "61 s")) == []
    assert numbers.differences("robust-tuning", tuned, tuned.replace("21.34", "20.75"))
    assert numbers.differences("robust-tuning", tuned, tuned.replace("2,000", "2,001"))


def test_a_block_not_run_here_holds_what_its_generator_writes():
    """The install timings take minutes: their block is checked for its text, its numbers
    being timings (tests/test_cold_start.py builds and times the wheel in the suite)."""
    for name, gen in numbers.GENERATORS.items():
        if gen.in_tests:
            continue
        page = numbers.read_block(name)
        assert page.strip() and "T" in gen.mask(page), name
        assert "python scripts/docs_numbers.py " + name in page.replace("\n", " ")


def test_the_pid_nn_verdict_is_written_from_the_numbers(monkeypatch):
    """The plain sentence of docs/pid-nn.md against the retuned PID follows the RMS errors it
    is given (a win, a loss, a tie within 1 %), not a typed conclusion."""
    rms = {"position": (0.66, 0.49, 0.66), "gust": (0.27, 0.20, 0.30),
           "mismatch": (0.13, 0.16, 0.0955)}
    rows = {(case, name): {"rms_position_error": v, "effort": 1.0, "max_position_error": 1.0}
            for case, values in rms.items()
            for name, v in zip(("pid", "pid-retuned", "pid-nn"), values)}
    monkeypatch.setattr(numbers, "_pidnn_run", lambda: (rows, {}))
    text = " ".join(numbers._pidnn_fair().split())
    assert "pid-nn beats the retuned PID on 1 of the 3 cases** (mismatch 0.0955 against 0.160)" \
        in text
    assert "**loses on position and the gust**" in text
    assert "pid-nn loses to it on the gust (0.300 against 0.200)" in text
    assert "beats it on the mismatch" in text
    rows["gust", "pid-nn"] = {**rows["gust", "pid-nn"], "rms_position_error": 0.201}
    assert "ties with it on the gust" in " ".join(numbers._pidnn_fair().split())


def test_a_benchmark_block_masks_its_timings_and_checks_its_counts():
    """The benchmark blocks (run by scripts/docs_numbers.py only) compare the text and the
    numbers that are no timings: members completed, simulations, gains; a time, a ratio of
    times, a rate (whatever its printed width), the date and the load are masked."""
    head = ("`python benchmarks/bench_controllers.py --repeat 2` on this project's 2-core "
            "machine (`python\nscripts/docs_numbers.py bench-controllers`, 2026-12-25, load "
            "average 3.1 at the start):\n\n")
    rows = ("```text\n  pid               1.430    1.00  2000/2000\n"
            "  lqr               2.290    1.60  2000/2000\n```\n")
    page = head + rows
    diff = functools.partial(numbers.differences, "bench-controllers", page)
    assert diff(page.replace("1.430", "9.871").replace("2026-12-25", "2027-01-02")
                .replace("3.1 at", "0.4 at")) == []
    assert diff(page.replace("2000/2000\n  lqr", "1999/2000\n  lqr"))
    tune = ("four loops: 5121 simulations in 7.00 s (1.37 ms each); target <= 10 s: met\n"
            "speed-up 4.6x\n  z kp 13.95 ts2 0.821 s\n")
    diff = functools.partial(numbers.differences, "bench-tune", tune)
    assert diff(tune.replace("7.00 s", "12.31 s").replace("1.37", "2.40")
                .replace("4.6x", "5.1x").replace(": met", ": NOT met")) == []
    assert diff(tune.replace("5121", "5122")) and diff(tune.replace("13.95", "14.5"))
    assert diff(tune.replace("0.821 s", "0.912 s"))  # a settling time is no timing
    envs = "  (a) N single envs       8809 env-steps/s   vector / (a) = 32.1x\n"
    assert numbers.differences("bench-envs", envs, envs.replace(
        "      8809", " 1.267e+04").replace("32.1x", "18.6x")) == []
    assert numbers.differences("bench-envs", envs, envs.replace("(a) N", "(b) N"))
    lab = "  all three figures redrawn   139 ms median (118-207)\n  budget 200 ms: within\n"
    assert numbers.differences("bench-lab", lab, lab.replace("139", "766").replace(
        "118-207", "460-1233").replace("within", "OVER")) == []
    assert numbers.differences("bench-lab", lab, lab.replace("figures", "metrics"))
