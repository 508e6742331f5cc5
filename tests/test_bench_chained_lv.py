"""The chained Lotka-Volterra scaling model against the paper's model, a hand-written rhs,
finite differences of its CasADi Jacobian, and its feed-forward equilibrium."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from plants.chained_lv import ChainedLotkaVolterra
from plants.errors import PlantConfigError
from plants.lotka_volterra import LotkaVolterra

pytestmark = pytest.mark.unit

RNG = np.random.default_rng(7)


def hand_rhs4(x, u, a=0.25, b=0.25, c=0.008, d=0.008):
    """The four-species chain written out term by term."""
    x1, x2, x3, x4 = x
    return np.array([
        x1 * (a - b * x2) + x1 * u[0],
        x2 * (c * x1 - d - b * x3) + x2 * u[1],
        x3 * (c * x2 - d - b * x4) + x3 * u[2],
        x4 * (c * x3 - d) + x4 * u[3],
    ])


def rhs(model, x, u):
    return np.array(model.f(list(x))) + np.array(model.g(list(x)), dtype=float) @ u


def test_two_species_is_the_papers_model():
    chain, paper = ChainedLotkaVolterra(2), LotkaVolterra()
    for _ in range(20):
        x, u = RNG.uniform(0.1, 150, 2), RNG.uniform(-20, 20, 2)
        np.testing.assert_allclose(rhs(chain, x, u), rhs(paper, x, u), rtol=1e-14, atol=0)


def test_four_species_matches_hand_written_rhs():
    model = ChainedLotkaVolterra(4)
    for _ in range(20):
        x, u = RNG.uniform(0.1, 150, 4), RNG.uniform(-20, 20, 4)
        np.testing.assert_allclose(rhs(model, x, u), hand_rhs4(x, u), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("n", [3, 8])
def test_casadi_jacobian_of_the_symbolic_rhs_matches_finite_differences(n):
    """The controller differentiates this code on CasADi symbols: same function, right derivative."""
    model = ChainedLotkaVolterra(n)
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", n)
    expr = ca.vertcat(*model.f(xs)) + ca.mtimes(ca.vertcat(*[ca.horzcat(*row) for row in model.g(xs)]), us)
    jac = ca.Function("rhs_and_jacobian", [xs, us], [expr, ca.jacobian(expr, xs)])
    x, u = RNG.uniform(1, 100, n), RNG.uniform(-5, 5, n)
    value, analytic = (np.array(v) for v in jac(x, u))
    np.testing.assert_allclose(value.ravel(), rhs(model, x, u), rtol=1e-13)
    h = 1e-6
    numeric = np.column_stack([(rhs(model, x + h * e, u) - rhs(model, x - h * e, u)) / (2 * h) for e in np.eye(n)])
    np.testing.assert_allclose(analytic, numeric, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("n", [2, 5, 16])
def test_feedforward_makes_the_reference_an_equilibrium(n):
    model = ChainedLotkaVolterra(n)
    x_ref = RNG.uniform(10, 120, n)
    u_ref = np.array(model.feedforward(x_ref))
    np.testing.assert_allclose(rhs(model, x_ref, u_ref), 0.0, atol=1e-10)


@pytest.mark.parametrize("n", [1, 0, 2.5, True])
def test_too_short_or_non_integer_chain_is_refused(n):
    with pytest.raises(PlantConfigError, match="n >= 2"):
        ChainedLotkaVolterra(n)
