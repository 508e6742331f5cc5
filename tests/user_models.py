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

#: A pythonfmu slave: two undamped oscillators x'' = -w^2 x + u, stepped exactly, whose variables are
#: declared positions first (x[0], x[1], v[0], v[1]), the way Modelica tools export arrays.
OSCILLATOR_SLAVE = textwrap.dedent('''
    import math

    from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real


    class Oscillators(Fmi2Slave):
        """Two oscillators of angular frequencies 1 and 2 rad/s, each forced by its own input."""

        author = "cosim tests"
        description = "two forced oscillators, exact discretisation"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x, self.v, self.u, self.w = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 2.0]
            for name, values in (("x", self.x), ("v", self.v)):
                for i in range(2):
                    self.register_variable(Real(
                        f"{name}[{i}]", causality=Fmi2Causality.output, initial=Fmi2Initial.exact, start=0.0,
                        getter=lambda values=values, i=i: values[i],
                        setter=lambda value, values=values, i=i: values.__setitem__(i, value)))
            for i in range(2):
                self.register_variable(Real(
                    f"u[{i}]", causality=Fmi2Causality.input, start=0.0,
                    getter=lambda i=i: self.u[i], setter=lambda value, i=i: self.u.__setitem__(i, value)))

        def do_step(self, t, dt):
            for i, w in enumerate(self.w):
                rest = self.u[i] / w**2  # the forced position
                c, s = math.cos(w * dt), math.sin(w * dt)
                x, v = self.x[i] - rest, self.v[i]
                self.x[i], self.v[i] = rest + x * c + v / w * s, -x * w * s + v * c
            return True
''')

#: The controller's model of the same oscillators, its state ordered by axis: (x0, v0, x1, v1).
OSCILLATOR_MODEL = textwrap.dedent('''
    class Oscillators:
        state_names = ("x0", "v0", "x1", "v1")
        input_names = ("u0", "u1")

        def f(self, x):
            return [x[1], -1.0 * x[0], x[3], -4.0 * x[2]]

        def g(self, x):
            return [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]
''')

#: A scenario of the oscillators' FMU ``Oscillators.fmu`` controlled through ``oscillators.py``.
OSCILLATOR_SCENARIO = textwrap.dedent('''
    [plant]
    kind = "fmu"
    path = "Oscillators.fmu"

    [controller]
    model = "oscillators.py:Oscillators"
    Ts = 0.05
    horizon_steps = 10
    Q = [1, 0.1, 1, 0.1]
    R = [0.1, 0.1]
    P = [1, 0.1, 1, 0.1]
    x_ref = ["0", "0", "0", "0"]

    [run]
    x0 = [0.5, 0.0, -0.3, 0.2]
    duration = 0.5
''')

#: A double integrator p'' = a.
DOUBLE_INTEGRATOR_SOURCE = textwrap.dedent('''
    class DoubleIntegrator:
        state_names = ("p", "v")
        input_names = ("a",)

        def f(self, x):
            return [x[1], 0.0 * x[0]]

        def g(self, x):
            return [[0.0], [1.0]]
''')

#: The double integrator driven to rest at 0 from p = 1 under |a| <= 1, over a long Ts.
DOUBLE_INTEGRATOR_SCENARIO = textwrap.dedent('''
    [controller]
    model = "double_integrator.py:DoubleIntegrator"
    Ts = 0.5
    horizon_steps = 10
    Q = [1, 0.1]
    R = [0.1]
    P = [10, 1]
    x_ref = ["0", "0"]
    u_min = [-1]
    u_max = [1]

    [run]
    x0 = [1.0, 0.0]
    duration = 5.0
''')
