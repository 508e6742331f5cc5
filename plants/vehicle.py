"""A vehicle in the plane as a double integrator: position and velocity, acceleration as input.

::

    px' = vx,  py' = vy,  vx' = ax - drag vx,  vy' = ay - drag vy

Control-affine with a constant input matrix. The shipped ``vehicle_obstacle`` scenario
drives it from a start to a goal past a circular obstacle that lies on the straight line
between them.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Vehicle:
    """Double integrator in the plane (module docstring).

    The methods use arithmetic only, so they evaluate on floats, numpy arrays and CasADi
    symbols alike.

    Parameters
    ----------
    drag : float
        Linear drag [1/s] (0: a pure double integrator).
    """

    drag: float = 0.0

    state_names = ("px", "py", "vx", "vy")
    input_names = ("ax", "ay")

    def f(self, x):
        """Drift ``f(x)`` [m/s, m/s, m/s^2, m/s^2], a sequence of length 4."""
        return [x[2], x[3], -self.drag * x[2], -self.drag * x[3]]

    def g(self, x):
        """Input matrix, shape (4, 2): the inputs are the accelerations [m/s^2]."""
        return [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
