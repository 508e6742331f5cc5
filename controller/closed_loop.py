"""The in-process closed loop (Algorithm 1 with ZOH) and its metrics.

This is the reference result: a lockstep co-simulation over zenoh must reproduce it
bit for bit, so the order of calls here is the protocol's order.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from controller.metrics import RunMetrics
from controller.result import Controller, ControlResult


class SteppablePlant(Protocol):
    """What the loop needs of a plant (see ``plants.base.Plant``)."""

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray: ...

    def step(self, u: np.ndarray, dt: float) -> np.ndarray: ...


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
        Solver wall time per sample [s].
    iterations : ndarray, shape (K,)
    status : ndarray of str, shape (K,)
    fallback : ndarray of bool, shape (K,)
    candidate : ndarray of str, shape (K,)
    predicted_margin : ndarray, shape (K,)
        Each sample's predicted-path margin (``ControlResult.predicted_margin``).
    results : list of ControlResult
        The full per-sample results (horizon solutions included).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    constraint: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    candidate: np.ndarray
    predicted_margin: np.ndarray
    results: list[ControlResult]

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
             Ts: float, t0: float = 0.0) -> ClosedLoopResult:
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

    Returns
    -------
    ClosedLoopResult
    """
    samples = int(round(duration / Ts))
    x = np.empty((samples + 1, len(x0)))
    x[0] = plant.reset(np.asarray(x0, dtype=float), t0)
    results: list[ControlResult] = []
    for k in range(samples):
        result = controller.step(t0 + k * Ts, x[k])
        results.append(result)
        x[k + 1] = plant.step(result.u, Ts)
    return ClosedLoopResult(
        t=t0 + Ts * np.arange(samples + 1),
        x=x,
        u=_stack([r.u for r in results], samples),
        x_ref=_stack([r.x_ref for r in results], samples),
        constraint=_stack([r.constraint for r in results], samples),
        solve_time=np.array([r.solve_time_ns for r in results], dtype=float) * 1e-9,
        iterations=np.array([r.iterations for r in results], dtype=int),
        status=np.array([r.status for r in results], dtype=str),
        fallback=np.array([r.fallback for r in results], dtype=bool),
        candidate=np.array([r.candidate for r in results], dtype=str),
        predicted_margin=np.array([r.predicted_margin for r in results], dtype=float),
        results=results,
    )


def _stack(rows: list[np.ndarray], samples: int) -> np.ndarray:
    """Rows of equal length as a (samples, width) array, also when width is 0."""
    width = len(rows[0]) if rows else 0
    return np.array(rows, dtype=float).reshape(samples, width)
