"""do-mpc on our problem against an exact discrete optimum, our cost functions and the box.

LQR truth: do-mpc discretises ``x' = A x + B u`` (u held over each interval) by Radau
collocation of degree 2 on one element, i.e. the two-stage Radau IIA method, a linear map
``x_{k+1} = Ad x_k + Bd u_k`` computed here from its Butcher tableau; its objective is
``sum_k Ts L(t_k, x_k, u_k) + ||x_n - x_ref(t_n)||_P^2`` (lterm scaled by ``Ts``, evaluated at
each interval's start). That discrete problem is a linear least-squares problem in the inputs,
solved here exactly (with the box: bounded least squares). IPOPT solves the unconstrained QP
in a few Newton steps, so the inputs agree to rounding (1e-7 relative asserted, 2e-10 seen);
with an active box the interior-point iterate stops at IPOPT's default ``tol = 1e-8`` and its
bound relaxation of 1e-8, so 1e-6. The readings do-mpc's traps invite are far outside that: an
unscaled ``lterm`` moves the inputs by 0.4-1, references one node late by 0.15-0.2.
"""
from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
import scipy.optimize
from problems import SYSTEMS, Linear, LogDecay, paper_problem

from controller.derivation import derive
from controller.direct import DirectOptions, direct_method_names, make_direct_controller, peer_method_names
from controller.direct.do_mpc import DoMPCController
from controller.errors import ProblemError, StateError
from controller.options import SolverOptions
from controller.problem import GaussianPenalty, OptimalControlProblem

pytestmark = pytest.mark.process

A, B, Q, R, P = SYSTEMS["unstable"]  # two inputs, B invertible: the feed-forward input exists; diagonal weights
TS, N, T0 = 0.1, 10, 0.4
X0 = np.array([1.5, -0.7])
BOX = (np.array([-2.0, -0.5]), np.array([2.0, 0.5]))  # u2 saturates (unconstrained it reaches 1.9-2.4)


def x_ref(t):
    return [np.sin(2 * t) + 0.5, np.cos(t)]


def x_ref_dot(t):
    return np.array([2 * np.cos(2 * t), -np.sin(t)])


def u_ref_ramp(t):
    return [0.3 * t, -0.2]


def u_ref_feedforward(t):
    """``g^+ (x_ref' - f(x_ref))`` of the linear model, by hand."""
    return np.linalg.solve(B.T @ B, B.T @ (x_ref_dot(t) - A @ np.asarray(x_ref(t))))


U_REFS = {"ramp": (u_ref_ramp, u_ref_ramp), "feedforward": ("feedforward", u_ref_feedforward)}


def linear_problem(u_ref: str, box: bool = False) -> OptimalControlProblem:
    bounds = dict(u_min=BOX[0], u_max=BOX[1]) if box else {}
    return OptimalControlProblem(model=Linear(A, B), Q=Q, R=R, P=P, x_ref=x_ref, u_ref=U_REFS[u_ref][0],
                                 Ts=TS, horizon_steps=N, **bounds)


def radau_iia(h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` of two-stage Radau IIA (c = 1/3, 1) on ``x' = A x + B u`` over one step ``h``."""
    a, b = np.array([[5 / 12, -1 / 12], [3 / 4, 1 / 4]]), np.array([[3 / 4, 1 / 4]])
    nx = A.shape[0]
    stages = np.eye(2 * nx) - h * np.kron(a, A)
    Kx = np.linalg.solve(stages, np.kron(np.ones((2, 1)), A))
    Ku = np.linalg.solve(stages, np.kron(np.ones((2, 1)), B))
    combine = h * np.kron(b, np.eye(nx))
    return np.eye(nx) + combine @ Kx, combine @ Ku


def discrete_optimum(u_ref, *, stage_weight: float = TS, node_shift: int = 0, box=None) -> np.ndarray:
    """Inputs (N, nu) minimising do-mpc's discrete objective, as weighted least squares in U."""
    Ad, Bd = radau_iia(TS)
    nx, nu = Bd.shape
    times = T0 + TS * (np.arange(N + 1) + node_shift)
    rows, rhs = [], []
    free, forced = np.eye(nx), np.zeros((nx, N * nu))  # x_k = free x0 + forced U
    for k in range(N + 1):
        w = np.sqrt(P) if k == N else np.sqrt(stage_weight * np.asarray(Q))
        rows.append(w[:, None] * forced)
        rhs.append(w * (np.asarray(x_ref(times[k])) - free @ X0))
        if k < N:
            pick = np.zeros((nu, N * nu))
            pick[:, k * nu:(k + 1) * nu] = np.eye(nu)
            w = np.sqrt(stage_weight * np.asarray(R))
            rows.append(w[:, None] * pick)
            rhs.append(w * np.asarray(u_ref(times[k])))
            forced, free = Ad @ forced, Ad @ free
            forced[:, k * nu:(k + 1) * nu] += Bd
    M, d = np.vstack(rows), np.concatenate(rhs)
    if box is None:
        return np.linalg.lstsq(M, d, rcond=None)[0].reshape(N, nu)
    bounds = (np.tile(box[0], N), np.tile(box[1], N))
    return scipy.optimize.lsq_linear(M, d, bounds=bounds, method="bvls", tol=1e-14).x.reshape(N, nu)


@pytest.mark.parametrize("u_ref", sorted(U_REFS))
def test_first_control_equals_the_exact_discrete_optimum(u_ref: str) -> None:
    numeric = U_REFS[u_ref][1]
    exact = discrete_optimum(numeric)
    result = make_direct_controller("do-mpc", linear_problem(u_ref)).step(T0, X0)
    assert result.status == "converged"
    error = np.abs(result.u_hat[:-1] - exact).max()
    tolerance = 1e-7 * (1.0 + np.abs(exact).max())
    assert error <= tolerance
    assert result.u == pytest.approx(exact[0], abs=tolerance)
    # The test tells the traps apart: lterm not scaled by Ts, or the references one node late.
    assert np.abs(discrete_optimum(numeric, stage_weight=1.0) - exact).max() > 1e4 * tolerance
    assert np.abs(discrete_optimum(numeric, node_shift=1) - exact).max() > 1e4 * tolerance


@pytest.mark.parametrize("u_ref", sorted(U_REFS))
def test_input_box_holds_and_gives_the_bounded_optimum(u_ref: str) -> None:
    exact = discrete_optimum(U_REFS[u_ref][1], box=BOX)
    result = make_direct_controller("do-mpc", linear_problem(u_ref, box=True)).step(T0, X0)
    U = result.u_hat[:-1]
    assert result.status == "converged"
    assert np.all(U >= BOX[0] - 1e-7) and np.all(U <= BOX[1] + 1e-7)  # IPOPT relaxes bounds by 1e-8
    assert np.abs(U[:, 1] - BOX[1][1]).min() <= 1e-6  # the box is active
    assert np.abs(U - exact).max() <= 1e-6 * (1.0 + np.abs(exact).max())


# Near the disk (C = -0.15), headed for it: the Gaussian penalty is about 30 % of the cost.
NEAR_DISK, NEAR_DISK_TIME = np.array([95.5, 49.0]), 0.5


def node_cost(problem: OptimalControlProblem, t: float, X: np.ndarray, U: np.ndarray) -> float:
    """Our left-rectangle cost of the node states X (n+1, nx) and inputs U (n, nu), from the derivation."""
    equations, n, Ts = derive(problem), problem.horizon_steps, problem.Ts
    times = t + Ts * np.arange(n + 1)
    running = sum(Ts * float(equations.cost_integrand(times[k], X[k], U[k], 1.0)) for k in range(n))
    error = X[n] - np.asarray(equations.reference(times[n])[0]).reshape(-1)
    return running + float(error @ problem.P @ error)


def test_objective_is_our_cost_of_its_own_prediction_penalty_included() -> None:
    problem = paper_problem()
    controller = DoMPCController(problem, options=SolverOptions())
    result = controller.step(NEAR_DISK_TIME, NEAR_DISK)
    assert result.status == "converged"
    X, U = result.x, result.u_hat[:-1]
    ours = node_cost(problem, NEAR_DISK_TIME, X, U)
    assert result.cost == pytest.approx(ours, rel=1e-10)
    assert controller.mpc.solver_stats["iterations"]["obj"][-1] == pytest.approx(ours, rel=1e-10)  # IPOPT's own
    without_penalty = node_cost(paper_problem(penalties=()), NEAR_DISK_TIME, X, U)
    assert 1.0 - without_penalty / ours > 0.2
    assert X[0] == pytest.approx(NEAR_DISK)
    assert result.lam.shape == (problem.horizon_steps + 1, 0)
    assert 0 < result.optimizer_time_ns < result.solve_time_ns


def test_no_warning_at_setup_nor_first_step_and_the_import_stays_lazy() -> None:
    # do-mpc warns (and then sleeps 2 s / 5 s) about an unset rterm and an unset initial guess.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_direct_controller("do-mpc", linear_problem("ramp")).step(T0, X0)
    code = "import sys, controller.direct; print('do_mpc' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"


def test_solver_failure_holds_the_shifted_previous_solution_and_reset_repeats_the_first_step() -> None:
    # do-mpc's collocation never evaluates the model at the measured state, but its lterm does:
    # log(x) in a penalty makes the objective NaN at x = -1.
    log_penalty = GaussianPenalty(lambda x: np.log(x[0]), 1.0, 1.0, "log")
    problem = OptimalControlProblem(model=LogDecay(), Q=[1.0], R=[1.0], P=[1.0], x_ref=[2.0], Ts=0.01,
                                    horizon_steps=10, penalties=(log_penalty,))
    controller = make_direct_controller("do-mpc", problem)
    first = controller.step(0.0, np.array([1.0]))
    assert first.status == "converged"
    failed = controller.step(0.01, np.array([-1.0]))
    assert failed.status == "failed" and failed.fallback
    assert np.all(np.isfinite(failed.u))
    assert failed.u_hat[:-2] == pytest.approx(first.u_hat[1:-1])
    assert controller.step(0.02, np.array([1.0])).status == "converged"  # warm start restored
    controller.reset()
    assert controller.step(0.0, np.array([1.0])).u == pytest.approx(first.u, rel=1e-9)


def test_iteration_cap_is_a_status_and_names_and_misuse() -> None:
    capped = make_direct_controller("do-mpc", paper_problem(), direct=DirectOptions(max_iterations=1))
    assert capped.step(NEAR_DISK_TIME, NEAR_DISK).status == "max_iterations"
    assert peer_method_names() == ("do-mpc",)
    assert "do-mpc" not in direct_method_names(10)  # the paper's tables keep their method lists
    with pytest.raises(ProblemError, match="did you mean 'do-mpc'"):
        make_direct_controller("do-mcp", linear_problem("ramp"))
    with pytest.raises(StateError, match="not finite"):
        capped.step(0.0, np.array([np.nan, 40.0]))
