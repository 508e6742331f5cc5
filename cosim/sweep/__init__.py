"""Sweeps: many runs of one scenario with some keys varied, on Ray (a laptop's cores or a cluster).

``cosim sweep FILE`` and :func:`run_sweep` take a sweep file: a base scenario, a ``[grid]``
and/or ``[random]`` table of dotted scenario keys, and an ``[execution]`` table. Each run is
the scenario with its values set as ``--set`` would set them. Results are one row per run in
``logs/sweeps/<sweep-id>/results.parquet`` with the logs the sweep keeps beside it.

Where things are:

- :mod:`.spec` - the sweep file (pydantic); :mod:`.plan` - expanded into runs, each validated;
- :mod:`.worker` - one run on a worker, with its solver and plant caches;
- :mod:`.engine` - Ray (local or a cluster), tasks, retries, cancellation: the only Ray import;
- :mod:`.driver` - the sweep folder, the rows and logs coming back, ``--resume``;
- :mod:`.results` - the table (pyarrow); :mod:`.select` - choosing rows (``--where``);
- :mod:`.progress` - the bar (rich); :mod:`.summary` - the end summary (``cosim sweep`` is
  :mod:`cosim.commands.sweep`).

:func:`parallel_map` runs any importable function over items on the same engine (the
benchmarks' private loops use it).
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "run_sweep": "cosim.sweep.driver",
    "open_sweep": "cosim.sweep.driver",
    "sweep_spec": "cosim.sweep.driver",
    "SweepResult": "cosim.sweep.driver",
    "load_sweep": "cosim.sweep.spec",
    "parse_sweep": "cosim.sweep.spec",
    "SweepSpec": "cosim.sweep.spec",
    "make_plan": "cosim.sweep.plan",
    "parallel_map": "cosim.sweep.parallel",
    "read_results": "cosim.sweep.results",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'cosim.sweep' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value
