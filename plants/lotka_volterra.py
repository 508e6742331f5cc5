"""The controlled Lotka-Volterra predator-prey model of the paper (eq. 22, Table 1)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LotkaVolterra:
    """Predator-prey dynamics with an input on each population.

    ``x1' = x1 (alpha - beta x2) + x1 u1``, ``x2' = x2 (gamma x1 - delta) + x2 u2``.

    The methods use arithmetic only, so they evaluate on floats, numpy arrays and
    CasADi symbols alike: the controller differentiates this very code.

    Parameters
    ----------
    alpha, beta, gamma, delta : float
        Interaction rates [1/s], Table 1 of the paper by default.
    """

    alpha: float = 0.25
    beta: float = 0.25
    gamma: float = 0.008
    delta: float = 0.008

    state_names = ("prey", "predator")
    input_names = ("u_prey", "u_predator")

    def f(self, x):
        """Drift ``f(x)``, a sequence of length 2."""
        return [x[0] * (self.alpha - self.beta * x[1]), x[1] * (self.gamma * x[0] - self.delta)]

    def g(self, x):
        """Input matrix ``g(x)`` as nested sequences, shape (2, 2)."""
        return [[x[0], 0.0], [0.0, x[1]]]
