"""cosim run's console: plain periodic lines off a terminal, the final state always shown."""
from __future__ import annotations

import io

import pytest

from cosim.service.console import RunConsole, progress_text

pytestmark = pytest.mark.unit


def _report(k: int) -> dict[str, float]:
    return {"k": k, "t": k * 0.001, "samples_per_s": 1000.0, "solve_p50_us": 9.0, "solve_max_us": 80.0,
            "deadline_misses": 0}


def test_off_a_terminal_lines_are_periodic_and_the_last_state_is_printed_at_the_end():
    out = io.StringIO()
    console = RunConsole(samples=2000, Ts=0.001, enabled=True, stream=out, period=3600.0)
    console.update(_report(0))
    console.refresh()           # the recorder's first report, before any sample: no line (it would be stale)
    console.update(_report(20))
    console.refresh()           # within a period of the start: no line
    console.message("[plant] a message")
    console.update(_report(2000))
    console.close()             # the final state, which no periodic line showed
    assert out.getvalue().splitlines() == ["[plant] a message", progress_text(_report(2000), 2.0)]
    every = io.StringIO()
    console = RunConsole(samples=2000, Ts=0.001, enabled=True, stream=every, period=0.0)
    for k in (10, 20):
        console.update(_report(k))
        console.refresh()       # a period (of 0 s) has passed: a line each
    console.close()             # the last line already shows the latest report
    assert every.getvalue().splitlines() == [progress_text(_report(10), 2.0), progress_text(_report(20), 2.0)]
    assert progress_text(_report(2000), 2.0).startswith("t 2.000/2.000 s | 1000 samples/s")


def test_disabled_progress_still_shows_messages_and_no_progress():
    out = io.StringIO()
    console = RunConsole(samples=100, Ts=0.01, enabled=False, stream=out)
    console.update(_report(5))
    console.message("[recorder] hello")
    console.close()
    assert out.getvalue() == "[recorder] hello\n"
