"""A food chain of ``n`` Lotka-Volterra species, each with its own input: the scaling model.

Species 1 is the prey, species ``i`` eats species ``i - 1`` and is eaten by ``i + 1``::

    x1' = x1 (alpha - beta x2)                      + x1 u1
    xi' = xi (gamma x(i-1) - delta - beta x(i+1))   + xi ui      (1 < i < n)
    xn' = xn (gamma x(n-1) - delta)                 + xn un

For ``n = 2`` this is the paper's model (eq. 22) exactly. It is control-affine with
``g(x) = diag(x)``, invertible on the open positive orthant (which the drift keeps
invariant), so every constant positive state ``x_ref`` is trackable with the feed-forward
input ``u_ref = -f(x_ref) / x_ref`` (componentwise) that makes it an equilibrium.
"""
from __future__ import annotations

from dataclasses import dataclass

from plants.errors import PlantConfigError


@dataclass(frozen=True)
class ChainedLotkaVolterra:
    """``n`` species in a predator-prey chain (module docstring), ``n >= 2``.

    Parameters
    ----------
    n : int
        Number of species = states = inputs.
    alpha, beta, gamma, delta : float
        Rates [1/s], Table 1 of the paper by default.
    """

    n: int = 4
    alpha: float = 0.25
    beta: float = 0.25
    gamma: float = 0.008
    delta: float = 0.008

    def __post_init__(self) -> None:
        if not isinstance(self.n, int) or isinstance(self.n, bool) or self.n < 2:
            raise PlantConfigError(f"a Lotka-Volterra chain needs n >= 2 species (an integer), got {self.n!r}")

    @property
    def state_names(self) -> tuple[str, ...]:
        """``("x1", ..., "xn")``."""
        return tuple(f"x{i + 1}" for i in range(self.n))

    @property
    def input_names(self) -> tuple[str, ...]:
        """``("u1", ..., "un")``."""
        return tuple(f"u{i + 1}" for i in range(self.n))

    def f(self, x):
        """Drift ``f(x)``, a sequence of length ``n`` (arithmetic only: floats or CasADi)."""
        n = self.n
        out = []
        for i in range(n):
            rate = self.alpha if i == 0 else self.gamma * x[i - 1] - self.delta
            if i < n - 1:
                rate = rate - self.beta * x[i + 1]
            out.append(x[i] * rate)
        return out

    def g(self, x):
        """Input matrix ``diag(x)`` as nested sequences, shape (n, n)."""
        return [[x[i] if j == i else 0.0 for j in range(self.n)] for i in range(self.n)]

    def feedforward(self, x_ref) -> list[float]:
        """The constant input ``u_ref`` (n,) that makes the positive state ``x_ref`` (n,) an equilibrium."""
        return [-fi / xi for fi, xi in zip(self.f(list(x_ref)), x_ref)]
