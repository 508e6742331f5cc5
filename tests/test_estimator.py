"""The EKF derived from the model (controller.estimator) against the Kalman filter written out in numpy,
the steady state of the discrete Riccati equation, and on the paper's example with the predator alone measured."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

import cosim
from controller.errors import ProblemError
from controller.estimator import EKFSpec, ExtendedKalmanFilter, covariance
from controller.problem import OptimalControlProblem

pytestmark = pytest.mark.unit

A = np.array([[0.0, 1.0], [-2.0, -0.3]])
B = np.array([[0.0], [1.0]])
C = np.array([[1.0, 0.5]])  # y = x1 + x2 / 2
TS, SUBSTEPS = 0.05, 2


class Oscillator:
    """``x' = A x + B u``, a damped oscillator written as a control-affine model."""

    state_names = ("position", "velocity")
    input_names = ("force",)

    def f(self, x):
        return [A[0, 0] * x[0] + A[0, 1] * x[1], A[1, 0] * x[0] + A[1, 1] * x[1]]

    def g(self, x):
        return [[B[0, 0]], [B[1, 0]]]


def problem() -> OptimalControlProblem:
    return OptimalControlProblem(model=Oscillator(), Ts=TS, horizon_steps=5, Q=np.eye(2), R=np.eye(1), P=np.eye(2),
                                 x_ref=np.zeros(2))


def rk4_matrices() -> tuple[np.ndarray, np.ndarray]:
    """The controller's discrete model of the linear plant: SUBSTEPS RK4 steps, ``x+ = F x + G u``."""
    h = TS / SUBSTEPS
    hA = h * A
    M = np.eye(2) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    N = h * (np.eye(2) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    F, G = np.eye(2), np.zeros((2, 1))
    for _ in range(SUBSTEPS):
        F, G = M @ F, M @ G + N
    return F, G


def kalman(F, G, H, Qw, Rv, x0, P0, ys, us):
    """The Kalman filter, written out: (estimates, covariances, gains) per sample."""
    x, P, out = x0.copy(), P0.copy(), []
    for k, y in enumerate(ys):
        if k > 0:
            x = F @ x + G @ us[k - 1]
            P = F @ P @ F.T + Qw
        S = H @ P @ H.T + Rv
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (y - H @ x)
        I_KH = np.eye(len(x)) - K @ H
        P = I_KH @ P @ I_KH.T + K @ Rv @ K.T
        out.append((x.copy(), P.copy(), K.copy()))
    return out


SPEC = dict(Qw=np.array([[0.02, 0.005], [0.005, 0.01]]), Rv=np.array([[0.3]]), x0=np.array([1.0, -0.5]), P0=np.diag([4.0, 2.0]))


@pytest.mark.parametrize("implementation", ["compiled", "casadi"])
def test_on_a_linear_plant_the_ekf_is_the_kalman_filter(implementation):
    rng = np.random.default_rng(0)
    ys, us = rng.normal(size=(300, 1)), rng.normal(size=(300, 1))
    ekf = ExtendedKalmanFilter(problem(), EKFSpec(**SPEC, implementation=implementation),
                               [lambda x: x[0] + 0.5 * x[1]], SUBSTEPS)
    F, G = rk4_matrices()
    expected = kalman(F, G, C, SPEC["Qw"], SPEC["Rv"], SPEC["x0"], SPEC["P0"], ys, us)
    for k, (x, P, K) in enumerate(expected):
        e = ekf.step(ys[k], us[k - 1] if k else None)
        np.testing.assert_allclose(e.x, x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(e.P, P, rtol=0, atol=1e-10)
        np.testing.assert_allclose(e.gain, K, rtol=0, atol=1e-10)
    np.testing.assert_allclose(e.p_diag, np.diag(P), rtol=0, atol=1e-10)


def test_its_gain_converges_to_the_steady_state_gain_of_the_riccati_equation():
    ekf = ExtendedKalmanFilter(problem(), EKFSpec(**SPEC), [lambda x: x[0] + 0.5 * x[1]], SUBSTEPS)
    F, _ = rk4_matrices()
    P = solve_discrete_are(F.T, C.T, SPEC["Qw"], SPEC["Rv"])  # the prior's steady state
    K_ss = P @ C.T @ np.linalg.inv(C @ P @ C.T + SPEC["Rv"])
    gains = [ekf.step(np.zeros(1), None if k == 0 else np.zeros(1)).gain for k in range(3000)]
    np.testing.assert_allclose(gains[-1], K_ss, rtol=0, atol=1e-8)
    assert np.abs(gains[0] - K_ss).max() > 1e-2  # it started elsewhere


def test_compiled_and_casadi_evaluations_agree_on_a_nonlinear_model():
    sc = cosim.load_scenario("paper")
    spec = dict(Qw=[1e-2, 1e-2], Rv=[0.25], x0=[45.0, 45.0], P0=[100.0, 100.0])
    rng = np.random.default_rng(1)
    filters = [ExtendedKalmanFilter(sc.problem, EKFSpec(**spec, implementation=i), [lambda x: x[1]], 2)
               for i in ("compiled", "casadi")]
    for k in range(50):
        y, u = 40.0 + rng.normal(size=1), rng.normal(size=2)
        a, b = (f.step(y, u if k else None) for f in filters)
        np.testing.assert_allclose(a.x, b.x, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(a.P, b.P, rtol=1e-13, atol=1e-12)


def test_with_the_predator_alone_measured_the_estimate_finds_the_prey():
    sc = cosim.load_scenario("paper", overrides={
        "run.duration": 1.0,
        "plant.measurement": {"outputs": ["predator"]},
        "plant.noise": {"std": [0.5], "seed": 3},
        "controller.estimator": {"kind": "ekf", "Qw": [1e-4, 1e-4], "Rv": [0.25], "x0": [45.0, 45.0], "P0": [100.0, 100.0]},
    })
    res = cosim.simulate(sc)
    error = res.x_est - res.x[:-1]
    assert abs(error[0, 0]) > 4.0  # the prey starts 5 off
    assert np.abs(error[-100:, 0]).max() < 0.2 * abs(error[0, 0])
    assert res.y.shape == (res.x.shape[0], 1)


@pytest.mark.parametrize("value, definite, message", [
    ([[1.0, 2.0], [2.0, 1.0]], False, "Qw must be positive semidefinite (no negative eigenvalue); its smallest eigenvalue is -1"),
    ([1.0, 0.0], True, "Qw must be positive definite (every eigenvalue > 0); its smallest eigenvalue is 0"),
    ([[1.0, 0.1], [0.0, 1.0]], False, "Qw must be symmetric"),
    ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], False, "Qw must be a vector (the diagonal) or a square matrix, got shape (2, 3)"),
])
def test_a_covariance_that_is_not_one_is_refused(value, definite, message):
    with pytest.raises(ProblemError, match=message.replace("(", r"\(").replace(")", r"\)")):
        covariance(value, "Qw", definite=definite)


def test_the_derived_jacobians_equal_finite_differences_and_cosim_check_says_so():
    sc = cosim.load_scenario("paper_predator_ekf")
    from cosim.uncertainty import make_estimator

    ekf = make_estimator(sc)
    assert ekf.check_jacobians(sc.x0, np.array([0.1, -0.2])) < 1e-7
    F, _ = rk4_matrices()
    linear = ExtendedKalmanFilter(problem(), EKFSpec(**SPEC), [lambda x: x[0] + 0.5 * x[1]], SUBSTEPS)
    _, A_derived, _, H_derived = linear.linearization(np.array([0.3, -1.0]), np.array([0.5]))
    np.testing.assert_allclose(A_derived, F, rtol=0, atol=1e-14)
    np.testing.assert_allclose(H_derived, C, rtol=0, atol=0)
