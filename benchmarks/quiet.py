"""A quiet machine between a benchmark's runs: wait until the load average has fallen.

The machines are shared and a benchmark's own processes lift the 1-minute load average: a
benchmark of several runs waits before each one until the load is below :data:`QUIET`, so
every run starts on a quiet machine and the load printed after it is the run's own.
"""
from __future__ import annotations

import os
import time

#: The 1-minute load average [runnable tasks] a run waits for.
QUIET = 0.3


def wait_quiet(threshold: float = QUIET, cap_s: float = 300.0) -> float:
    """Sleep until the 1-minute load average is below ``threshold`` (at most ``cap_s`` [s]); return it."""
    give_up = time.monotonic() + cap_s
    while (load := os.getloadavg()[0]) >= threshold and time.monotonic() < give_up:
        time.sleep(2.0)
    return load
