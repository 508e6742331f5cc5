"""Which component of a system plant each logged state comes from, for an entity per component.

A run whose plant is an SSP system (``[plant] kind = "ssp"``) logs its state by the
controller's names; each names one component's output, directly (``component.variable``)
or through a system output connector and its connection (``state = factor * variable +
offset``). :func:`component_states` reads that from the system's SSD
(:func:`cosim.system.state_sources`) so the views draw each state again under its component,
as that variable's value: ``L/system/<component>/<variable>``
(:meth:`cosim.view.series.RunSeries.send`), one view per component
(:func:`cosim.view.blueprint.blueprint`). The component outputs behind no state are logged
beside the states (``RunLog.signals``, named ``component.variable``) and drawn there too.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

from cosim.errors import ConfigError
from cosim.log.reader import RunLog
from cosim.system import Port, state_sources

#: Entity below a run's root that holds its components.
SYSTEM = "system"


class ComponentState(NamedTuple):
    """One logged column as one component's output: ``variable = (run.<column>[:, index] - offset) / factor``,
    ``column`` ``"x"`` (a state) or ``"signals"`` (an output behind no state)."""

    component: str
    variable: str
    index: int
    factor: float
    offset: float
    column: str = "x"


@functools.lru_cache(maxsize=16)
def _sources(path: str, states: tuple[tuple[str, str], ...]) -> tuple[Port, ...] | None:
    """The component output behind each of ``states`` ((name, system name), in order); None if the
    system cannot be read where the log says it was (moved or removed since the run)."""
    try:
        return tuple(state_sources(path, dict(states)).values())
    except ConfigError:
        return None


def component_states(run: RunLog) -> dict[str, list[ComponentState]]:
    """Each component of ``run``'s system plant -> its logged outputs: those among the states, then
    those logged as signals (components in the order of their first output).

    Empty unless the plant is a system whose SSD can be read at its logged ``[plant] path``.
    """
    plant = run.scenario_resolved.get("plant", {})
    if not isinstance(plant, dict) or plant.get("kind") != "ssp" or not isinstance(plant.get("states"), dict):
        return {}
    # the log's resolved scenario keeps its keys sorted: the states' order is the run's
    if set(plant["states"]) != set(run.state_names):
        return {}
    ports = _sources(str(plant.get("path", "")), tuple((name, plant["states"][name]) for name in run.state_names))
    if ports is None:
        return {}
    out: dict[str, list[ComponentState]] = {}
    for index, port in enumerate(ports):
        out.setdefault(port.component, []).append(
            ComponentState(port.component, port.variable, index, port.factor, port.offset))
    for index, name in enumerate(run.signal_names):
        component, _, variable = name.partition(".")
        if variable:  # a log that does not name its signals ("s1", ...) has no component to draw them under
            out.setdefault(component, []).append(ComponentState(component, variable, index, 1.0, 0.0, "signals"))
    return out
