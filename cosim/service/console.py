"""What ``cosim run`` shows on stderr while it waits: the run's progress and the nodes' messages.

On a terminal the progress is a rich progress bar (simulated time, samples/s, solve time,
deadline misses) with the nodes' messages printed above it. Elsewhere (a log file, CI) it is
one plain line every :data:`PLAIN_PERIOD_S` and one when the run ends, so a log shows how the
run went without a stream of carriage returns, without a stale last line and without a stale
first one (the recorder's first report, before any sample: the first line waits one period).
"""
from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

from rich.console import Console
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

#: Seconds between two plain progress lines when stderr is not a terminal.
PLAIN_PERIOD_S = 2.0


def start_block(run_id: str, endpoints: dict[str, str], join: str) -> str:
    """The lines ``cosim run`` prints before the first sample: the run id, each node's endpoint
    (``endpoints``: node name to zenoh endpoint) and ``join``, the command that follows the run live."""
    width = max(len(node) for node in endpoints)
    lines = [f"cosim run: run {run_id}", *(f"  {node:<{width}}  listens on {e}" for node, e in endpoints.items()),
             f"  follow it live: {join}"]
    if any("/0.0.0.0:" in e or "/[::]:" in e for e in endpoints.values()):
        lines.append("  (0.0.0.0: every interface; from another host connect to this host's address)")
    return "\n".join(lines)


def progress_text(progress: dict[str, float], duration: float) -> str:
    """One line of the recorder's progress report ``progress`` for a run of ``duration`` [s]."""
    return (
        f"t {progress['t']:.3f}/{duration:.3f} s | {progress['samples_per_s']:.0f} samples/s | "
        f"solve p50 {progress['solve_p50_us']:.0f} us max {progress['solve_max_us']:.0f} us | "
        f"misses {progress['deadline_misses']:.0f}"
    )


class RunConsole:
    """The progress bar and the nodes' messages on one stream, one writer at a time.

    Parameters
    ----------
    samples : int
        Samples the run will take.
    Ts : float
        Sampling period [s].
    enabled : bool
        Show the progress (messages are always shown).
    stream : file, optional
        Where to write; default ``sys.stderr``.
    period : float
        Seconds between two plain lines, and before the first [s].
    """

    def __init__(self, samples: int, Ts: float, enabled: bool, stream: TextIO | None = None,
                 period: float = PLAIN_PERIOD_S) -> None:
        self.samples, self.duration, self.enabled = samples, samples * Ts, enabled
        self._stream = stream if stream is not None else sys.stderr
        self._lock = threading.Lock()
        self._latest: dict[str, float] | None = None
        self._printed: dict[str, float] | None = None
        self._period, self._last_line = period, time.monotonic()
        self._bar: Progress | None = None
        if enabled and self._stream.isatty():
            self._bar = Progress(
                BarColumn(bar_width=20), TaskProgressColumn(), TextColumn("{task.fields[line]}"), TimeElapsedColumn(),
                console=Console(file=self._stream), transient=False,
            )
            self._task = self._bar.add_task("run", total=max(samples, 1), line="waiting for the nodes")
            self._bar.start()

    def message(self, text: str) -> None:
        """Print a node's message (above the bar on a terminal)."""
        with self._lock:
            if self._bar is not None:
                self._bar.console.print(text, markup=False, highlight=False, soft_wrap=True)
            else:
                self._stream.write(text + "\n")
                self._stream.flush()

    def update(self, progress: dict[str, float]) -> None:
        """Take the recorder's latest progress report (fields ``k, t, samples_per_s, ...``)."""
        self._latest = progress

    def refresh(self) -> None:
        """Show the latest progress: the bar, or a plain line if one is due."""
        progress = self._latest
        if not self.enabled or progress is None:
            return
        with self._lock:
            if self._bar is not None:
                self._bar.update(self._task, completed=progress["k"], line=progress_text(progress, self.duration))
            elif progress is not self._printed and time.monotonic() - self._last_line >= self._period:
                self._plain_line(progress)

    def close(self) -> None:
        """End the display: the bar's final state, or the last plain line if not yet shown."""
        self.refresh()
        with self._lock:
            if self._bar is not None:
                self._bar.stop()
            elif self.enabled and self._latest is not None and self._latest is not self._printed:
                self._plain_line(self._latest)

    def _plain_line(self, progress: dict[str, float]) -> None:
        self._stream.write(progress_text(progress, self.duration) + "\n")
        self._stream.flush()
        self._printed, self._last_line = progress, time.monotonic()
