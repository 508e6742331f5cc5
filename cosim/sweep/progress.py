"""The progress bar of a running sweep (rich, on stderr): runs done of all, failed, ETA.

Runs finished before a ``--resume`` count as done from the start;
the ETA is rich's, from the rate of the runs made in this invocation.
"""
from __future__ import annotations

from collections.abc import Mapping

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

#: Statuses counted as failed in the bar.
FAILED = ("failed", "lost", "invalid")


class SweepProgress:
    """``with SweepProgress(total, already, enabled) as bar: bar.advance(status)``.

    Parameters
    ----------
    total : int
        Runs in the sweep.
    already : mapping of str to str
        Run id -> status of the rows that exist before this invocation (resumed, invalid).
    enabled : bool
        Draw the bar (False: nothing is shown).
    """

    def __init__(self, total: int, already: Mapping[str, str], enabled: bool) -> None:
        self.failed = sum(status in FAILED for status in already.values())
        self._progress = Progress(
            TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("runs, {task.fields[failed]} failed"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=Console(stderr=True), disable=not enabled, transient=False,
        )
        self._task = self._progress.add_task("sweep", total=total, completed=len(already), failed=self.failed)

    def __enter__(self) -> SweepProgress:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()

    def advance(self, status: str) -> None:
        """One more run finished with ``status``."""
        self.failed += status in FAILED
        self._progress.update(self._task, advance=1, failed=self.failed)
