"""The progress of a running sweep on stderr: runs done of all, failed, elapsed, ETA.

On a terminal it is a rich progress bar. Elsewhere (a log file, CI, a script's pipe) it is one
plain line at the start, one after a finished run at most every :data:`PLAIN_PERIOD_S` and one
at the end, so a log shows how far a long sweep or benchmark has come. Runs finished before a
``--resume`` count as done from the start; the ETA is from the rate of the runs made in this
invocation.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from typing import TextIO

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

#: Statuses counted as failed in the bar.
FAILED = ("failed", "lost", "invalid")
#: Seconds between two plain progress lines when stderr is not a terminal.
PLAIN_PERIOD_S = 10.0


class SweepProgress:
    """``with SweepProgress(total, already, enabled) as bar: bar.advance(status)``.

    Parameters
    ----------
    total : int
        Runs in the sweep.
    already : mapping of str to str
        Run id -> status of the rows that exist before this invocation (resumed, invalid).
    enabled : bool
        Show the progress (False: nothing is shown).
    stream : file, optional
        Where to write; default ``sys.stderr``.
    """

    def __init__(self, total: int, already: Mapping[str, str], enabled: bool, stream: TextIO | None = None) -> None:
        self.total, self.done = total, len(already)
        self.failed = sum(status in FAILED for status in already.values())
        self._stream = stream if stream is not None else sys.stderr
        self._plain = enabled and not self._stream.isatty()
        self._made, self._start, self._last_line = 0, time.monotonic(), -float("inf")
        self._printed: tuple[int, int] | None = None
        self._progress = Progress(
            TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("runs, {task.fields[failed]} failed"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=Console(file=self._stream), disable=not enabled or self._plain, transient=False,
        )
        self._task = self._progress.add_task("sweep", total=total, completed=self.done, failed=self.failed)

    def __enter__(self) -> SweepProgress:
        self._start = time.monotonic()
        self._progress.start()
        if self._plain:
            self._line()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()
        if self._plain and self._printed != (self.done, self.failed):
            self._line()

    def advance(self, status: str) -> None:
        """One more run finished with ``status``."""
        self.failed += status in FAILED
        self.done += 1
        self._made += 1
        self._progress.update(self._task, advance=1, failed=self.failed)
        if self._plain and (time.monotonic() - self._last_line >= PLAIN_PERIOD_S or self.done == self.total):
            self._line()

    def _line(self) -> None:
        elapsed = time.monotonic() - self._start
        eta = f", ETA {elapsed / self._made * (self.total - self.done):.0f} s" if self._made and self.done < self.total else ""
        self._stream.write(f"sweep: {self.done}/{self.total} runs, {self.failed} failed, {elapsed:.0f} s{eta}\n")
        self._stream.flush()
        self._printed, self._last_line = (self.done, self.failed), time.monotonic()
