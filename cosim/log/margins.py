"""The constraints of a run's true state beside the estimate's, named apart.

The controller logs ``C_i`` of the state it solved from: the true state when it measures
the state, its estimate when it estimates one. In a run with an estimator the true state's
constraints are evaluated here from the scenario's constraint texts (each
``[[controller.constraint]]``'s ``expr`` and ``[[controller.penalty]]``'s ``constraint``),
and every report names the two apart: ``"<name> (true state)"`` and ``"<name> (estimate)"``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from controller.metrics import ConstraintMetrics, RunMetrics
from cosim.errors import ConfigError
from cosim.log.reader import RunLog
from cosim.scenario.expressions import state_expression

#: Suffixes of a constraint's name in a run with an estimator.
TRUE_STATE, ESTIMATE = " (true state)", " (estimate)"


def estimated(run: RunLog) -> bool:
    """True if the controller solved from an estimate (its logged ``C_i`` are of the estimate)."""
    return bool(run.x_est.shape[1])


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

    None when the run has no estimator (the logged ``constraint`` is the true state's) or a
    constraint's text is not in the scenario (a log without one).
    """
    if not estimated(run):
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

    In a run with an estimator each constraint appears twice, ``"<name> (true state)"`` (from
    the plant's state) then ``"<name> (estimate)"`` (the controller's logged values); the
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
        both.append(dataclasses.replace(logged, name=logged.name + ESTIMATE))
    return dataclasses.replace(metrics, constraints=tuple(both))
