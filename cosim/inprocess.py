"""A scenario's closed loop in this process: the reference a zenoh run reproduces bit for bit.

:func:`simulate` builds the scenario's controller and plant and runs the lockstep master
(:func:`cosim.execution.closed_loop.simulate`: the same components in the same order as
the plant and controller nodes over zenoh), so ``cosim.simulate(sc)`` and ``cosim.run(sc)``
give the same trajectory. The result is the :class:`~cosim.log.rows.RunLog` that
``cosim.read_log`` gives for the run's log (:meth:`~cosim.log.rows.RunLog.save` writes it).
"""
from __future__ import annotations

from controller import make_controller
from controller.result import Controller
from cosim import jsonable
from cosim.execution.closed_loop import Estimator, SteppablePlant, check_plan
from cosim.execution.closed_loop import simulate as closed_loop
from cosim.log.rows import RunLog
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD, run_metadata
from cosim.scenario import Scenario
from cosim.uncertainty import make_estimator, open_scenario_plant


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
