"""FMU plants through fmpy (the only package that imports fmpy).

FMI 2.0 Co-Simulation and Model Exchange, FMI 3.0 Co-Simulation, each a subclass of
:class:`FMUPlant`; :func:`open_fmu` checks an FMU and opens it as the right one. Everything
the scenario asks of the FMU is checked when it is opened, before a run starts; the
per-step path calls the FMI functions directly through ctypes on preallocated buffers and
value references resolved once (see :mod:`plants.fmu.raw` for why).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from plants.fmu.base import FMUPlant
from plants.fmu.build import build_fmu, builtin_fmus
from plants.fmu.description import default_mapping, map_by_name, offered_interfaces, read_fmu
from plants.fmu.fmi2_cs import FMI2CoSimulationPlant
from plants.fmu.fmi2_me import FMI2ModelExchangePlant
from plants.fmu.fmi3_cs import FMI3CoSimulationPlant

__all__ = [
    "FMI2CoSimulationPlant", "FMI2ModelExchangePlant", "FMI3CoSimulationPlant", "FMUPlant",
    "build_fmu", "builtin_fmus", "default_mapping", "map_by_name", "offered_interfaces", "open_fmu", "read_fmu",
]

#: (FMI version, interface) -> the plant class that runs it
FLAVOURS: dict[tuple[str, str], type[FMUPlant]] = {
    (cls.fmi_version, cls.interface): cls
    for cls in (FMI2CoSimulationPlant, FMI2ModelExchangePlant, FMI3CoSimulationPlant)
}


def open_fmu(
    path: str | Path,
    states: Mapping[str, str],
    inputs: Mapping[str, str],
    parameters: Mapping[str, Any] | None = None,
    start_values: Mapping[str, Any] | None = None,
    interface: str = "cs",
    rtol: float = 1e-10,
    atol: float = 1e-12,
    method: str = "dop853",
) -> FMUPlant:
    """Check the FMU at ``path`` against the mapping and open it, initialized at its start values.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    states : mapping of str to str
        Controller state name -> FMU variable (Real, output or local), in state order.
    inputs : mapping of str to str
        Controller input name -> FMU variable of causality ``input``, in input order.
    parameters : mapping of str to number, optional
        FMU parameter -> value, set before each initialization.
    start_values : mapping of str to number, optional
        FMU variable -> start value, set before each initialization.
    interface : {"cs", "me"}
        Co-Simulation (the FMU integrates) or Model Exchange (integrated here).
    rtol, atol : float
        Tolerances: ``rtol`` is passed to the FMU; both drive the Model Exchange integrator.
    method : {"dop853", "dopri5"}
        Model Exchange integrator (scipy's explicit Runge-Kutta codes).

    Returns
    -------
    FMUPlant
        A :class:`plants.base.Plant` of the flavour the FMU's version and ``interface`` call for.
    """
    path = Path(path)
    md = read_fmu(path, interface)
    flavour = FLAVOURS[(md.fmiVersion, interface)]
    return flavour(path, md, states, inputs, parameters, start_values, rtol=rtol, atol=atol, method=method)
