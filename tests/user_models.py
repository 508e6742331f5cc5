"""Source of a user's own model file, written into tmp_path by tests that load models by path."""
from __future__ import annotations

import textwrap

#: A damped pendulum, control-affine, in plain arithmetic and numpy ufuncs.
PENDULUM_SOURCE = textwrap.dedent('''
    import numpy as np

    class Pendulum:
        state_names = ("angle", "rate")
        input_names = ("torque",)

        def __init__(self, damping=0.1):
            self.damping = damping

        def f(self, x):
            return [x[1], -9.81 * np.sin(x[0]) - self.damping * x[1]]

        def g(self, x):
            return [[0.0], [1.0]]
''')
