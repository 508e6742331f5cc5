"""Systems of FMUs (SSP): read an SSD, check it, and step its FMUs as one plant with the master.

:func:`~cosim.system.ssp.read_system` reads and checks an ``.ssp`` archive or folder;
:func:`open_system_plant` makes it a :class:`~plants.base.Plant` whose FMUs are the
components of a :class:`~cosim.execution.Execution`; :func:`open_plant` opens any
scenario plant, a system here and every other kind through :func:`plants.spec.open_plant`;
:func:`state_sources` names the component output behind each state and :func:`signal_names`
the other component outputs a run logs (for the log and the views).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from cosim.system.build import build_system, builtin_systems, system_path
from cosim.system.plant import Port, SystemPlant, check_step, open_system_plant, signal_names, state_sources
from cosim.system.ssp import SystemDescription, read_system, unpack

if TYPE_CHECKING:
    from plants.base import Plant
    from plants.spec import PlantSpec

__all__ = ["Port", "SystemDescription", "SystemPlant", "build_system", "builtin_systems", "check_step", "open_plant",
           "open_system_plant", "read_system", "signal_names", "state_sources", "system_path", "unpack"]


def open_plant(spec: PlantSpec, base_dir: str | Path | None = None) -> Plant:
    """The plant ``spec`` describes: a system of FMUs (kind ``"ssp"``) here, any other through plants.spec."""
    if spec.kind != "ssp":
        from plants.spec import open_plant as open_library_plant

        return open_library_plant(spec, base_dir)
    path = system_path(spec.path)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    return open_system_plant(path, spec.states, spec.inputs, spec.step, spec.algorithm, spec.parameters, spec.rtol)
