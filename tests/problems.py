"""Small optimal control problems several test modules solve: linear systems written with
arithmetic only (so they evaluate on CasADi symbols), the paper's problem with its disk, and a
model that cannot be evaluated below zero."""
from __future__ import annotations

import numpy as np

from controller.problem import GaussianPenalty, OptimalControlProblem
from plants.lotka_volterra import LotkaVolterra

class Linear:
    """``x' = A x + B u`` written with arithmetic only, so it evaluates on CasADi symbols."""

    def __init__(self, A, B) -> None:
        self.A, self.B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
        self.state_names = tuple(f"x{i}" for i in range(self.A.shape[0]))
        self.input_names = tuple(f"u{i}" for i in range(self.B.shape[1]))

    def f(self, x):
        return [sum(self.A[i, j] * x[j] for j in range(self.A.shape[1])) for i in range(self.A.shape[0])]

    def g(self, x):
        return self.B.tolist()


# An oscillator (stable) and an unstable pair with two inputs.
SYSTEMS = {
    "stable": (np.array([[0.0, 1.0], [-2.0, -0.5]]), np.array([[0.0], [1.0]]), [1.0, 0.5], [0.2], [2.0, 1.0]),
    "unstable": (np.array([[0.6, 1.0], [0.0, 0.3]]), np.array([[1.0, 0.0], [0.5, 1.0]]), [2.0, 1.0], [0.5, 0.3], [5.0, 5.0]),
}


def disk(x):
    return 5 - np.sqrt((x[0] - 100) ** 2 + (x[1] - 51.5) ** 2)


def paper_problem(**changes) -> OptimalControlProblem:
    settings = dict(
        model=LotkaVolterra(), Q=[10, 35], R=[500, 500], P=[10, 35],
        x_ref=lambda t: [10 * np.cos(t) + 100, 10 * np.sin(t) + 50],
        Ts=1e-3, horizon_steps=10, u_ref="feedforward", penalties=(GaussianPenalty(disk, 5e5, 10.0, "disk"),),
    )
    settings.update(changes)
    return OptimalControlProblem(**settings)


class LogDecay:
    """``x' = -x + log(x) + u``: finite for x > 0, NaN below, to force a solver failure."""

    state_names = ("x",)
    input_names = ("u",)

    def f(self, x):
        return [-x[0] + np.log(x[0])]

    def g(self, x):
        return [[1.0]]
