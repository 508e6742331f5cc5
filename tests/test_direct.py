"""The direct baselines against theory (exact LQR), each other, finite differences and the box KKT conditions.

LQR truth: for ``x' = A x + B u`` with a piecewise-constant input the exact discretisation
(``scipy.linalg.expm``) and the exact integral of the quadratic cost over each interval
(Van Loan's block exponential) give a discrete LQR problem whose optimum follows from the
Riccati recursion with cross term (n pieces) or from one linear solve (1 piece). The
controllers integrate with RK4 (h = Ts / substeps = 0.025 s here), whose O(h^4) error
bounds the agreement: inputs to 1e-5 relative to their size, cost to 1e-6 relative.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from problems import SYSTEMS, Linear, LogDecay, paper_problem

from controller.direct import DirectOptions, direct_method_names, make_direct_controller
from controller.direct.transcription import Transcription
from controller.errors import ProblemError, StateError
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem

pytestmark = pytest.mark.unit

TIGHT = DirectOptions(tolerance=1e-12, max_iterations=500)
X0 = np.array([1.5, -0.7])


def linear_problem(name: str, n: int = 10) -> OptimalControlProblem:
    A, B, Q, R, P = SYSTEMS[name]
    return OptimalControlProblem(model=Linear(A, B), Q=Q, R=R, P=P, x_ref=np.zeros(2), Ts=0.1, horizon_steps=n)


def van_loan(problem: OptimalControlProblem, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact transition of ``z = (x, u)`` (u held) over ``T`` and ``int_0^T z' blkdiag(Q, R) z``'s matrix."""
    A, B = problem.model.A, problem.model.B
    nx, nu = B.shape
    F = np.zeros((nx + nu, nx + nu))
    F[:nx, :nx], F[:nx, nx:] = A, B
    M = scipy.linalg.block_diag(problem.Q, problem.R)
    E = scipy.linalg.expm(np.block([[-F.T, M], [np.zeros_like(F), F]]) * T)
    Phi = E[nx + nu:, nx + nu:]
    return Phi, Phi.T @ E[: nx + nu, nx + nu:]


def lqr_n_pieces(problem: OptimalControlProblem, x0: np.ndarray) -> tuple[np.ndarray, float]:
    """Optimal inputs (n, nu) and cost of the exact discrete LQR (Riccati with cross term)."""
    nx = problem.nx
    Phi, W = van_loan(problem, problem.Ts)
    Ad, Bd = Phi[:nx, :nx], Phi[:nx, nx:]
    Qd, N, Rd = W[:nx, :nx], W[:nx, nx:], W[nx:, nx:]
    S, gains = problem.P, []
    for _ in range(problem.horizon_steps):
        K = np.linalg.solve(Rd + Bd.T @ S @ Bd, Bd.T @ S @ Ad + N.T)
        S = Qd + Ad.T @ S @ Ad - (Ad.T @ S @ Bd + N) @ K
        gains.append(K)
    x, U = x0, []
    for K in reversed(gains):
        U.append(-K @ x)
        x = Ad @ x + Bd @ U[-1]
    return np.array(U), float(x0 @ S @ x0)


def lqr_one_piece(problem: OptimalControlProblem, x0: np.ndarray) -> tuple[np.ndarray, float]:
    """Optimal constant input (nu,) and cost: J(u) = z' (W + Phi_x' P Phi_x) z, z = (x0, u)."""
    nx = problem.nx
    Phi, W = van_loan(problem, problem.Tp)
    H = W + Phi[:nx].T @ problem.P @ Phi[:nx]
    u = -np.linalg.solve(H[nx:, nx:], H[nx:, :nx] @ x0)
    z = np.concatenate([x0, u])
    return u, float(z @ H @ z)


def exact_cost(problem: OptimalControlProblem, x0: np.ndarray, U: np.ndarray) -> float:
    """Exact cost of the piecewise-constant inputs ``U`` (n, nu) on the linear problem."""
    nx = problem.nx
    Phi, W = van_loan(problem, problem.Ts)
    x, J = x0, 0.0
    for u in U:
        z = np.concatenate([x, u])
        J, x = J + z @ W @ z, Phi[:nx] @ z
    return float(J + x @ problem.P @ x)


@pytest.mark.parametrize("system", sorted(SYSTEMS))
@pytest.mark.parametrize("method", ["SQP-10", "IP-10", "casadi-ipopt-ms10", "casadi-sqp-ms10"])
def test_n_piece_methods_equal_exact_discrete_lqr(system: str, method: str) -> None:
    problem = linear_problem(system)
    U_exact, J_exact = lqr_n_pieces(problem, X0)
    result = make_direct_controller(method, problem, SolverOptions(substeps=4), TIGHT).step(0.0, X0)
    assert result.status == "converged"
    assert np.abs(result.u_hat[:-1] - U_exact).max() <= 1e-5 * (1.0 + np.abs(U_exact).max())
    assert result.cost == pytest.approx(J_exact, rel=1e-6)
    assert result.x[0] == pytest.approx(X0)
    assert result.lam.shape == (problem.horizon_steps + 1, 0)


@pytest.mark.parametrize("system", sorted(SYSTEMS))
def test_nelder_mead_10_stalls_above_the_lqr_optimum_with_an_exact_cost(system: str) -> None:
    # Nelder-Mead's simplex collapses short of the optimum in 10-20 dimensions (it reports
    # success, 1 % to 55 % above the optimum here); what must hold: its cost is the exact cost of
    # its inputs and never below the optimum.
    problem = linear_problem(system)
    _, J_exact = lqr_n_pieces(problem, X0)
    direct = DirectOptions(tolerance=1e-12, max_iterations=100_000)
    result = make_direct_controller("NM-10", problem, SolverOptions(substeps=4), direct).step(0.0, X0)
    assert result.cost == pytest.approx(exact_cost(problem, X0, result.u_hat[:-1]), rel=1e-6)
    assert J_exact * (1 - 1e-6) <= result.cost <= 2.0 * J_exact


@pytest.mark.parametrize("system", sorted(SYSTEMS))
@pytest.mark.parametrize("method", ["SQP-1", "IP-1", "NM-1"])
def test_one_piece_methods_equal_exact_constant_input_optimum(system: str, method: str) -> None:
    problem = linear_problem(system)
    u_exact, J_exact = lqr_one_piece(problem, X0)
    result = make_direct_controller(method, problem, SolverOptions(substeps=4), TIGHT).step(0.0, X0)
    assert np.abs(result.u_hat - u_exact).max() <= 1e-5 * (1.0 + np.abs(u_exact).max())
    assert result.cost == pytest.approx(J_exact, rel=1e-6)


def numpy_cost(x0: np.ndarray, t0: float, U: np.ndarray, substeps: int = 2) -> float:
    """The paper's cost (7)+(19), RK4 on the same grid, written out by hand in numpy."""
    a, b, g, d = 0.25, 0.25, 0.008, 0.008
    Q, R = np.array([10.0, 35.0]), np.array([500.0, 500.0])

    def rhs(t, z, u):
        x1, x2 = z[0], z[1]
        r1, r2 = 10 * np.cos(t) + 100, 10 * np.sin(t) + 50
        dr1, dr2 = -10 * np.sin(t), 10 * np.cos(t)
        ur = np.array([(dr1 - r1 * (a - b * r2)) / r1, (dr2 - r2 * (g * r1 - d)) / r2])  # feed-forward
        c = 5 - np.hypot(x1 - 100, x2 - 51.5)
        cost = Q @ (np.array([x1 - r1, x2 - r2]) ** 2) + R @ ((u - ur) ** 2) + 5e5 * np.exp(-10 * c**2)
        return np.array([x1 * (a - b * x2) + x1 * u[0], x2 * (g * x1 - d) + x2 * u[1], cost])

    z, h, Ts = np.array([x0[0], x0[1], 0.0]), 1e-3 / substeps, 1e-3
    for i, u in enumerate(U):
        for j in range(substeps):
            t = t0 + i * Ts + j * h
            k1 = rhs(t, z, u)
            k2 = rhs(t + h / 2, z + h / 2 * k1, u)
            k3 = rhs(t + h / 2, z + h / 2 * k2, u)
            k4 = rhs(t + h, z + h * k3, u)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    T = t0 + len(U) * Ts
    e = z[:2] - [10 * np.cos(T) + 100, 10 * np.sin(T) + 50]
    return float(z[2] + Q @ e**2)


# A state 2.5 units from the disk, headed into it: the penalty is ~9 % of the optimal cost.
RIDGE_STATE, RIDGE_TIME = np.array([94.0, 47.0]), 0.5


def test_cost_matches_hand_written_rk4_and_gradient_matches_finite_differences() -> None:
    controller = make_direct_controller("SQP-10", paper_problem())
    fun = controller.objective(RIDGE_TIME, RIDGE_STATE)
    rng = np.random.default_rng(3)
    U = np.array([30.0, 3.0] * 10) + rng.normal(0.0, 5.0, 20)
    J, grad = fun(U)
    assert J == pytest.approx(numpy_cost(RIDGE_STATE, RIDGE_TIME, U.reshape(10, 2)), rel=1e-12)
    step = 1e-4
    fd = np.array([(fun(U + step * e)[0] - fun(U - step * e)[0]) / (2 * step) for e in np.eye(20)])
    assert np.abs(grad - fd).max() <= 1e-6 * np.abs(grad).max()


@pytest.mark.parametrize("x, t", [(RIDGE_STATE, RIDGE_TIME), (np.array([95.5, 49.0]), 0.5), (np.array([40.0, 40.0]), 0.0)])
def test_slsqp_and_ipopt_find_the_same_optimum_with_the_penalty(x: np.ndarray, t: float) -> None:
    problem = paper_problem()
    options = DirectOptions(tolerance=1e-10)
    slsqp = make_direct_controller("SQP-10", problem, direct=options).step(t, x)
    ipopt = make_direct_controller("casadi-ipopt-ms10", problem, direct=options).step(t, x)
    without_penalty = Transcription(paper_problem(penalties=()), SolverOptions()).shooting(10)[0]
    penalty_share = 1.0 - float(without_penalty(x, t, ipopt.u_hat[:-1].reshape(-1))) / ipopt.cost
    if x[0] > 90:  # the ridge states: the penalty shapes the optimum
        assert penalty_share > 0.05
    assert slsqp.status == ipopt.status == "converged"
    assert np.abs(slsqp.u_hat - ipopt.u_hat).max() <= 1e-5 * (1.0 + np.abs(ipopt.u_hat).max())
    assert slsqp.cost == pytest.approx(ipopt.cost, rel=1e-9)
    assert slsqp.x == pytest.approx(ipopt.x, rel=1e-7)


@pytest.mark.parametrize("method", ["SQP-10", "IP-10", "NM-1", "casadi-ipopt-ms10", "casadi-sqp-ms10"])
def test_box_is_respected_and_box_kkt_signs_hold(method: str) -> None:
    # Unconstrained, u1 would be ~68 and u2 ~9..14 at x0 = (40, 40): u1 saturates, u2 does not.
    u_min, u_max = np.array([-5.0, -50.0]), np.array([5.0, 50.0])
    problem = paper_problem(u_min=u_min, u_max=u_max, penalties=())
    options = DirectOptions(tolerance=1e-10)
    result = make_direct_controller(method, problem, direct=options).step(0.0, np.array([40.0, 40.0]))
    U = result.u_hat
    assert np.all(U >= u_min - 1e-7) and np.all(U <= u_max + 1e-7)
    pieces = 1 if method.endswith("-1") else 10
    gradient = Transcription(problem, SolverOptions()).shooting(pieces)[1]
    grad = np.asarray(gradient(np.array([40.0, 40.0]), 0.0, U[:-1][:: 10 // pieces].reshape(-1))[1]).reshape(pieces, 2)
    scale = np.abs(grad).max()
    assert U[:-1, 0] == pytest.approx(5.0, abs=1e-6)  # at the upper bound ...
    assert np.all(grad[:, 0] < 0)  # ... where raising u1 would lower the cost: multiplier >= 0
    assert np.all(np.abs(grad[:, 1]) <= 1e-3 * scale)  # interior: stationary
    assert np.all(np.abs(U[:-1, 1]) < 50.0 - 1.0)


@pytest.mark.parametrize("method", ["SQP-10", "IP-10", "NM-10", "casadi-ipopt-ms10", "casadi-sqp-ms10"])
def test_solver_failure_holds_the_shifted_previous_solution(method: str) -> None:
    problem = OptimalControlProblem(model=LogDecay(), Q=[1.0], R=[1.0], P=[1.0], x_ref=[2.0], Ts=0.01, horizon_steps=10)
    controller = make_direct_controller(method, problem)
    first = controller.step(0.0, np.array([1.0]))
    assert not first.fallback and np.all(np.isfinite(first.u_hat))
    failed = controller.step(0.01, np.array([-1.0]))  # every cost is NaN here
    assert failed.fallback
    assert failed.status in ("failed", "non_finite")
    assert np.all(np.isfinite(failed.u))
    # The held input is the previous plan shifted by one sampling period.
    assert failed.u_hat[:-2] == pytest.approx(first.u_hat[1:-1])
    controller.reset()
    again = controller.step(0.0, np.array([1.0]))
    assert again.u == pytest.approx(first.u, rel=1e-6, abs=1e-9)


def test_shift_moves_each_piece_one_interval_later() -> None:
    transcription = Transcription(linear_problem("stable"), SolverOptions())
    U = np.arange(20.0).reshape(10, 2)
    assert transcription.shifted(U) == pytest.approx(np.vstack([U[1:], U[-1:]]))
    assert transcription.shifted(U[:1]) == pytest.approx(U[:1])
    # Five pieces of two intervals: one interval later is still inside each piece.
    assert transcription.shifted(U[:5]) == pytest.approx(U[:5])


def test_names() -> None:
    problem = linear_problem("stable")
    assert direct_method_names(10) == (
        "SQP-1", "IP-1", "NM-1", "SQP-10", "IP-10", "NM-10", "casadi-ipopt-ms10", "casadi-sqp-ms10",
    )
    U = make_direct_controller("SQP-5", problem, direct=TIGHT).step(0.0, X0).u_hat[:-1, 0]
    assert U[0::2] == pytest.approx(U[1::2])  # five pieces, each held two intervals
    assert abs(U[0] - U[2]) > 1e-3
    with pytest.raises(ProblemError, match="did you mean 'SQP-10'"):
        make_direct_controller("SPQ-10", problem)
    with pytest.raises(ProblemError, match="must divide horizon_steps = 10"):
        make_direct_controller("IP-3", problem)
    with pytest.raises(ProblemError, match="use 'casadi-sqp-ms20'"):
        make_direct_controller("casadi-sqp-ms10", linear_problem("stable", n=20))
    with pytest.raises(StateError, match="measured state must have 2 entries"):
        make_direct_controller("NM-1", problem).step(0.0, np.zeros(3))
