"""A unicycle in the plane: position and heading, forward speed and turn rate as inputs.

::

    x' = v cos(theta),  y' = v sin(theta),  theta' = omega

Driftless (``f = 0``) and control-affine. It cannot move sideways: to pass an obstacle it
heads straight at, it must first turn, which a penalty that pushes straight back (along the
line to the goal) does not ask for. The shipped ``unicycle_obstacle`` scenario drives it from
a start to a goal past a circular obstacle near the straight line between them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Unicycle:
    """Kinematic unicycle (module docstring).

    The methods use arithmetic and numpy ufuncs only, so they evaluate on floats, numpy
    arrays and CasADi symbols alike.
    """

    state_names = ("x", "y", "theta")
    input_names = ("v", "omega")

    def f(self, x):
        """Drift ``f(x)``: none, a sequence of length 3."""
        return [0.0, 0.0, 0.0]

    def g(self, x):
        """Input matrix, shape (3, 2): forward speed [m/s] along the heading, turn rate [rad/s]."""
        return [[np.cos(x[2]), 0.0], [np.sin(x[2]), 0.0], [0.0, 1.0]]
