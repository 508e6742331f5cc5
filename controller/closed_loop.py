"""The in-process closed loop (Algorithm 1 with ZOH) and its metrics.

This is the reference result: a lockstep co-simulation over zenoh must reproduce it
bit for bit, so the order of calls here is the protocol's order.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from time import perf_counter_ns
from typing import Any, Protocol, runtime_checkable

import numpy as np

from controller.metrics import RunMetrics
from controller.result import Controller, ControlResult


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


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """A closed-loop run, time-major.

    Attributes
    ----------
    t : ndarray, shape (K+1,)
        Sample times ``t0 + k Ts`` [s].
    x : ndarray, shape (K+1, nx)
        Plant state at the samples.
    u : ndarray, shape (K, nu)
        Input held over ``[t_k, t_k + Ts)``.
    x_ref : ndarray, shape (K, nx)
        Reference at the samples.
    constraint : ndarray, shape (K, nc)
        ``C_i(x_k)``.
    solve_time : ndarray, shape (K,)
        The controller's wall time per sample [s]: from the measurement to the control (the
        estimator's update, when there is one, and the whole step).
    optimizer_time : ndarray, shape (K,)
        The numerical solver's call alone [s] (``ControlResult.optimizer_time_ns``; NaN where
        the method reports none).
    iterations : ndarray, shape (K,)
    status : ndarray of str, shape (K,)
    fallback : ndarray of bool, shape (K,)
    candidate : ndarray of str, shape (K,)
    predicted_margin : ndarray, shape (K,)
        Each sample's predicted-path margin (``ControlResult.predicted_margin``).
    results : list of ControlResult
        The full per-sample results (horizon solutions included).
    y : ndarray, shape (K+1, ny), or None
        What the controller received at each sample, when the plant measures
        (:class:`MeasuredPlant`); None: it received ``x``.
    estimates : list
        The estimator's result per controlled sample (``controller.estimator.Estimate``),
        empty without an estimator.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    constraint: np.ndarray
    solve_time: np.ndarray
    optimizer_time: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    candidate: np.ndarray
    predicted_margin: np.ndarray
    results: list[ControlResult]
    y: np.ndarray | None = None
    estimates: list[Any] = field(default_factory=list)

    @property
    def lam(self) -> np.ndarray:
        """Co-state at the start of each horizon, shape (K, nx) (no columns for direct methods)."""
        return np.array([r.lam[0] for r in self.results], dtype=float).reshape(len(self.results), -1)

    @property
    def metrics(self) -> RunMetrics:
        """Tracking error, constraint margin, solve-time statistics and counts of the run."""
        return RunMetrics.of(self.x[:-1], self.x_ref, self.constraint, self.solve_time, self.fallback, self.status,
                             predicted_margin=self.predicted_margin)


def simulate(controller: Controller, plant: SteppablePlant, x0: np.ndarray, duration: float,
             Ts: float, t0: float = 0.0, estimator: Estimator | None = None,
             observe: Callable[[ControlResult], None] | None = None) -> ClosedLoopResult:
    """Run the receding horizon against ``plant`` for ``duration`` seconds.

    Parameters
    ----------
    controller : Controller
    plant : SteppablePlant
        Integrates the true dynamics over each ``Ts`` with the held input (ZOH, eq. 21).
    x0 : array_like, shape (nx,)
    duration : float
        [s]; ``K = round(duration / Ts)`` samples.
    Ts : float
        Sampling period [s].
    t0 : float
        Start time [s].
    estimator : Estimator, optional
        Turns each measurement into the state the controller solves from (reset first);
        without one the controller solves from the measurement.
    observe : callable, optional
        Called with each sample's result after its control is taken, before the plant
        steps: diagnostics off the controller's clock (``PMPController.check_plan``).

    Returns
    -------
    ClosedLoopResult
    """
    samples = int(round(duration / Ts))
    x = np.empty((samples + 1, len(x0)))
    x[0] = plant.reset(np.asarray(x0, dtype=float), t0)
    measured = isinstance(plant, MeasuredPlant)
    y = [plant.measurement] if measured else []
    results: list[ControlResult] = []
    estimates: list[Any] = []
    if estimator is not None:
        estimator.reset()
    # The plant and controller nodes make these calls in this order (bit for bit the same run).
    for k in range(samples):
        state = y[k] if measured else x[k]
        begin = perf_counter_ns()
        if estimator is not None:
            estimates.append(estimator.step(state, results[-1].u if results else None))
            state = estimates[-1].x
        result = controller.step(t0 + k * Ts, state)
        if estimator is not None:  # the controller's time covers the estimator's update too
            result.solve_time_ns = perf_counter_ns() - begin
        if observe is not None:
            observe(result)
        results.append(result)
        x[k + 1] = plant.step(result.u, Ts)
        if measured:
            y.append(plant.measurement)
    return ClosedLoopResult(
        t=t0 + Ts * np.arange(samples + 1),
        x=x,
        u=_stack([r.u for r in results], samples),
        x_ref=_stack([r.x_ref for r in results], samples),
        constraint=_stack([r.constraint for r in results], samples),
        solve_time=np.array([r.solve_time_ns for r in results], dtype=float) * 1e-9,
        optimizer_time=np.array([r.optimizer_time_ns if r.optimizer_time_ns >= 0 else np.nan for r in results],
                                dtype=float) * 1e-9,
        iterations=np.array([r.iterations for r in results], dtype=int),
        status=np.array([r.status for r in results], dtype=str),
        fallback=np.array([r.fallback for r in results], dtype=bool),
        candidate=np.array([r.candidate for r in results], dtype=str),
        predicted_margin=np.array([r.predicted_margin for r in results], dtype=float),
        results=results,
        y=np.array(y, dtype=float) if measured else None,
        estimates=estimates,
    )


def check_plan(controller: Controller, result: ControlResult) -> None:
    """Replace ``result``'s predicted margin by its plan's on the fine grid, where the controller can check it.

    For the loops that log (in process and the controller node), once the control is out:
    ``PMPController.check_plan`` re-integrates the applied nodes finely, so the logged
    margin is always the fine grid's, not the solver grid's where no roots competed.
    """
    check = getattr(controller, "check_plan", None)
    if check is not None:
        result.predicted_margin, result.predicted_fine = check(), True


def _stack(rows: list[np.ndarray], samples: int) -> np.ndarray:
    """Rows of equal length as a (samples, width) array, also when width is 0."""
    width = len(rows[0]) if rows else 0
    return np.array(rows, dtype=float).reshape(samples, width)
