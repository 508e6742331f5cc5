"""A DC motor driving a load inertia, its speed measured through a first-order lag: the controller's model
of the shipped three-FMU system (``cosim/system/shipped/motor_load_sensor``, one FMU each)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MotorLoadSensor:
    """``L i' = V - R i - Ke w``, ``J w' = Kt i - b w``, ``T y' = w - y``; the input is the voltage ``V``.

    The methods use arithmetic only, so they evaluate on floats, numpy arrays and CasADi
    symbols alike.

    Parameters
    ----------
    R : float
        Armature resistance [Ohm].
    L : float
        Armature inductance [H].
    Kt, Ke : float
        Torque constant [N m/A] and back-emf constant [V s/rad].
    J : float
        Load inertia [kg m^2].
    b : float
        Viscous friction [N m s/rad].
    T : float
        The sensor's time constant [s].
    """

    R: float = 1.0
    L: float = 0.05
    Kt: float = 0.1
    Ke: float = 0.1
    J: float = 0.01
    b: float = 0.01
    T: float = 0.05

    state_names = ("current", "speed", "measured")
    input_names = ("voltage",)

    def f(self, x):
        """Drift ``f(x)``, a sequence of length 3: current [A/s], speed [rad/s^2], measured speed [rad/s^2]."""
        return [(-self.R * x[0] - self.Ke * x[1]) / self.L, (self.Kt * x[0] - self.b * x[1]) / self.J,
                (x[1] - x[2]) / self.T]

    def g(self, x):
        """Input matrix ``g(x)`` as nested sequences, shape (3, 1)."""
        return [[1.0 / self.L], [0.0], [0.0]]
