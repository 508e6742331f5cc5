"""The per-sample budget of the compiled PMP solver: counted in work units, deterministic, anytime.

Every check compares numbers the solver cannot fake: the work it reports against the budget
it was given, two independent runs bit for bit, a run without a budget, the Python twin of
the fine-grid check, and the constraint on the plant's own state.
"""
from __future__ import annotations

from time import perf_counter_ns

import numpy as np
import pytest

from controller import make_controller
from controller.budget import time_budget, work_budget
from controller.check import predicted_margin
from controller.compiled import _theta_matters
from controller.options import SolverOptions
from controller.pmp import HELD_IN_A_ROW
from cosim.scenario import load_scenario
from plants.spec import open_plant

pytestmark = pytest.mark.unit

#: Starts of paper_keepout whose samples near the disk need more work than the default budget.
HARD_STARTS = ([80.75, 51.59], [62.66, 55.36], [90.0, 51.5])


def run(scenario, x0, duration, check=False, **solver):
    """Closed loop of ``scenario`` from ``x0``; per sample (result, fine-grid margin of its plan or None)."""
    sc = load_scenario(scenario, {"run.duration": duration, "run.x0": list(x0),
                                  **{f"controller.solver.{k}": v for k, v in solver.items()}})
    controller = make_controller(sc.problem, sc.solver)
    rows = []
    with open_plant(sc.plant, sc.base_dir) as plant:
        x = plant.reset(np.asarray(sc.x0, dtype=float), 0.0)
        for k in range(int(round(sc.duration / sc.Ts))):
            result = controller.step(k * sc.Ts, x)
            rows.append((result, controller.check_plan() if check else None, x))
            x = plant.step(result.u, sc.Ts)
    return controller, rows


def test_the_default_budget_is_half_the_sampling_period_and_zero_means_none():
    assert time_budget(1e-3, None) == 5e-4
    assert time_budget(1e-3, 0.0) == 0.0
    assert work_budget(0.0, 0.3, 1e4) == 0.0
    assert work_budget(5e-4, 0.5, 1e4) == pytest.approx((5e5 - 1e4) / 0.5)
    assert work_budget(1e-9, 0.5, 1e4) == 1.0  # too small for anything: hold, not "no budget"


@pytest.mark.parametrize("x0", HARD_STARTS)
def test_every_sample_after_the_warm_up_stays_in_its_work_budget_and_the_state_keeps_out(x0):
    # A fixed cost per work unit: the budget in units does not move with the machine's calibration.
    controller, rows = run("paper_keepout", x0, 0.3, ns_per_work=0.45, step_overhead_ns=12000)
    budget = controller._solver.buffer[controller._o["B_WORK_BUDGET"]]
    work = np.array([r.work for r, _, _ in rows])
    assert budget > 0
    assert np.all(work[1:] <= budget), (work[1:].max(), budget)
    margins = [-np.max(r.constraint) for r, _, _ in rows]
    assert min(margins) >= 0.0  # what the budget returns keeps the state out
    # The budget binds: without it, some sample of this start needs more.
    _, free = run("paper_keepout", x0, 0.3, time_budget=0, ns_per_work=0.45, step_overhead_ns=12000)
    assert max(r.work for r, _, _ in free[1:]) > budget


def test_the_work_budget_is_deterministic_bit_for_bit():
    _, first = run("paper_keepout", HARD_STARTS[0], 0.1, ns_per_work=0.45, step_overhead_ns=12000)
    _, second = run("paper_keepout", HARD_STARTS[0], 0.1, ns_per_work=0.45, step_overhead_ns=12000)
    for (a, _, _), (b, _, _) in zip(first, second, strict=True):
        assert a.work == b.work and a.status == b.status and a.candidate == b.candidate
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.lam, b.lam)


def test_a_budget_too_small_for_any_pass_holds_the_shifted_plan():
    _, rows = run("paper_keepout", HARD_STARTS[0], 0.005, time_budget=1e-9)
    (first, _, _), *rest = rows
    assert first.status == "converged"  # the warm-up has no budget
    previous = first
    for result, _, _ in rest:
        assert result.fallback and result.status == "time_budget" and result.candidate == "hold"
        np.testing.assert_array_equal(result.u, previous.u_hat[1])
        previous = result


def test_a_budget_held_sample_after_sample_is_said_once_with_what_to_change(caplog):
    """20 samples in a row on the held plan: one warning naming the budget and the key to raise; a
    run that holds its plan only now and then (the paper's at its default budget) says nothing."""
    with caplog.at_level("WARNING", logger="controller.pmp"):
        _, rows = run("paper", (40.0, 40.0), 0.05, time_budget=1e-9)
    held = [r for r, _, _ in rows if r.candidate == "hold" and r.status == "time_budget"]
    assert len(held) == len(rows) - 1 >= 2 * HELD_IN_A_ROW  # every sample but the warm-up
    said = [record.getMessage() for record in caplog.records if record.name == "controller.pmp"]
    assert len(said) == 1, said
    assert f"ran out on {HELD_IN_A_ROW} samples in a row" in said[0] and "[solver] time_budget" in said[0]
    assert f"warm-up took {rows[0][0].work:.3g}" in said[0]
    caplog.clear()
    with caplog.at_level("WARNING", logger="controller.pmp"):
        _, rows = run("paper", (40.0, 40.0), 0.05)
    longest, streak = 0, 0
    for result, _, _ in rows:
        streak = streak + 1 if result.candidate == "hold" and result.status == "time_budget" else 0
        longest = max(longest, streak)
    assert 0 < longest < HELD_IN_A_ROW  # it holds, but never that long
    assert not [record for record in caplog.records if record.name == "controller.pmp"]


def test_partial_roots_are_applied_only_with_a_plan_that_keeps_out_on_the_fine_grid():
    # The paper's Gaussian in feasible mode at 0.5 ms and a fixed cost per work unit (so the
    # budget does not move with the machine's calibration): its continuations stop short.
    controller, rows = run("paper", (40.0, 40.0), 0.1, check=True, mode="feasible", ns_per_work=0.45, step_overhead_ns=12000)
    partial = [(r, fine) for r, fine, _ in rows if r.status == "partial"]
    assert partial
    for result, fine in partial:
        assert not result.fallback and result.candidate in ("homotopy", "cold")
        assert fine >= 0.0 and result.predicted_fine
        assert result.predicted_margin == pytest.approx(fine, rel=1e-12, abs=1e-12)


def test_the_fine_grid_check_off_the_critical_path_equals_its_python_twin():
    controller, rows = run("paper_keepout", HARD_STARTS[1], 0.05, check=True)
    for result, fine, _ in rows:
        twin = predicted_margin(controller.equations, result.t, result.x, result.lam, controller.options.eval_substeps)
        assert fine == pytest.approx(twin, rel=1e-12, abs=1e-12)


def test_the_homotopy_continues_only_where_theta_enters_the_field():
    keepout = make_controller(load_scenario("paper_keepout").problem, load_scenario("paper_keepout").solver)
    gaussian = make_controller(load_scenario("paper").problem)
    assert not _theta_matters(keepout.equations) and _theta_matters(gaussian.equations)
    # With the barrier alone the homotopy is a third branch: it never stops partway.
    sc = load_scenario("paper_keepout", {"run.x0": HARD_STARTS[0]})
    controller = make_controller(sc.problem, sc.solver)
    tried = 0
    with open_plant(sc.plant, sc.base_dir) as plant:
        x = plant.reset(np.asarray(sc.x0, dtype=float), 0.0)
        for k in range(100):
            result = controller.step(k * sc.Ts, x)
            homotopy = controller.candidate_report()["homotopy"]
            tried += homotopy.tried
            assert not homotopy.partial
            x = plant.step(result.u, sc.Ts)
    assert tried > 0


def test_the_logged_time_covers_the_whole_step():
    sc = load_scenario("paper")
    controller = make_controller(sc.problem, sc.solver)
    x = np.asarray(sc.x0, dtype=float)
    for k in range(50):
        before = perf_counter_ns()
        result = controller.step(k * sc.Ts, x)
        outside = perf_counter_ns() - before
        assert 0 < result.optimizer_time_ns <= result.solve_time_ns <= outside
        x = result.x[1]


@pytest.mark.parametrize("mode, wall", [("lockstep", False), ("realtime", True)])
def test_real_time_runs_also_bound_the_wall_clock(mode, wall):
    assert load_scenario("paper_keepout", {"run.mode": mode}).solver.wall_clock is wall
    assert load_scenario("paper_keepout", {"run.mode": mode, "controller.solver.wall_clock": False}).solver.wall_clock is False


def test_bad_budget_options_are_refused():
    from controller.errors import ProblemError
    with pytest.raises(ProblemError, match="time_budget must be a number >= 0"):
        SolverOptions(time_budget=-1.0)
    with pytest.raises(ProblemError, match="ns_per_work must be a positive number"):
        SolverOptions(ns_per_work=0.0)
