"""``cosim bench budget``: what a work unit costs on this machine, and whether the budget holds.

The compiled solver counts its work in units (``controller.budget``); the time budget
becomes units through two constants of the machine. This benchmark measures them and checks
them, in one process, one closed loop at a time:

- **Calibration.** Closed loops without a budget from the constraint benchmark's seeded
  random starts, per model, each run twice. Per sample, the smaller of the two (pre-emption
  by other processes removed): the compiled call's wall time over its work (samples
  of at least 10^5 units, where the fixed cost of a call no longer counts) and the step's
  time outside the compiled call. The constants proposed are the largest 99th percentile of
  each over the models: the machine's slow phase (this CPU alternates between two speeds
  ~1.7x apart), not its median.
- **Check.** The same starts with each model's default budget (half its Ts) and the constants
  in effect, each start run twice: per sample the smaller of the two step times (which
  removes pre-emption by other processes), then per model the worst, the median, the samples
  over the budget, the worst's ratio to the budget, and whether the state kept out.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller import make_controller
from controller.budget import NS_PER_WORK, STEP_OVERHEAD_NS
from cosim.bench.common import LoadWatch, Machine
from cosim.bench.constraints import MODELS, SEED, with_choices
from cosim.scenario import load_scenario
from cosim.uncertainty import open_scenario_plant

#: Starts per model, by default.
STARTS = 12
#: Closed-loop time per start [s], by model: the approach, where the work is (else the scenario's).
DURATIONS = {"lotka_volterra": 0.3, "vehicle": 4.0, "crane": 2.0}
#: Samples of at least this much work calibrate the cost of a unit.
HEAVY = 1e5


def _scenario(model: str):
    formulations, _ = MODELS[model]
    return with_choices(load_scenario(formulations[0].scenario))


def _loop(controller, run) -> np.ndarray:
    """One closed loop; per sample (work, compiled call [ns], whole step [ns], state margin), shape (K, 4)."""
    controller.reset()
    rows = []
    with open_scenario_plant(run) as plant:
        x = plant.reset(np.asarray(run.x0, dtype=float), 0.0)
        for k in range(int(round(run.duration / run.Ts))):
            result = controller.step(k * run.Ts, x)
            margin = -float(np.max(result.constraint)) if result.constraint.size else math.inf
            rows.append((result.work, result.optimizer_time_ns, result.solve_time_ns, margin))
            x = plant.step(result.u, run.Ts)
    return np.array(rows, dtype=float)


def _smaller_of_two(controller, run) -> np.ndarray:
    """:func:`_loop` twice; per sample the smaller compiled-call and step times (the work is the same)."""
    first, second = _loop(controller, run), _loop(controller, run)
    first[:, 1:3] = np.minimum(first[:, 1:3], second[:, 1:3])
    return first


@dataclass(frozen=True)
class CalibrationRow:
    """One model's samples without a budget.

    Attributes
    ----------
    model : str
    samples, heavy : int
        Samples, and those of at least :data:`HEAVY` work units.
    ns_median, ns_p99, ns_max : float
        Wall time of a work unit in the compiled call over the heavy samples [ns].
    overhead_median_us, overhead_p99_us : float
        Step time outside the compiled call over the heavy samples [us] (what the samples
        that can reach the budget add to it: the result, and the message when roots competed).
    max_work : float
        The largest sample's work [units].
    """

    model: str
    samples: int
    heavy: int
    ns_median: float
    ns_p99: float
    ns_max: float
    overhead_median_us: float
    overhead_p99_us: float
    max_work: float


@dataclass(frozen=True)
class CheckRow:
    """One model's samples with its default budget and the constants in effect.

    Attributes
    ----------
    model : str
    Ts_ms, budget_us : float
        Sampling period [ms] and the budget, half of it [us].
    samples : int
        Samples after each start's warm-up (the first sample has no budget).
    worst_us, median_us, p99_us : float
        Step time, the smaller of two repeats per sample [us].
    worst_raw_us : float
        The worst of the first repeat alone [us].
    over : int
        Samples whose step (smaller of two) exceeded the budget.
    warm_up_us : float
        The longest warm-up (first sample) [us].
    kept : int
        Starts whose state kept every constraint.
    starts : int
    """

    model: str
    Ts_ms: float
    budget_us: float
    samples: int
    worst_us: float
    median_us: float
    p99_us: float
    worst_raw_us: float
    over: int
    warm_up_us: float
    kept: int
    starts: int

    @property
    def ratio(self) -> float:
        """Worst step over the budget."""
        return self.worst_us / self.budget_us


@dataclass(frozen=True)
class BudgetReport:
    """The calibration, the constants it proposes and in effect, and the check."""

    machine: Machine
    calibration: list[CalibrationRow]
    proposed_ns_per_work: float
    proposed_overhead_ns: float
    ns_per_work: float
    overhead_ns: float
    check: list[CheckRow]


def run_budget(starts: int = STARTS, seed: int = SEED, models: Sequence[str] | None = None) -> BudgetReport:
    """Calibrate and check on ``starts`` seeded random starts of each model (default: every model)."""
    watch = LoadWatch()
    calibration, check = [], []
    for model in models or MODELS:
        sc = _scenario(model)
        _, sampler = MODELS[model]
        rng = np.random.default_rng(seed)
        duration = DURATIONS.get(model, sc.duration)
        runs = [sc.with_overrides({"run.x0": sampler(rng), "run.duration": duration}) for _ in range(starts)]
        free = make_controller(sc.problem, sc.with_overrides({"controller.solver.time_budget": 0}).solver)
        rows = np.concatenate([_smaller_of_two(free, run) for run in runs])
        watch.sample()
        heavy = rows[rows[:, 0] >= HEAVY]
        per_unit = heavy[:, 1] / heavy[:, 0] if len(heavy) else np.array([math.nan])
        outside = (heavy[:, 2] - heavy[:, 1]) / 1e3 if len(heavy) else np.array([math.nan])
        calibration.append(CalibrationRow(
            model, len(rows), len(heavy), float(np.median(per_unit)), float(np.percentile(per_unit, 99)),
            float(per_unit.max()), float(np.median(outside)), float(np.percentile(outside, 99)), float(rows[:, 0].max())))
        bounded = make_controller(sc.problem, sc.solver)
        steps, raw, warm, kept = [], [], [], 0
        for run in runs:
            first, second = _loop(bounded, run), _loop(bounded, run)
            step = np.minimum(first[:, 2], second[:, 2])
            warm.append(step[0])
            steps.append(step[1:])
            raw.append(first[1:, 2])
            kept += bool(np.all(first[:, 3] >= 0))
        watch.sample()
        step, raw_all = np.concatenate(steps) / 1e3, np.concatenate(raw) / 1e3
        budget_us = 1e6 * bounded.time_budget
        check.append(CheckRow(model, 1e3 * sc.Ts, budget_us, len(step), float(step.max()), float(np.median(step)),
                              float(np.percentile(step, 99)), float(raw_all.max()), int(np.sum(step > budget_us)),
                              float(max(warm)) / 1e3, kept, starts))
    return BudgetReport(
        machine=watch.machine(), calibration=calibration,
        proposed_ns_per_work=max(r.ns_p99 for r in calibration),
        proposed_overhead_ns=1e3 * max(r.overhead_p99_us for r in calibration),
        ns_per_work=NS_PER_WORK, overhead_ns=STEP_OVERHEAD_NS, check=check)


def format_budget(report: BudgetReport) -> str:
    """The two tables and the constants."""
    lines = [*report.machine.header(), "",
             "calibration: no budget; over samples of >= 1e5 units, the wall time of a work unit and the step's time "
             "outside the compiled call",
             f"{'model':16s} {'samples':>7s} {'heavy':>6s} {'ns/unit med':>11s} {'p99':>6s} {'max':>6s} "
             f"{'outside med us':>14s} {'p99':>6s} {'max work':>10s}"]
    for r in report.calibration:
        lines.append(f"{r.model:16s} {r.samples:7d} {r.heavy:6d} {r.ns_median:11.3f} {r.ns_p99:6.3f} {r.ns_max:6.3f} "
                     f"{r.overhead_median_us:14.1f} {r.overhead_p99_us:6.1f} {r.max_work:10.3g}")
    lines += ["",
              f"proposed: NS_PER_WORK = {report.proposed_ns_per_work:.3f} ns, STEP_OVERHEAD_NS = "
              f"{report.proposed_overhead_ns:.0f} ns (the largest p99 of the models)",
              f"in effect (controller/budget.py): NS_PER_WORK = {report.ns_per_work:.3f} ns, STEP_OVERHEAD_NS = "
              f"{report.overhead_ns:.0f} ns",
              "",
              "check: each model's default budget (Ts / 2), the constants in effect; step time = the smaller of two "
              "repeats per sample, after each start's warm-up",
              f"{'model':16s} {'Ts ms':>6s} {'budget us':>9s} {'samples':>7s} {'median us':>9s} {'p99':>7s} "
              f"{'worst':>7s} {'worst/budget':>12s} {'over':>5s} {'raw worst':>9s} {'warm-up':>8s} {'kept out':>8s}"]
    for r in report.check:
        lines.append(f"{r.model:16s} {r.Ts_ms:6.1f} {r.budget_us:9.0f} {r.samples:7d} {r.median_us:9.1f} "
                     f"{r.p99_us:7.1f} {r.worst_us:7.1f} {r.ratio:12.2f} {r.over:5d} {r.worst_raw_us:9.1f} "
                     f"{r.warm_up_us:8.0f} {r.kept:4d}/{r.starts:<3d}")
    return "\n".join(lines)
