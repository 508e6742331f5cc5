"""A gantry crane: a cart on a rail with a pendulum load, the cart's acceleration as input.

States: cart position ``p`` [m], its velocity ``v`` [m/s], the swing angle ``theta`` [rad]
from the vertical and its rate ``omega`` [rad/s]. With the cart's acceleration ``a`` as the
input (an inner drive loop), the load's equation is exact for a point mass on a massless rod::

    p' = v,  v' = a,  theta' = omega,
    omega' = -(gravity / length) sin(theta) - damping omega - (cos(theta) / length) a

Control-affine in ``a``. The shipped ``crane_swing`` scenario moves the cart with a limit on
the swing angle (a box on a state) and a bounded acceleration.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Crane:
    """Cart and pendulum (module docstring).

    The methods use arithmetic and numpy ufuncs only, so they evaluate on floats, numpy
    arrays and CasADi symbols alike.

    Parameters
    ----------
    length : float
        Rope length [m].
    gravity : float
        [m/s^2].
    damping : float
        Swing damping [1/s].
    """

    length: float = 1.0
    gravity: float = 9.81
    damping: float = 0.1

    state_names = ("p", "v", "theta", "omega")
    input_names = ("a",)

    def f(self, x):
        """Drift ``f(x)``, a sequence of length 4."""
        return [x[1], 0.0, x[3], -(self.gravity / self.length) * np.sin(x[2]) - self.damping * x[3]]

    def g(self, x):
        """Input matrix, shape (4, 1)."""
        return [[0.0], [1.0], [0.0], [-np.cos(x[2]) / self.length]]
