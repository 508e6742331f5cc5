"""LQR truth: on linear plants the PMP solution is the finite-horizon Riccati solution.

For x' = A x + B u, cost int x'Qx + u'Ru + x(T)'P x(T), the co-state is lam = 2 S(t) x and
the control u = -R^-1 B' S(t) x, with -S' = A'S + SA - S B R^-1 B' S + Q, S(T) = P.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller import make_controller
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem

pytestmark = pytest.mark.unit


@dataclass(frozen=True)
class Linear:
    A: np.ndarray
    B: np.ndarray

    @property
    def state_names(self):
        return tuple(f"x{i}" for i in range(self.A.shape[0]))

    @property
    def input_names(self):
        return tuple(f"u{i}" for i in range(self.B.shape[1]))

    def f(self, x):
        return [sum(self.A[i, j] * x[j] for j in range(self.A.shape[0])) for i in range(self.A.shape[0])]

    def g(self, x):
        return self.B.tolist()


SYSTEMS = {
    # Unstable (eigenvalues +1 and -2), one input.
    "unstable": (np.array([[0.0, 1.0], [2.0, -1.0]]), np.array([[0.0], [1.0]]), [1.0, 0.5], [0.2], [4.0, 2.0]),
    # Double integrator, one input, full (non-diagonal) Q.
    "double_integrator": (np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                          [[2.0, 0.5], [0.5, 1.0]], [0.1], [1.0, 1.0]),
    # Three states, two inputs, non-diagonal R.
    "three_states": (np.array([[-0.5, 1.0, 0.0], [0.0, 0.3, 1.0], [1.0, 0.0, -1.0]]),
                     np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]), [1.0, 2.0, 0.5], [[0.3, 0.1], [0.1, 0.2]],
                     [3.0, 1.0, 1.0]),
}


def riccati(A, B, Q, R, P, T):
    """S(t) on [0, T] (a callable returning (n, n)) by backward integration at tight tolerance."""
    n = A.shape[0]
    Rinv = np.linalg.inv(R)

    def rhs(t, s):
        S = s.reshape(n, n)
        return -(A.T @ S + S @ A - S @ B @ Rinv @ B.T @ S + Q).ravel()

    sol = solve_ivp(rhs, (T, 0.0), P.ravel(), dense_output=True, rtol=1e-12, atol=1e-12, method="DOP853")
    return lambda t: sol.sol(t).reshape(n, n)


@pytest.mark.parametrize("name", SYSTEMS)
def test_pmp_equals_finite_horizon_riccati(name):
    A, B, Q, R, P = SYSTEMS[name]
    model = Linear(A, B)
    problem = OptimalControlProblem(model=model, Q=Q, R=R, P=P, x_ref=np.zeros(A.shape[0]), Ts=0.02,
                                    horizon_steps=10)
    controller = make_controller(problem, SolverOptions(substeps=8, tolerance=1e-12))
    x0 = np.linspace(1.0, -0.5, A.shape[0])
    result = controller.step(0.0, x0)
    assert result.status == "converged"

    Q, R, P = problem.Q, problem.R, problem.P
    S = riccati(A, B, Q, R, P, problem.Tp)
    # The co-state is 2 S(t) x(t) along the whole horizon, and u = -R^-1 B' S x.
    lam_riccati = np.array([2 * S(t) @ x for t, x in zip(result.t, result.x)])
    np.testing.assert_allclose(result.lam, lam_riccati, rtol=1e-7, atol=1e-9 * np.abs(lam_riccati).max())
    u_riccati = -(np.linalg.inv(R) @ B.T @ S(0.0) @ x0)
    np.testing.assert_allclose(result.u, u_riccati, rtol=1e-7)
    # The predicted state follows the closed-loop Riccati dynamics.
    K = lambda t: np.linalg.inv(R) @ B.T @ S(t)  # noqa: E731
    closed = solve_ivp(lambda t, x: (A - B @ K(t)) @ x, (0.0, problem.Tp), x0, t_eval=result.t,
                       rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(result.x, closed.y.T, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("method", ["pmp", "solve_bvp"])
def test_both_solvers_reproduce_lqr_on_the_unstable_system(method):
    A, B, Q, R, P = SYSTEMS["unstable"]
    problem = OptimalControlProblem(model=Linear(A, B), Q=Q, R=R, P=P, x_ref=np.zeros(2), Ts=0.02,
                                    horizon_steps=10)
    controller = make_controller(problem, SolverOptions(method=method, substeps=8, bvp_tolerance=1e-8))
    x0 = np.array([1.0, -1.0])
    u = controller.step(0.0, x0).u
    S0 = riccati(A, B, problem.Q, problem.R, problem.P, problem.Tp)(0.0)
    np.testing.assert_allclose(u, -(np.linalg.inv(problem.R) @ B.T @ S0 @ x0), rtol=1e-6)
