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

#: The pendulum with a branch on the state: evaluates on numbers, not on symbols.
BRANCHY_SOURCE = PENDULUM_SOURCE.replace(
    "        return [x[1], -9.81 * np.sin(x[0]) - self.damping * x[1]]",
    "        if x[0] > 0:\n"
    "            return [x[1], -9.81 * np.sin(x[0]) - self.damping * x[1]]\n"
    "        return [x[1], -9.81 * np.sin(x[0]) + self.damping * x[1]]",
)

#: The same branch written with np.where, which traces on symbols.
WHERE_SOURCE = PENDULUM_SOURCE.replace(
    "        return [x[1], -9.81 * np.sin(x[0]) - self.damping * x[1]]",
    "        return [x[1], -9.81 * np.sin(x[0]) + np.where(x[0] > 0, -1.0, 1.0) * self.damping * x[1]]",
)

#: The pendulum with g calling the math module, which gives NaN on symbols.
MATH_G_SOURCE = PENDULUM_SOURCE.replace("import numpy as np", "import math\nimport numpy as np").replace(
    "        return [[0.0], [1.0]]", "        return [[0.0], [math.cos(x[0]) ** 2 + math.sin(x[0]) ** 2]]"
)

#: A scenario for a model file ``pendulum.py`` next to it, with a keep-out constraint.
PENDULUM_SCENARIO = textwrap.dedent('''
    [controller]
    model = "pendulum.py:Pendulum"
    Ts = 0.01
    horizon_steps = 20
    Q = [10, 1]
    R = [0.1]
    P = [10, 1]
    x_ref = ["0", "0"]

    [[controller.constraint]]
    expr = "angle - 1.0"
    hold = "hard"

    [run]
    x0 = [0.5, 0.0]
    duration = 0.2

    [log]
    dir = "logs"
''')
