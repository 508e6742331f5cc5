"""What the plant is and how it is integrated: :class:`PlantSpec`, and :func:`open_plant` to build it.

Two kinds, swapped by one line of a scenario's ``[plant]`` table (or the command line's
``--plant``)::

    PlantSpec(kind="python", model="plants.lotka_volterra:LotkaVolterra", params={"alpha": 0.25})
    PlantSpec(kind="fmu", path="models/lv.fmu", states={"prey": "x1", "predator": "x2"},
              inputs={"u_prey": "u1", "u_predator": "u2"}, interface="cs")   # or "me"

``path = "builtin:<name>"`` names an FMU built from ``plants/fmu_src/<name>`` on demand
(``fmi_version = "2.0"`` or ``"3.0"``). Omitted ``states``/``inputs`` of a built-in FMU take
its default mapping; of any other FMU, its Real outputs and inputs under their own names.

A spec is plain data that any user of the library builds; it checks what only the plants
library knows (kinds, integrators, interfaces, built-in FMUs) when it is made and raises
:class:`plants.errors.PlantConfigError`. Reading a ``[plant]`` table from TOML (keys, types,
"did you mean") is the scenario's job (``cosim.scenario.schema``).
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plants.base import Plant
from plants.errors import PlantConfigError
from plants.python_model import METHODS

KINDS = ("python", "fmu", "ssp")
ALGORITHMS = ("jacobi", "gauss-seidel")
BUILTIN_PREFIX = "builtin:"
#: controller name -> FMU variable of the built-in FMUs, used when the scenario maps none
BUILTIN_MAPPINGS = {
    "lotka_volterra": ({"prey": "x1", "predator": "x2"}, {"u_prey": "u1", "u_predator": "u2"}),
}


@dataclass(frozen=True)
class PlantSpec:
    """What the plant is and how it is integrated.

    Attributes
    ----------
    kind : {"python", "fmu", "ssp"}
        ``"ssp"``: a system of FMUs (an ``.ssp`` archive or a folder with SystemStructure.ssd,
        or ``"builtin:<name>"``), opened by :func:`cosim.system.open_plant` (it needs the
        service's master, so :func:`open_plant` here refuses it).
    model : str
        ``"file.py:Class"`` or ``"package.module:Class"`` (kind ``"python"``).
    params : dict
        Keyword arguments of the model class (kind ``"python"``).
    path : str
        The ``.fmu`` file, or ``"builtin:<name>"`` (kind ``"fmu"``).
    states, inputs : dict of str to str
        Controller state/input name -> FMU variable, in vector order (kind ``"fmu"``); -> a
        system connector or ``component.variable`` (kind ``"ssp"``).
    parameters, start_values : dict of str to number
        FMU parameters and start values set before initialization (kind ``"fmu"``);
        ``component.variable`` -> value (kind ``"ssp"``).
    algorithm : {"jacobi", "gauss-seidel"}
        How a system's FMUs step (kind ``"ssp"``).
    step : float or None
        A system's communication step [s] (kind ``"ssp"``), dividing the sampling period.
    interface : {"cs", "me"}
        FMU Co-Simulation or Model Exchange.
    fmi_version : {"2.0", "3.0"}
        FMI version of a built-in FMU.
    rtol, atol : float
        Integration tolerances (relative, absolute).
    method : str
        Integrator of Python models and Model Exchange FMUs.
    """

    kind: str
    model: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    path: str = ""
    states: dict[str, str] = field(default_factory=dict)
    inputs: dict[str, str] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)
    start_values: dict[str, Any] = field(default_factory=dict)
    interface: str = "cs"
    fmi_version: str = "2.0"
    rtol: float = 1e-10
    atol: float = 1e-12
    method: str = "dop853"
    algorithm: str = "jacobi"
    step: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise PlantConfigError(f"kind {self.kind!r} is not known; use one of {', '.join(map(repr, KINDS))}")
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise PlantConfigError(f"{name} must be a positive finite number, got {value!r}")
        if self.method not in METHODS:
            close = difflib.get_close_matches(str(self.method), METHODS, n=1)
            raise PlantConfigError(
                f"method {self.method!r} is not known{f'; did you mean {close[0]!r}?' if close else ''} "
                f"(methods: {', '.join(METHODS)})"
            )
        if self.kind == "python":
            if not self.model:
                raise PlantConfigError("kind 'python' needs model = 'file.py:Class' or 'package.module:Class'")
            return
        if self.kind == "ssp":
            if not self.path:
                raise PlantConfigError("kind 'ssp' needs path = 'system.ssp' (or a folder with SystemStructure.ssd)")
            if self.algorithm not in ALGORITHMS:
                raise PlantConfigError(f"algorithm {self.algorithm!r} is not known; use 'jacobi' or 'gauss-seidel'")
            if self.step is not None and (isinstance(self.step, bool) or not isinstance(self.step, (int, float))
                                          or not (math.isfinite(self.step) and self.step > 0)):
                raise PlantConfigError(f"step must be a positive number of seconds, got {self.step!r}")
            return
        if not self.path:
            raise PlantConfigError("kind 'fmu' needs path = 'file.fmu' or 'builtin:<name>'")
        if self.interface not in ("cs", "me"):
            raise PlantConfigError(f"interface {self.interface!r} is not known; use 'cs' or 'me'")
        if self.fmi_version not in ("2.0", "3.0"):
            raise PlantConfigError(f"fmi_version {self.fmi_version!r} is not known; use '2.0' or '3.0'")
        if self.path.startswith(BUILTIN_PREFIX) and self.path[len(BUILTIN_PREFIX):] not in BUILTIN_MAPPINGS:
            raise PlantConfigError(
                f"path {self.path!r}: no such built-in FMU; built-in: "
                f"{', '.join(BUILTIN_PREFIX + n for n in BUILTIN_MAPPINGS)}"
            )
        if self.method not in ("dop853", "dopri5"):
            raise PlantConfigError(f"method {self.method!r} cannot integrate an FMU; use 'dop853' or 'dopri5'")


def open_plant(spec: PlantSpec, base_dir: str | Path | None = None) -> Plant:
    """Build the plant ``spec`` describes (building a built-in FMU first if needed).

    Parameters
    ----------
    spec : PlantSpec
    base_dir : str or Path, optional
        Directory that relative model and FMU paths are taken from (the scenario's).
    """
    if spec.kind == "python":
        from plants.loading import instantiate
        from plants.python_model import PythonModelPlant

        model = instantiate(spec.model, spec.params, base_dir)
        return PythonModelPlant(model, rtol=spec.rtol, atol=spec.atol, method=spec.method)
    if spec.kind == "ssp":
        raise PlantConfigError("a plant of kind 'ssp' (a system of FMUs) is stepped by the service's master; open it "
                               "with cosim.system.open_plant")

    from plants.fmu import build_fmu, default_mapping, open_fmu

    states, inputs = spec.states, spec.inputs
    if spec.path.startswith(BUILTIN_PREFIX):
        name = spec.path[len(BUILTIN_PREFIX):]
        path = build_fmu(name, spec.fmi_version)
        default_states, default_inputs = BUILTIN_MAPPINGS[name]
        states, inputs = states or default_states, inputs or default_inputs
    else:
        path = Path(spec.path).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not states or not inputs:
            default_states, default_inputs = default_mapping(path, spec.interface)
            states, inputs = states or default_states, inputs or default_inputs
    return open_fmu(
        path, states, inputs, spec.parameters, spec.start_values,
        interface=spec.interface, rtol=spec.rtol, atol=spec.atol, method=spec.method,
    )
