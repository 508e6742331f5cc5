"""cosim run's console: plain periodic lines off a terminal, the final state always shown."""
from __future__ import annotations

import io

from cosim.service.console import RunConsole, progress_text


def _report(k: int) -> dict[str, float]:
    return {"k": k, "t": k * 0.001, "samples_per_s": 1000.0, "solve_p50_us": 9.0, "solve_max_us": 80.0,
            "deadline_misses": 0}


def test_off_a_terminal_lines_are_periodic_and_the_last_state_is_printed_at_the_end():
    out = io.StringIO()
    console = RunConsole(samples=2000, Ts=0.001, enabled=True, stream=out)
    console.update(_report(10))
    console.refresh()           # first report: a line at once
    console.update(_report(20))
    console.refresh()           # within PLAIN_PERIOD_S of the first: no line
    console.message("[plant] a message")
    console.update(_report(2000))
    console.close()             # the final state, which no periodic line showed
    assert out.getvalue().splitlines() == [
        progress_text(_report(10), 2.0), "[plant] a message", progress_text(_report(2000), 2.0),
    ]
    assert progress_text(_report(2000), 2.0).startswith("t 2.000/2.000 s | 1000 samples/s")


def test_disabled_progress_still_shows_messages_and_no_progress():
    out = io.StringIO()
    console = RunConsole(samples=100, Ts=0.01, enabled=False, stream=out)
    console.update(_report(5))
    console.message("[recorder] hello")
    console.close()
    assert out.getvalue() == "[recorder] hello\n"
