"""Names of runs in legends and views: what tells a reader which run is which.

A run is named by its scenario and, for a benchmark, its method (``paper: pmp``); runs that
would share a name are told apart by the settings in which their resolved scenarios differ
(``paper, controller.solver.mode=feasible``), else by their run ids.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from cosim.log.reader import RunLog
from cosim.log.writer import RUN_RECORD

#: At most this many differing settings go into a name.
MAX_SETTINGS = 2


def base_name(run: RunLog) -> str:
    """The run's scenario and method from its metadata, else its run id."""
    meta = run.metadata.get(RUN_RECORD, {})
    scenario, method = meta.get("scenario", ""), meta.get("method", "")
    if scenario and method:
        return f"{scenario}: {method}"
    return scenario or run.run_id or "run"


def run_names(runs: Sequence[RunLog]) -> list[str]:
    """One distinct, readable name per run, in order."""
    names = [base_name(run) for run in runs]
    for name in set(names):
        same = [i for i, n in enumerate(names) if n == name]
        if len(same) < 2:
            continue
        flat = [_flatten(runs[i].scenario_resolved) for i in same]
        keys = sorted({k for f in flat for k in f if len({repr(g.get(k)) for g in flat}) > 1})[:MAX_SETTINGS]
        for i, settings in zip(same, flat):
            parts = [f"{k}={settings.get(k)}" for k in keys]
            names[i] = ", ".join([name, *parts]) if parts else f"{name} ({runs[i].run_id})"
    seen: dict[str, int] = {}
    for i, name in enumerate(names):  # still equal (same settings, same run id): number them
        seen[name] = seen.get(name, 0) + 1
        if seen[name] > 1:
            names[i] = f"{name} #{seen[name]}"
    return names


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, Mapping):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            if key != "name":
                out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix.rstrip("."): tree}
