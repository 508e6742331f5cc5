"""A scenario's closed loop in this process: the reference a zenoh run reproduces bit for bit.

:func:`simulate` builds the scenario's controller and plant and runs
:func:`controller.closed_loop.simulate`, the same calls in the same order as the plant and
controller nodes make over zenoh, so ``cosim.simulate(sc)`` and ``cosim.run(sc)`` give the
same trajectory. :meth:`SimulationResult.save` writes the MCAP log a zenoh run would write.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller import make_controller
from controller.closed_loop import ClosedLoopResult, check_plan
from controller.closed_loop import simulate as closed_loop
from controller.metrics import RunMetrics
from cosim.log.writer import run_metadata, write_closed_loop
from cosim.scenario import Scenario
from cosim.uncertainty import make_estimator, open_scenario_plant


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A scenario run in process.

    Attributes
    ----------
    scenario : Scenario
        What was run.
    loop : ClosedLoopResult
        Every sample's control result, horizon solutions included.
    """

    scenario: Scenario
    loop: ClosedLoopResult

    @property
    def t(self) -> np.ndarray:
        """Sample times, shape (K+1,) [s]."""
        return self.loop.t

    @property
    def x(self) -> np.ndarray:
        """Plant state at the samples, shape (K+1, nx)."""
        return self.loop.x

    @property
    def u(self) -> np.ndarray:
        """Input held over each sampling interval, shape (K, nu)."""
        return self.loop.u

    @property
    def x_ref(self) -> np.ndarray:
        """State reference at the controlled samples, shape (K, nx)."""
        return self.loop.x_ref

    @property
    def lam(self) -> np.ndarray:
        """Co-state at the start of each horizon, shape (K, nx)."""
        return self.loop.lam

    @property
    def solve_time(self) -> np.ndarray:
        """Solver wall time per sample, shape (K,) [s]."""
        return self.loop.solve_time

    @property
    def status(self) -> np.ndarray:
        """Solver status per sample, shape (K,) of str."""
        return self.loop.status

    @property
    def y(self) -> np.ndarray | None:
        """What the controller received at each sample, shape (K+1, ny); None when it got ``x``."""
        return self.loop.y

    @property
    def x_est(self) -> np.ndarray:
        """The estimate the controller solved from, shape (K, nx) (no columns without an estimator)."""
        return np.array([e.x for e in self.loop.estimates], dtype=float).reshape(len(self.loop.estimates), -1)

    @property
    def metrics(self) -> RunMetrics:
        """Tracking error, constraint margins (by the scenario's names), solve-time statistics, fallbacks."""
        loop = self.loop
        return RunMetrics.of(loop.x[:-1], loop.x_ref, loop.constraint, loop.solve_time, loop.fallback, loop.status,
                             constraint_names=self.scenario.constraint_names, predicted_margin=loop.predicted_margin)

    def save(self, path: str | os.PathLike[str], run_id: str = "inprocess") -> Path:
        """Write the run as the MCAP log a zenoh run of the same scenario writes; return the path."""
        sc = self.scenario
        write_closed_loop(path, run_id, sc.Ts, self.loop, metadata=run_metadata(sc, "inprocess"),
                          scenario_toml=sc.source_text, scenario_resolved=sc.resolved())
        return Path(path)


def simulate(scenario: Scenario) -> SimulationResult:
    """Run ``scenario`` closed loop in this process, lockstep, for ``[run] duration``.

    Parameters
    ----------
    scenario : Scenario
        From :func:`cosim.load_scenario`.

    Returns
    -------
    SimulationResult
    """
    controller = make_controller(scenario.problem, scenario.solver)
    with open_scenario_plant(scenario) as plant:
        loop = closed_loop(controller, plant, scenario.x0, scenario.duration, scenario.Ts,
                           estimator=make_estimator(scenario), observe=lambda result: check_plan(controller, result))
    return SimulationResult(scenario, loop)

