"""The scenario's uncertainty for either loop: its plant as measured, and its controller's estimator.

The plant node and the in-process loop open the plant here, the controller node and the
in-process loop make the estimator here, so both loops apply the same noise, disturbances,
measurement and filter. Light to import: the plant node pulls in neither CasADi nor MCAP.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.estimator import ExtendedKalmanFilter
    from cosim.scenario import Scenario
    from plants.base import Plant


def open_scenario_plant(scenario: Scenario) -> Plant:
    """The scenario's plant, with its ``[plant]`` noise, disturbances and measurement applied if any."""
    if not scenario.uncertainty.active:
        from cosim.system import open_plant

        return open_plant(scenario.plant, scenario.base_dir)
    if scenario.plant.kind == "ssp":  # the scenario refused disturbances on a state's derivative
        from cosim.system import open_plant
        from plants.uncertainty import UncertainPlant

        return UncertainPlant(open_plant(scenario.plant, scenario.base_dir), scenario.uncertainty, scenario.Ts)
    from plants.uncertainty import open_uncertain_plant

    return open_uncertain_plant(scenario.plant, scenario.uncertainty, scenario.Ts, scenario.base_dir)


def make_estimator(scenario: Scenario) -> ExtendedKalmanFilter | None:
    """The scenario's ``[controller.estimator]`` (derived and compiled now), or None."""
    if scenario.estimator is None:
        return None
    from controller.estimator import ExtendedKalmanFilter

    outputs = scenario.uncertainty.measurement.output_functions(scenario.state_names)
    return ExtendedKalmanFilter(scenario.problem, scenario.estimator, outputs, scenario.solver.substeps)
