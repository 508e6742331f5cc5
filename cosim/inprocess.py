"""The closed loop in this process: the reference a zenoh run reproduces bit for bit.

:func:`closed_loop` runs a controller against a plant as the lockstep master's execution
of their components (:mod:`cosim.execution.closed_loop`: the same components in the same
order as the plant and controller nodes over zenoh) and records it (:class:`Recorder`, the
one assembler's rows); :func:`simulate` does so for a scenario, so ``cosim.simulate(sc)`` and
``cosim.run(sc)`` give the same trajectory. The result is the :class:`~cosim.log.rows.RunLog`
that ``cosim.read_log`` gives for the run's log (:meth:`~cosim.log.rows.RunLog.save` writes it).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from controller import make_controller
from controller.result import Controller, ControlResult
from cosim import jsonable, messages
from cosim.execution import Connection, Execution, FixedStep
from cosim.execution.closed_loop import (ControllerComponent, Estimator, PlanCheck, PlantComponent, SteppablePlant,
                                         check_plan)
from cosim.log.rows import RunEnd, RunLog, Sample, assemble
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD, run_metadata
from cosim.scenario import Scenario
from cosim.uncertainty import make_estimator, open_scenario_plant


def closed_loop(controller: Controller, plant: SteppablePlant, x0: np.ndarray, duration: float, Ts: float,
                t0: float = 0.0, estimator: Estimator | None = None,
                observe: Callable[[ControlResult], None] | None = None, *, run_id: str = "inprocess",
                metadata: Mapping[str, Mapping[str, str]] | None = None) -> RunLog:
    """Run the receding horizon against ``plant`` for ``duration`` seconds, lockstep, in this process.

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
        Called with each sample's result once its control is taken: diagnostics off the
        controller's clock (:func:`~cosim.execution.closed_loop.check_plan`).
    run_id : str
        The run's id in the result (and in its log, :meth:`RunLog.save`).
    metadata : mapping, optional
        The log's metadata records the result carries (:func:`simulate`'s: names).

    Returns
    -------
    RunLog
        K + 1 states, K controls (:class:`~cosim.log.rows.RunLog`), ``results`` and ``estimates`` kept.
    """
    samples = int(round(duration / Ts))
    nu = _width(controller, plant)
    plant_c = PlantComponent(plant, x0, Ts, nu, t0=t0)
    ctrl_c = ControllerComponent(controller, Ts, plant_c.outputs["y"], nu, estimator, t0)
    recorder = Recorder(ctrl_c, plant_c)
    observers: list[Any] = [] if observe is None else [PlanCheck(ctrl_c, observe)]
    step_ns = messages.sample_time_ns(1, Ts)
    execution = Execution([ctrl_c, plant_c], [Connection(("plant", "y"), ("controller", "y")),
                                              Connection(("controller", "u"), ("plant", "u"))],
                          FixedStep(step_ns, sequence=("controller", "plant")), round(t0 * 1e9),
                          [*observers, recorder])
    execution.initialize()
    for _ in range(samples):
        execution.step()
    types = ["PlantState", "Control", "HorizonSolution", *(["Estimate"] if recorder.estimates else []), "EndOfRun"]
    per_type = {"PlantState": samples + 1, "EndOfRun": 1}
    counts = {messages.key(run_id, t): per_type.get(t, samples) for t in types}
    end = RunEnd(samples, True, f"completed {samples} samples", "closed_loop", "completed")
    records = {name: dict(record) for name, record in (metadata or {}).items()}
    records.setdefault(RUN_RECORD, {}).setdefault("Ts", repr(Ts))
    return assemble(recorder.samples, run_id=run_id, metadata=records,
                    counts=counts, end=end, results=recorder.results, estimates=recorder.estimates)


class Recorder:
    """Observer: one :class:`~cosim.log.rows.Sample` per sample, the rows :func:`assemble` turns into a RunLog.

    After the start it opens sample 0 with the plant's state; after each step it closes
    sample k with the controller's result and estimate and opens k + 1.
    """

    def __init__(self, controller: ControllerComponent, plant: PlantComponent) -> None:
        self.controller, self.plant = controller, plant
        self.samples: list[Sample] = []
        self.results: list[ControlResult] = []
        self.estimates: list[Any] = []

    def observe(self, execution: Execution) -> None:
        k = execution.steps
        if k:
            c = self.controller
            last = self.samples[-1]
            last.control = last.horizon = c.result
            self.results.append(c.result)
            if c.estimate is not None:
                last.estimate = c.estimate
                self.estimates.append(c.estimate)
        plant = self.plant
        self.samples.append(Sample(k, execution.t_ns, plant.x, plant.plant.measurement if plant.measured else (),
                                   plant.signals))


def simulate(scenario: Scenario) -> RunLog:
    """Run ``scenario`` closed loop in this process, lockstep, for ``[run] duration``.

    Parameters
    ----------
    scenario : Scenario
        From :func:`cosim.load_scenario`.

    Returns
    -------
    RunLog
        What ``cosim.read_log`` reads from the run's log (``.save(path)``), every array equal;
        its ``metrics`` name the constraints as the scenario does.
    """
    controller = make_controller(scenario.problem, scenario.solver)
    with open_scenario_plant(scenario) as plant:
        return run_scenario(scenario, controller, plant, make_estimator(scenario))


def run_scenario(scenario: Scenario, controller: Controller, plant: SteppablePlant,
                 estimator: Estimator | None) -> RunLog:
    """``scenario``'s closed loop with the controller, plant and estimator given (built from it, or kept
    between runs by a sweep worker), the plan checked as the logging loops check it."""
    metadata = {RUN_RECORD: {"run_id": "inprocess", **run_metadata(scenario, "inprocess")},
                SCENARIO_RECORD: {"toml": scenario.source_text, "resolved": jsonable.dumps(scenario.resolved(), sort_keys=True)}}
    return closed_loop(controller, plant, scenario.x0, scenario.duration, scenario.Ts, estimator=estimator,
                       observe=lambda result: check_plan(controller, result), metadata=metadata)


def _width(controller: Controller, plant: SteppablePlant) -> int:
    """The control's length: the controller's problem's, else the plant's inputs'."""
    problem = getattr(controller, "problem", None)
    return int(problem.nu) if problem is not None else len(plant.input_names)
