"""Co-simulation service for continuous-time nonlinear MPC solved through Pontryagin's
Minimum Principle: a plant (FMU or Python model) and a PMP controller as separate processes
over zenoh, every sample logged to MCAP, replayed in Rerun.

The Python API, four calls (each name is imported on first use)::

    import cosim
    sc = cosim.load_scenario("paper", overrides={"run.duration": 1.0})
    res = cosim.simulate(sc)            # in process: t, x, u, lam, solve times, metrics
    summary = cosim.run(sc)             # three zenoh processes: the run summary and its log
    log = cosim.read_log(summary.log)   # the MCAP log back as arrays

Subpackages, bottom to top (each imports only from those below it, ``tests/test_layers.py``):
:mod:`cosim.scenario` (TOML scenarios), :mod:`cosim.log` (MCAP writer, reader, plots),
:mod:`cosim.service` (zenoh transport, nodes, ``cosim run``), :mod:`cosim.view` (Rerun: live
and replay), :mod:`cosim.sweep` (many runs on Ray), :mod:`cosim.bench` (benchmarks), and on
top :mod:`cosim.commands` (the verbs of :mod:`cosim.cli`); the libraries below are
``controller`` and ``plants``.
"""
from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module that defines it.
_EXPORTS = {
    "load_scenario": "cosim.scenario",
    "Scenario": "cosim.scenario",
    "shipped_scenarios": "cosim.scenario",
    "simulate": "cosim.inprocess",
    "run": "cosim.service.launch",
    "RunSummary": "cosim.service.launch",
    "read_log": "cosim.log.reader",
    "RunLog": "cosim.log.rows",
    "CosimError": "cosim.errors",
    "ConfigError": "cosim.errors",
    "LogError": "cosim.errors",
    "TransportError": "cosim.errors",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'cosim' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value
