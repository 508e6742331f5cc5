"""The PMP controller on the paper's Lotka-Volterra example: derivation, solvers, contract."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller import make_controller
from controller.check import check_costate, check_field
from cosim.inprocess import closed_loop
from controller.derivation import derive
from controller.errors import ModelError, ProblemError
from controller.options import SolverOptions
from controller.problem import GaussianPenalty, OptimalControlProblem, QuadraticPenalty
from plants.lotka_volterra import LotkaVolterra
from plants.python_model import PythonModelPlant

pytestmark = pytest.mark.unit

ALPHA, BETA, GAMMA, DELTA = 0.25, 0.25, 0.008, 0.008
CENTRE = np.array([100.0, 51.5])


def disk(x):
    return 5 - np.sqrt((x[0] - 100) ** 2 + (x[1] - 51.5) ** 2)


def reference(t):
    return [100 + 10 * np.cos(t), 50 + 10 * np.sin(t)]


def paper_problem(u_ref="feedforward", penalty=True, **changes) -> OptimalControlProblem:
    problem = OptimalControlProblem(
        model=LotkaVolterra(), Q=[10, 35], R=[500, 500], P=[10, 35], x_ref=reference, Ts=1e-3,
        horizon_steps=10, u_ref=u_ref, penalties=(GaussianPenalty(disk, 5e5, 10),) if penalty else (),
    )
    return replace(problem, **changes) if changes else problem


def erratum_field(z, t):
    """Eq. (26) corrected as docs/derivation.md, erratum 1, says; u_ref = 0; written by hand."""
    x1, x2, l1, l2 = z
    u1, u2 = -l1 * x1 / 1000, -l2 * x2 / 1000
    xr1, xr2 = reference(t)
    dist = math.hypot(x1 - 100, x2 - 51.5)
    c = 5 - dist
    dkappa_dc = 5e5 * math.exp(-10 * c * c) * (-20 * c)
    dk1, dk2 = dkappa_dc * -(x1 - 100) / dist, dkappa_dc * -(x2 - 51.5) / dist
    return np.array([
        x1 * (ALPHA - BETA * x2) + x1 * u1,
        x2 * (GAMMA * x1 - DELTA) + x2 * u2,
        -l1 * (ALPHA - BETA * x2 + u1) - GAMMA * l2 * x2 - 2 * 10 * (x1 - xr1) - dk1,
        BETA * l1 * x1 - l2 * (GAMMA * x1 - DELTA + u2) - 2 * 35 * (x2 - xr2) - dk2,
    ])


POINTS = [(40.0, 40.0, 300.0, -20.0), (95.2, 51.5, 30.0, 12.0), (100.0, 46.3, -50.0, 80.0), (104.0, 51.0, 5.0, 5.0)]


@pytest.mark.parametrize("z", POINTS)
def test_derived_field_equals_hand_corrected_eq26(z):
    equations = derive(paper_problem(u_ref=None))
    t = 0.7
    np.testing.assert_allclose(np.array(equations.field(t, z, 1.0)).ravel(), erratum_field(z, t), rtol=1e-12)


@pytest.mark.parametrize("u_ref", ["feedforward", None])
@pytest.mark.parametrize("z", POINTS)
def test_field_is_minus_dH_dx_by_finite_differences(u_ref, z):
    bounded = replace(paper_problem(u_ref=u_ref), u_min=[-0.3, -0.3], u_max=[0.3, 0.3])
    for problem in (paper_problem(u_ref=u_ref), bounded):
        check = check_field(derive(problem), 0.4, z[:2], z[2:])
        assert check.relative_error < 1e-6, check


def test_feedforward_input_holds_the_model_on_the_reference():
    equations = derive(paper_problem())
    model = LotkaVolterra()
    for t in np.linspace(0, 2 * np.pi, 7):
        x_ref, u_ref = (np.array(v).ravel() for v in equations.reference(t))
        x_dot = np.array(model.f(x_ref)) + np.array(model.g(x_ref)) @ u_ref
        x_ref_dot = np.array([-10 * np.sin(t), 10 * np.cos(t)])
        np.testing.assert_allclose(x_dot, x_ref_dot, atol=1e-12)


def test_penalty_gradient_enters_the_costate_as_finite_differences_say():
    problem = paper_problem(u_ref=None)
    with_penalty, without = derive(problem), derive(replace(problem, penalties=()))
    z = np.array([95.3, 51.2, 10.0, 10.0])
    difference = (np.array(with_penalty.field(0.1, z, 1.0)) - np.array(without.field(0.1, z, 1.0))).ravel()
    kappa = lambda x: 5e5 * np.exp(-10 * disk(x) ** 2)  # noqa: E731
    h = 1e-7
    gradient = np.array([(kappa(z[:2] + h * e) - kappa(z[:2] - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(difference[:2], 0.0, atol=1e-9)
    np.testing.assert_allclose(difference[2:], -gradient, rtol=1e-6)


@pytest.mark.parametrize("x", [(40.0, 40.0), (120.0, 60.0), (80.0, 30.0)])
def test_costate_is_the_gradient_of_the_optimal_cost(x):
    check = check_costate(paper_problem(), 0.0, np.array(x))
    assert check.status == "converged"
    assert check.relative_error < 1e-6, check


def _closed_loop(problem, options, x0=(40.0, 40.0), duration=0.05):
    controller = make_controller(problem, options)
    with PythonModelPlant(LotkaVolterra(), rtol=1e-10, atol=1e-10) as plant:
        return closed_loop(controller, plant, np.array(x0), duration, problem.Ts)


def test_compiled_solver_equals_solve_bvp_on_the_same_samples():
    problem = paper_problem()
    # An accuracy comparison, not a real-time run: no budget (8 substeps to 1e-12 need more than 0.5 Ts).
    run = _closed_loop(problem, SolverOptions(substeps=8, tolerance=1e-12, time_budget=0), duration=0.12)
    bvp = make_controller(problem, SolverOptions(method="solve_bvp", bvp_tolerance=1e-8))
    # Lockstep on the same states (the penalty ridge makes independent loops diverge). On
    # the ridge itself (samples 14-35) solve_bvp's mesh exceeds its node limit: the
    # comparison takes the approach and the tracking phase.
    for k in [*range(0, 13, 2), *range(60, 120, 10)]:
        result = bvp.step(run.t[k], run.x[k])
        assert result.status == "converged", (k, result.message)
        np.testing.assert_allclose(result.u, run.u[k], rtol=2e-5, atol=1e-6)
        np.testing.assert_allclose(result.lam[0], run.results[k].lam[0], rtol=2e-5, atol=1e-4)


def test_saturated_inputs_stay_in_the_box_and_satisfy_box_kkt():
    problem = replace(paper_problem(), u_min=[-2.0, -0.05], u_max=[2.0, 0.05])
    equations = derive(problem)
    run = _closed_loop(problem, SolverOptions(), duration=0.02)
    saturated = 0
    for result in run.results:
        assert result.status == "converged"
        assert np.all(result.u_hat >= problem.u_min - 1e-12) and np.all(result.u_hat <= problem.u_max + 1e-12)
        for t, x, lam, u in zip(result.t, result.x, result.lam, result.u_hat):
            h = 1e-6
            grad = np.array([
                (float(equations.hamiltonian(t, x, u + h * e, lam, 1.0))
                 - float(equations.hamiltonian(t, x, u - h * e, lam, 1.0))) / (2 * h) for e in np.eye(2)
            ])
            scale = 1.0 + np.abs(grad).max()
            for i in range(2):
                if u[i] >= problem.u_max[i] - 1e-12:
                    assert grad[i] <= 1e-6 * scale  # H still decreasing: the bound holds u back
                    saturated += 1
                elif u[i] <= problem.u_min[i] + 1e-12:
                    assert grad[i] >= -1e-6 * scale
                    saturated += 1
                else:
                    assert abs(grad[i]) <= 1e-6 * scale
    assert saturated > 0  # the test did exercise the bounds


def test_closed_loop_is_deterministic_and_tracks_the_reference():
    problem = paper_problem()
    first = _closed_loop(problem, SolverOptions(), duration=0.3)
    second = _closed_loop(problem, SolverOptions(), duration=0.3)
    np.testing.assert_array_equal(first.x, second.x)
    np.testing.assert_array_equal(first.u, second.u)
    assert np.all(np.isfinite(first.u))
    # After the approach transient the state sits on the reference (Fig. 3).
    error = np.linalg.norm(first.x[:-1] - first.x_ref, axis=1)
    assert error[100:].max() < 0.05


def test_feasible_mode_picks_a_feasible_root_where_the_fast_mode_cuts_through():
    problem = paper_problem()
    fast = _closed_loop(problem, SolverOptions(), duration=0.014)
    t, x = fast.t[13], fast.x[13]
    fast_root = fast.results[13]
    fast_margin = min(-disk(xi) for xi in fast_root.x)
    assert fast_margin < 0  # the warm-started root's predicted path enters the disk

    feasible = make_controller(problem, SolverOptions(mode="feasible", max_iterations=200))
    result = feasible.step(t, x)
    assert result.candidate in ("homotopy", "cold")
    assert "cheapest feasible" in result.message
    # Its predicted path keeps out of the disk (checked here on the nodes, independently).
    assert min(-disk(xi) for xi in result.x) >= 0
    # The candidate report, decoded from the driver's columns, agrees with the result the
    # driver wrote through other slots: the winner's status and cost, the iterations of all.
    report = feasible.candidate_report()
    winner = report[result.candidate]
    assert winner.tried and winner.usable and winner.margin >= 0
    assert winner.status == result.status and winner.cost == result.cost
    assert sum(row.iterations for row in report.values()) == result.iterations
    assert all(row.tried for row in report.values() if row.usable)


def test_non_finite_state_gets_a_finite_control_and_a_status():
    controller = make_controller(paper_problem(), SolverOptions())
    good = controller.step(0.0, np.array([40.0, 40.0]))
    assert good.status == "converged"
    bad = controller.step(0.001, np.array([np.nan, 40.0]))
    assert bad.fallback and bad.status in ("non_finite", "fallback") and bad.candidate == "hold"
    report = controller.candidate_report()
    assert report["warm"].tried and report["warm"].status == "non_finite"
    assert not any(row.usable for row in report.values())
    assert np.all(np.isfinite(bad.u))
    np.testing.assert_allclose(bad.u, good.u_hat[1])  # the shifted previous solution


def test_time_budget_is_reported_and_the_control_stays_finite():
    controller = make_controller(paper_problem(), SolverOptions(time_budget=1e-9))
    first = controller.step(0.0, np.array([40.0, 40.0]))  # the warm-up: no budget
    assert first.status == "converged"
    result = controller.step(0.001, np.array([40.5, 40.1]))
    assert result.status == "time_budget" and result.fallback
    assert np.all(np.isfinite(result.u))
    np.testing.assert_array_equal(result.u, first.u_hat[1])  # the previous plan, shifted


def test_monotone_penalty_is_offered_and_keeps_out():
    monotone = QuadraticPenalty(disk, weight=1e6, margin=0.5)
    problem = paper_problem(penalties=(monotone,))
    run = _closed_loop(problem, SolverOptions(), duration=0.1)
    distance = np.linalg.norm(run.x - CENTRE, axis=1)
    assert distance.min() >= 5.0  # a steep monotone penalty has no "through" root: it goes around
    assert np.all(np.isfinite(run.u))


def test_bad_problems_are_refused_with_the_argument_named():
    with pytest.raises(ProblemError, match="R must be positive definite"):
        paper_problem(R=[500, 0])
    with pytest.raises(ProblemError, match=r"Q must have shape \(2,\) or \(2, 2\)"):
        paper_problem(Q=[1, 2, 3])
    with pytest.raises(ProblemError, match="R must be diagonal when the input is bounded"):
        paper_problem(R=[[500, 1], [1, 500]], u_min=[-1, -1], u_max=[1, 1])
    with pytest.raises(ProblemError, match="Ts must be a positive"):
        paper_problem(Ts=0.0)
    with pytest.raises(ProblemError, match="horizon_steps must be an integer"):
        paper_problem(horizon_steps=0)


def test_a_model_that_cannot_take_symbols_is_refused_clearly():
    class MathModel(LotkaVolterra):
        def f(self, x):
            return [math.exp(x[0]), x[1]]

    problem = paper_problem(model=MathModel())
    with pytest.raises(ModelError, match="math module"):
        derive(problem)


def test_feasible_mode_keeps_out_of_the_disk_from_the_papers_initial_state():
    problem = paper_problem()
    fast = _closed_loop(problem, SolverOptions(), duration=0.1)
    # The Gaussian's feasible search needs up to 2.5e6 work units (~0.9 ms) a sample here: more
    # than the default budget of 0.5 Ts, within which the state enters (min distance 3.06).
    feasible = _closed_loop(problem, SolverOptions(mode="feasible", time_budget=0), duration=0.1)
    assert np.linalg.norm(fast.x - CENTRE, axis=1).min() < 5.0  # the cheapest root tunnels
    assert np.linalg.norm(feasible.x - CENTRE, axis=1).min() >= 5.0  # feasible-first goes around
    assert feasible.metrics.fallbacks == 0
