"""The per-sample budget: from seconds to the compiled solver's work units.

Every model call of the compiled solver adds its weight to a work counter
(:func:`controller.compiled.work_weights`), so a sample's work is a deterministic number
and a budget counted in it keeps lockstep runs bit for bit equal to in-process runs. A
time budget becomes a work budget through two constants of the machine, measured by
``cosim bench budget`` in the machine's slow phase (this CPU alternates between two
speeds, ~1.7x apart, whatever the load) and written here with that benchmark's output
(``benchmarks/budget.txt``): the wall time of one work unit and the step's fixed cost
outside the solver's counted work (the Python call, the buffer, the result).
"""
from __future__ import annotations

#: Wall time of one work unit [ns] on the machine the defaults were measured on (AMD EPYC,
#: 2 cores; benchmarks/budget.txt): the largest p99 over the models in its slow phase was
#: 0.467 ns (0.31 in its fast phase), rounded up. Another machine: ``cosim bench budget``.
NS_PER_WORK = 0.5

#: Wall time of a step outside the counted work [ns]: the p99 over samples that can reach the
#: budget was 15 us in the fast phase, so ~26 us in the slow one (benchmarks/budget.txt).
STEP_OVERHEAD_NS = 25_000.0


def time_budget(Ts: float, asked: float | None) -> float:
    """The budget per sample [s]: ``asked``, or half the sampling period ``Ts`` [s] if None; 0: none."""
    return 0.5 * Ts if asked is None else float(asked)


def work_budget(budget_s: float, ns_per_work: float, overhead_ns: float) -> float:
    """Work units that fit in ``budget_s`` [s] after the step's fixed cost; 0 (none) if ``budget_s`` is 0.

    Never below one work unit for a positive budget, so that a budget too small for
    anything still means "return the previous plan", not "no budget".
    """
    if budget_s <= 0:
        return 0.0
    return max(1.0, (1e9 * budget_s - overhead_ns) / ns_per_work)
