"""Things that advance in time: the Plant protocol, Python-model plants, the FMU adapter
(FMI 2.0 Co-Simulation and Model Exchange, FMI 3.0 Co-Simulation) and the FMU sources built
from C. A library: usable without the service above it.

The public names below are imported on first use, so ``import plants`` stays cheap::

    from plants import PlantSpec, open_plant
    with open_plant(PlantSpec(kind="fmu", path="builtin:lotka_volterra")) as plant:
        x = plant.reset([40.0, 40.0]); x = plant.step([0.0, 0.0], 0.001)
"""
from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module that defines it.
_EXPORTS = {
    "Plant": "plants.base",
    "PlantSpec": "plants.spec",
    "open_plant": "plants.spec",
    "PythonModelPlant": "plants.python_model",
    "open_fmu": "plants.fmu",
    "read_fmu": "plants.fmu",
    "build_fmu": "plants.fmu",
    "Uncertainty": "plants.uncertainty",
    "Disturbance": "plants.uncertainty",
    "Measurement": "plants.uncertainty",
    "UncertainPlant": "plants.uncertainty",
    "open_uncertain_plant": "plants.uncertainty",
    "LotkaVolterra": "plants.lotka_volterra",
    "ChainedLotkaVolterra": "plants.chained_lv",
    "Vehicle": "plants.vehicle",
    "Crane": "plants.crane",
    "Unicycle": "plants.unicycle",
    "load_class": "plants.loading",
    "instantiate": "plants.loading",
    "PlantError": "plants.errors",
    "PlantConfigError": "plants.errors",
    "ModelError": "plants.errors",
    "SimulationError": "plants.errors",
    "FMUError": "plants.errors",
    "FMICallError": "plants.errors",
    "BuildError": "plants.errors",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'plants' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value
