"""The closed loop's components: :class:`ControllerComponent` and :class:`PlantComponent`.

An :class:`~cosim.execution.Execution` of the two, Gauss-Seidel in the order [controller,
plant] at ``Ts``, is the closed loop: sample k's control is computed from ``y_k`` and the
plant holds it over ``[t_k, t_k + Ts)`` (ZOH, eq. 21). In process both run here
(:func:`cosim.inprocess.closed_loop`); over zenoh the plant node runs the same execution
with a remote controller in place of :class:`ControllerComponent`, which the controller
node steps (:mod:`cosim.service.nodes`), so a lockstep run over zenoh is the in-process run,
bit for bit. :class:`PlanCheck` is the observer of the loops that log
(``PMPController.check_plan``, off the controller's clock).
"""
from __future__ import annotations

from collections.abc import Callable
from time import perf_counter_ns
from typing import Any, Protocol, runtime_checkable

import numpy as np

from controller.result import Controller, ControlResult
from cosim import messages
from cosim.execution.execution import Execution


class SteppablePlant(Protocol):
    """What the loop needs of a plant (see ``plants.base.Plant``)."""

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray: ...

    def step(self, u: np.ndarray, dt: float) -> np.ndarray: ...


@runtime_checkable
class MeasuredPlant(Protocol):
    """A plant that also says what the controller receives (``plants.uncertainty.UncertainPlant``).

    ``reset`` and ``step`` return the true state; ``measurement`` (ny,) is what is measured
    (noisy, partial, delayed) at the current sample.
    """

    measurement: np.ndarray

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray: ...

    def step(self, u: np.ndarray, dt: float) -> np.ndarray: ...


class Estimator(Protocol):
    """What the loop needs of a state estimator (``controller.estimator.ExtendedKalmanFilter``)."""

    def reset(self) -> None: ...

    def step(self, y: np.ndarray, u_previous: np.ndarray | None) -> Any: ...


class ControllerComponent:
    """The estimator and the controller as one component: input ``y`` (ny,), output ``u`` (nu,).

    Its step at ``t_k`` computes ``u_k`` from the ``y`` set (the estimator's update first, when
    there is one) and keeps ``result`` (the ControlResult) and ``estimate`` for the observers.

    Parameters
    ----------
    controller : Controller
    Ts : float
        Sampling period [s]; the controller is asked at ``t0 + k * Ts`` with ``k`` counted in ns.
    ny, nu : int
        Lengths of the measurement and the control.
    estimator : Estimator, optional
        Reset at :meth:`initialize`; without one the controller solves from ``y``.
    t0 : float
        Start time [s].
    """

    name = "controller"

    def __init__(self, controller: Controller, Ts: float, ny: int, nu: int, estimator: Estimator | None = None,
                 t0: float = 0.0) -> None:
        self.controller, self.estimator, self.Ts, self.t0 = controller, estimator, Ts, t0
        self.inputs, self.outputs = {"y": ny}, {"u": nu}
        self._step_ns = messages.sample_time_ns(1, Ts)
        self._t0_ns = 0
        self.y = np.zeros(ny)
        self.u = np.zeros(nu)
        self.result: ControlResult | None = None
        self.estimate: Any = None

    def initialize(self, t0_ns: int) -> None:
        self._t0_ns = t0_ns
        self.u = np.zeros(self.outputs["u"])
        self.result = self.estimate = None
        if self.estimator is not None:
            self.estimator.reset()

    def set_input(self, port: str, value: np.ndarray) -> None:
        self.y = value

    def get_output(self, port: str) -> np.ndarray:
        return self.u

    def do_step(self, t_ns: int, dt_ns: int) -> None:
        t = self.t0 + (t_ns - self._t0_ns) // self._step_ns * self.Ts
        estimator = self.estimator
        if estimator is None:
            self.result = result = self.controller.step(t, self.y)
        else:
            begin = perf_counter_ns()
            # The EKF predicts one Ts from the control it sent last (what the plant held in lockstep).
            self.estimate = estimator.step(self.y, None if self.result is None else self.result.u)
            self.result = result = self.controller.step(t, self.estimate.x)
            result.solve_time_ns = perf_counter_ns() - begin  # the controller's time covers the update too
        self.u = result.u


class PlantComponent:
    """The scenario's plant as a component: input ``u`` (nu,), outputs ``x`` (nx,) and ``y`` (ny,).

    ``y`` is the plant's ``measurement`` for a :class:`MeasuredPlant`, else ``x``. Each step
    holds ``u`` over ``Ts`` (the float given, not the step in ns, so it integrates exactly
    what the nodes integrate).

    Parameters
    ----------
    plant : SteppablePlant
    x0 : array_like, shape (nx,)
    Ts : float
        [s].
    nu : int
    ny : int, optional
        The measurement's length (default: ``len(plant.measurement)``, else nx).
    t0 : float
        [s].
    """

    name = "plant"

    def __init__(self, plant: SteppablePlant, x0: np.ndarray, Ts: float, nu: int, ny: int | None = None,
                 t0: float = 0.0) -> None:
        self.plant, self.Ts, self.t0 = plant, Ts, t0
        self.x0 = np.asarray(x0, dtype=float)
        self.measured = isinstance(plant, MeasuredPlant)
        self.signalled = len(getattr(plant, "signals", ())) > 0
        nx = self.x0.size
        if ny is None:
            ny = len(plant.measurement) if self.measured else nx
        self.inputs, self.outputs = {"u": nu}, {"x": nx, "y": ny}
        self.x = self.x0
        self.u = np.zeros(nu)

    @property
    def y(self) -> np.ndarray:
        """What the controller receives now, shape (ny,)."""
        return self.plant.measurement if self.measured else self.x

    @property
    def signals(self) -> np.ndarray | tuple:
        """The plant's outputs beside its state now (a system's component outputs), shape (nsignals,);
        ``()`` for a plant without any."""
        return self.plant.signals if self.signalled else ()

    def initialize(self, t0_ns: int) -> None:
        self.x = self.plant.reset(self.x0, self.t0)

    def set_input(self, port: str, value: np.ndarray) -> None:
        self.u = value

    def get_output(self, port: str) -> np.ndarray:
        return self.x if port == "x" else self.y

    def do_step(self, t_ns: int, dt_ns: int) -> None:
        self.x = self.plant.step(self.u, self.Ts)


class PlanCheck:
    """Observer: ``check(result)`` for each sample's control, once it is taken (``check_plan``)."""

    def __init__(self, controller: ControllerComponent, check: Callable[[ControlResult], None]) -> None:
        self.controller, self.check = controller, check

    def observe(self, execution: Execution) -> None:
        if execution.steps:
            self.check(self.controller.result)


def check_plan(controller: Controller, result: ControlResult) -> None:
    """Replace ``result``'s predicted margin by its plan's on the fine grid, where the controller can check it.

    For the in-process loop, once the control is out: ``PMPController.check_plan``
    re-integrates the applied nodes finely, so the logged margin is always the fine grid's,
    not the solver grid's where no roots competed. Over zenoh the recorder makes the same
    check from the logged plan, on its own CPU (:mod:`cosim.service.plancheck`).
    """
    check = getattr(controller, "check_plan", None)
    if check is not None:
        result.predicted_margin, result.predicted_fine = check(), True
