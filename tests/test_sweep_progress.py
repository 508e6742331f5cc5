"""The sweep's progress off a terminal (a log file, CI): plain lines, not a bar that never draws."""
from __future__ import annotations

import io

import pytest

from cosim.sweep.progress import SweepProgress

pytestmark = pytest.mark.unit


def test_off_a_terminal_a_plain_line_at_the_start_after_a_run_when_due_and_at_the_end():
    out = io.StringIO()  # not a terminal
    with SweepProgress(4, {"r0": "ok", "r1": "failed"}, True, stream=out) as bar:
        bar.advance("ok")  # within the period of the first line: no line
        bar.advance("lost")  # the last run: a line
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("sweep: 2/4 runs, 1 failed, ")  # the resumed rows count from the start
    assert lines[1].startswith("sweep: 4/4 runs, 2 failed, ") and len(lines) == 2
    assert "ETA" not in lines[1]


def test_disabled_progress_writes_nothing():
    out = io.StringIO()
    with SweepProgress(2, {}, False, stream=out) as bar:
        bar.advance("ok")
        bar.advance("ok")
    assert out.getvalue() == ""
