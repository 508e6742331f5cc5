"""Who steps when, paced by the wall clock: :class:`RealTime`, the Gauss-Seidel step held to its ticks."""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from cosim.execution.algorithm import FixedStep

if TYPE_CHECKING:
    from cosim.execution.execution import Execution

#: The last stretch of a wait for a tick that is spun rather than slept [ns], in the real-time
#: class: a sleep there overshoots by 29 us (median), 92 us (p99), 148 us (p99.9) on the 2-core
#: machine at load 3.6, where a normal thread's overshoots by 99 us, 426 us, 2.7 ms
#: (:data:`TICK_SPIN_NORMAL_NS`: a longer spin cannot catch those, and would take the CPU).
TICK_SPIN_NS = 100_000
TICK_SPIN_NORMAL_NS = 300_000


class WallClock:
    """The ticks of a real-time run: ``origin_ns + (k + 1) * step_ns`` on ``time.perf_counter_ns()``.

    Integer ns from ``k``, so pacing never drifts. The clock starts (:meth:`start`) when the
    first step's control is in: sample 0 is waited for as in lockstep (a controller's first
    solve, or one still leaving its start barrier), so no tick passes before the loop runs.
    """

    def __init__(self, step_ns: int) -> None:
        self.step_ns = step_ns
        self.origin_ns: int | None = None

    def start(self) -> None:
        """Start the ticks now (called once, when control 0 is in)."""
        self.origin_ns = time.perf_counter_ns()

    def tick_ns(self, k: int) -> int | None:
        """The end of sample ``k``'s interval (``time.perf_counter_ns()``), None before :meth:`start`."""
        return None if self.origin_ns is None else self.origin_ns + (k + 1) * self.step_ns


class RealTime:
    """A :class:`FixedStep` whose step ``k`` ends at its tick of the wall clock (:class:`WallClock`).

    After the components' step the algorithm runs ``between`` (work that may wait for the
    tick: a young garbage collection) and sleeps until the tick, its last ``spin_ns`` spun.
    A component that must not wait past the tick (a remote controller) reads ``clock``.

    Parameters
    ----------
    base : FixedStep
        Who steps when within a step, and the step.
    spin_ns : int
        [ns], :data:`TICK_SPIN_NS` in the real-time scheduling class, else :data:`TICK_SPIN_NORMAL_NS`.
    between : callable, optional
    """

    def __init__(self, base: FixedStep, spin_ns: int = TICK_SPIN_NORMAL_NS,
                 between: Callable[[], None] | None = None) -> None:
        self.base, self.spin_ns, self.between = base, spin_ns, between
        self.step_ns = base.step_ns
        self.clock = WallClock(base.step_ns)

    def check(self, execution: Execution) -> None:
        self.base.check(execution)

    def do_step(self, execution: Execution, t_ns: int) -> None:
        self.base.do_step(execution, t_ns)
        tick = self.clock.tick_ns((t_ns - execution.t0_ns) // self.step_ns)
        if self.between is not None:
            self.between()
        if tick is not None:
            sleep_until(tick, self.spin_ns)


def sleep_until(tick_ns: int, spin_ns: int) -> None:
    """Sleep until ``tick_ns`` (``time.perf_counter_ns()``), the last ``spin_ns`` spun."""
    remaining_ns = tick_ns - time.perf_counter_ns()
    if remaining_ns > spin_ns:
        time.sleep((remaining_ns - spin_ns) * 1e-9)
    while time.perf_counter_ns() < tick_ns:
        pass
