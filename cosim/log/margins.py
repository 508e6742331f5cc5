"""The constraints of a run's true state beside those of the state its controller solved from, named apart.

The controller logs ``C_i`` of the state it solved from: the true state when the plant
hands it the state, its estimate when it estimates one, the measurement when it solves from
a (noisy) measurement without an estimator. In the last two the true state's constraints
are evaluated here from the scenario's constraint texts (each ``[[controller.constraint]]``'s
``expr`` and ``[[controller.penalty]]``'s ``constraint``), and every report names the two
apart: ``"<name> (true state)"`` and ``"<name> (estimate)"`` or ``"<name> (measured)"``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from controller.metrics import ConstraintMetrics, RunMetrics
from cosim.errors import ConfigError
from cosim.log.reader import RunLog
from cosim.scenario.expressions import state_expression

#: Suffix of a constraint's name for the true state's values, beside those the controller logged.
TRUE_STATE = " (true state)"


def solved_from(run: RunLog) -> str:
    """What the controller solved from, and its logged ``C_i`` are of: ``"estimate"``,
    ``"measured"`` or ``""`` (the true state)."""
    if run.x_est.shape[1]:
        return "estimate"
    return "measured" if run.y.shape[1] else ""


def _texts(run: RunLog) -> dict[str, str]:
    """Each named constraint's text in the resolved scenario."""
    controller = run.scenario_resolved.get("controller", {})
    found = {}
    for key, field in (("constraint", "expr"), ("penalty", "constraint")):
        for table in controller.get(key, []) if isinstance(controller, dict) else []:
            if isinstance(table, dict) and isinstance(table.get("name"), str) and isinstance(table.get(field), str):
                found[table["name"]] = table[field]
    return found


def true_constraint(run: RunLog) -> np.ndarray | None:
    """``C_i(x_k)`` of the true state at the controlled samples, shape (K, nc), in the log's column order.

    None when the controller solved from the true state (the logged ``constraint`` is the
    true state's) or a constraint's text is not in the scenario (a log without one).
    """
    if not solved_from(run):
        return None
    texts, names = _texts(run), run.constraint_names
    if not names or any(n not in texts for n in names):
        return None
    x = run.x[: run.constraint.shape[0]]
    try:
        columns = [np.asarray(state_expression(texts[n], run.state_names)(x.T), dtype=float) for n in names]
    except ConfigError:
        return None
    return np.stack(columns, axis=1)


def named_metrics(run: RunLog) -> RunMetrics:
    """The run's metrics, each constraint named after the state it is of.

    In a run whose controller solved from an estimate or a measurement each constraint
    appears twice, ``"<name> (true state)"`` (from the plant's state) then ``"<name>
    (estimate)"`` or ``"<name> (measured)"`` (the controller's logged values); the
    run-wide ``constraint_margin`` and ``violations`` stay the logged ones, as the sweeps'
    rows have them. Otherwise the metrics are :attr:`RunLog.metrics` as they are.
    """
    metrics = run.metrics
    true = true_constraint(run)
    if true is None:
        return metrics
    rows = run.controlled
    true = true[rows]
    both = []
    for i, logged in enumerate(metrics.constraints):
        column = true[:, i]
        margin = float(-column.max()) if column.size else float("nan")
        both.append(ConstraintMetrics(logged.name + TRUE_STATE, margin, int(np.count_nonzero(column > 0))))
        both.append(dataclasses.replace(logged, name=f"{logged.name} ({solved_from(run)})"))
    return dataclasses.replace(metrics, constraints=tuple(both))
