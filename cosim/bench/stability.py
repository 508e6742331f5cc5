"""``cosim bench stability``: Section 5, the terminal weight P against the ultimate error.

The ``stabilisation`` scenario (x_ref = (1, 1), the equilibrium of the model with u = 0;
inputs in a box holding 0 inside; no penalty) is run from a few initial states with
``P = p I`` for p over some decades. Theorem 5.8 says ``limsup ||x(t) - x_ref||`` falls below
any epsilon once P is large enough; we measure it as the maximum of ``||x_k - x_ref||`` over
the last part of each run. The runs are tasks of the sweep engine (:func:`cosim.sweep.parallel_map`).
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from cosim.bench.common import LoadWatch, Machine, bench_map
from cosim.scenario import load_scenario
from cosim.uncertainty import open_scenario_plant

P_VALUES = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)
STARTS = ((2.0, 0.5), (0.5, 2.0), (3.0, 3.0))
#: The "last part" of a run over which limsup is taken.
TAIL_FRACTION = 0.2
#: Radius [state units] whose first entry time is reported.
SETTLE_RADIUS = 1e-3


@dataclass(frozen=True)
class StabilityRow:
    """One run: start ``x0``, terminal weight ``p I``.

    Attributes
    ----------
    x0 : tuple of float
    p : float
    limsup : float
        ``max ||x_k - x_ref||`` over the last :data:`TAIL_FRACTION` of the run.
    final_error : float
        ``||x_K - x_ref||`` at the end.
    mean_error : float
        Mean ``||x_k - x_ref||`` over the run.
    settle_s : float
        First time the error is below :data:`SETTLE_RADIUS` [s] (NaN: never).
    fallbacks : int
    median_us : float
        Median solve time [us].
    """

    x0: tuple[float, ...]
    p: float
    limsup: float
    final_error: float
    mean_error: float
    settle_s: float
    fallbacks: int
    median_us: float


@dataclass(frozen=True)
class StabilityReport:
    """The sweep, and whether limsup fell with every step up in P from every start."""

    machine: Machine
    scenario: str
    duration_s: float
    Ts: float
    horizon_steps: int
    tolerance: float
    rows: list[StabilityRow]
    monotone: bool
    plot: str


def run_stability(p_values: Sequence[float] = P_VALUES, starts: Sequence[tuple[float, float]] = STARTS,
                  duration: float | None = None, plot: str | os.PathLike[str] | None = None,
                  scenario_name: str = "stabilisation", workers: int | None = None) -> StabilityReport:
    """Sweep ``P = p I`` over ``p_values`` from every start; optionally plot into ``plot`` (PNG path).

    Parameters
    ----------
    p_values : sequence of float
        Terminal weights, increasing.
    starts : sequence of (float, float)
        Initial states.
    duration : float, optional
        Closed-loop time [s]; default the scenario's.
    workers : int, optional
        Runs at once, on the sweep engine (default 1: one at a time, timings as committed).
    """
    watch = LoadWatch()
    scenario = load_scenario(scenario_name)
    length = duration or scenario.duration
    jobs = [(scenario_name, tuple(x0), float(p), length) for x0 in starts for p in p_values]
    made = bench_map(stability_run, jobs, workers, watch)
    rows = [row for row, _, _ in made]
    errors = {(row.x0, row.p): (t, error) for row, t, error in made}
    monotone = all(
        all(a.limsup > b.limsup for a, b in zip(mine, mine[1:]))
        for mine in ([r for r in rows if r.x0 == tuple(x0)] for x0 in starts)
    )
    drawn = _plot(rows, errors, starts, p_values, plot) if plot is not None else ""
    return StabilityReport(watch.machine(), scenario.name, length, scenario.Ts, scenario.problem.horizon_steps,
                           scenario.solver.tolerance, rows, monotone, drawn)


def stability_run(job: tuple[str, tuple[float, ...], float, float]) -> tuple[StabilityRow, np.ndarray, np.ndarray]:
    """One run on a worker: ``(scenario, x0, p, duration)`` -> its row, the sample times (K,)
    [s] and the error ``||x_k - x_ref||`` (K,)."""
    from controller import make_controller
    from cosim.inprocess import closed_loop

    name, x0, p, length = job
    scenario = load_scenario(name)
    problem = replace(scenario.problem, P=np.eye(scenario.problem.nx) * p)
    controller = make_controller(problem, scenario.solver)
    with open_scenario_plant(scenario) as plant:
        result = closed_loop(controller, plant, np.array(x0, dtype=float), length, scenario.Ts)
    error = np.linalg.norm(result.x[:-1] - result.x_ref, axis=1)
    tail = error[int((1 - TAIL_FRACTION) * len(error)):]
    inside = np.flatnonzero(error < SETTLE_RADIUS)
    row = StabilityRow(
        tuple(x0), float(p), float(tail.max()), float(error[-1]), float(error.mean()),
        float(result.t[inside[0]]) if inside.size else math.nan, result.metrics.fallbacks,
        float(np.median(result.solve_time)) * 1e6,
    )
    return row, result.t[:-1], error


def _plot(rows: Sequence[StabilityRow], errors: dict, starts: Sequence[tuple[float, float]],
          p_values: Sequence[float], path: str | os.PathLike[str]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11.0, 4.2))
    for x0 in starts:
        mine = [r for r in rows if r.x0 == tuple(x0)]
        left.loglog([r.p for r in mine], [r.limsup for r in mine], "o-", label=f"x0 = {tuple(x0)}")
    left.set_xlabel("terminal weight p (P = p I)")
    left.set_ylabel(f"max ||x - x_ref|| over the last {TAIL_FRACTION:.0%} of the run")
    left.set_title("limsup ||x(t) - x_ref|| against P (Theorem 5.8)")
    left.grid(True, which="both", alpha=0.3)
    left.legend(frameon=False)
    first = tuple(starts[0])
    for p in p_values:
        t, e = errors[(first, float(p))]
        right.semilogy(t, np.maximum(e, 1e-16), label=f"p = {p:g}")
    right.set_xlabel("t [s]")
    right.set_ylabel("||x(t) - x_ref||")
    right.set_title(f"error over time from x0 = {first}")
    right.grid(True, which="both", alpha=0.3)
    right.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return os.fspath(path)


def format_stability(report: StabilityReport) -> str:
    """The report as a printed table."""
    lines = ["cosim bench stability: Section 5, Theorem 5.8 (terminal weight P against the ultimate error)",
             *report.machine.header(),
             f"scenario {report.scenario!r}: x_ref = (1, 1) equilibrium, u_ref = 0, u in [-1, 1]^2, no penalty, "
             f"Q = I, R = 0.1 I, Ts = {report.Ts:g} s, N = {report.horizon_steps}, {report.duration_s:g} s per run, "
             f"Newton tolerance {report.tolerance:g}",
             f"limsup = max ||x_k - x_ref|| over the last {TAIL_FRACTION:.0%} of the run; settle = first time the "
             f"error is below {SETTLE_RADIUS:g}", ""]
    lines.append(f"{'x0':>12s} {'p':>8s} {'limsup':>10s} {'final':>10s} {'mean err':>9s} {'settle s':>8s} "
                 f"{'fallb':>5s} {'median us':>9s}")
    for r in report.rows:
        settle = "-" if math.isnan(r.settle_s) else f"{r.settle_s:.2f}"
        lines.append(f"{str(r.x0):>12s} {r.p:8g} {r.limsup:10.3e} {r.final_error:10.3e} {r.mean_error:9.4f} "
                     f"{settle:>8s} {r.fallbacks:5d} {r.median_us:9.1f}")
    lines.append("")
    lines.append(f"limsup falls with every step up in P from every start: {'yes' if report.monotone else 'NO'}")
    if report.plot:
        lines.append(f"plot: {os.path.basename(report.plot)}")
    return "\n".join(lines)
