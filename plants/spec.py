"""The ``[plant]`` section of a scenario: which plant, built how.

Two kinds, swapped by one line of the scenario (or the CLI's ``--plant``)::

    [plant]                                   [plant]
    kind = "python"                           kind = "fmu"
    model = "plants.lotka_volterra:LotkaVolterra"   path = "models/lv.fmu"   # or "builtin:lotka_volterra"
    params = { alpha = 0.25 }                 states = { prey = "x1", predator = "x2" }
    rtol = 1e-10                              inputs = { u_prey = "u1", u_predator = "u2" }
                                              interface = "cs"             # or "me"

``path = "builtin:<name>"`` names an FMU built from ``plants/fmu_src/<name>`` on demand
(``fmi_version = "2.0"`` or ``"3.0"``). Omitted ``states``/``inputs`` of a built-in FMU take
its default mapping; of any other FMU, its Real outputs and inputs under their own names.
The shorthand strings ``"python:<module:Class>"`` and ``"fmu:<path>"`` select a plant on
the command line.
"""
from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from plants.base import Plant
from plants.errors import PlantConfigError
from plants.python_model import METHODS

KINDS = ("python", "fmu")
BUILTIN_PREFIX = "builtin:"
#: controller name -> FMU variable of the built-in FMUs, used when the scenario maps none
BUILTIN_MAPPINGS = {
    "lotka_volterra": ({"prey": "x1", "predator": "x2"}, {"u_prey": "u1", "u_predator": "u2"}),
}
COMMON_KEYS = ("kind", "rtol", "atol", "method")
KEYS = {
    "python": (*COMMON_KEYS, "model", "params"),
    "fmu": (*COMMON_KEYS, "path", "states", "inputs", "parameters", "start_values", "interface", "fmi_version"),
}


@dataclass(frozen=True)
class PlantSpec:
    """What the plant is and how it is integrated.

    Attributes
    ----------
    kind : {"python", "fmu"}
    model : str
        ``"file.py:Class"`` or ``"package.module:Class"`` (kind ``"python"``).
    params : dict
        Keyword arguments of the model class (kind ``"python"``).
    path : str
        The ``.fmu`` file, or ``"builtin:<name>"`` (kind ``"fmu"``).
    states, inputs : dict of str to str
        Controller state/input name -> FMU variable, in vector order (kind ``"fmu"``).
    parameters, start_values : dict of str to number
        FMU parameters and start values set before initialization (kind ``"fmu"``).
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

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> PlantSpec:
        """Parse and check a ``[plant]`` table; a PlantConfigError names the first bad key."""
        if not isinstance(d, Mapping):
            raise PlantConfigError(f"[plant] must be a table, got {type(d).__name__}")
        kind = d.get("kind")
        if kind not in KINDS:
            raise PlantConfigError(f"[plant] kind = {kind!r} is not known; use one of {', '.join(map(repr, KINDS))}")
        allowed = KEYS[kind]
        for key in d:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.5)
                others = [kd for kd, keys in KEYS.items() if kd != kind and key in keys]
                hint = f"; did you mean {close[0]!r}?" if close else ""
                if others and not close:
                    hint = f"; {key!r} belongs to a plant of another kind"
                raise PlantConfigError(f"[plant] has unknown key {key!r} for kind {kind!r}{hint} (keys: {', '.join(allowed)})")
        values: dict[str, Any] = {"kind": kind}
        for key in ("rtol", "atol"):
            if key in d:
                v = d[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                    raise PlantConfigError(f"[plant] {key} must be a positive number, got {v!r}")
                values[key] = float(v)
        for key in ("model", "path", "method", "interface", "fmi_version"):
            if key in d:
                if not isinstance(d[key], str) or not d[key]:
                    raise PlantConfigError(f"[plant] {key} must be a non-empty string, got {d[key]!r}")
                values[key] = d[key]
        for key in ("params", "parameters", "start_values", "states", "inputs"):
            if key in d:
                table = d[key]
                if not isinstance(table, Mapping):
                    raise PlantConfigError(f"[plant] {key} must be a table, got {table!r}")
                if key in ("states", "inputs") and not all(isinstance(v, str) for v in table.values()):
                    raise PlantConfigError(f"[plant] {key} must map controller names to FMU variable names (strings)")
                values[key] = dict(table)
        spec = cls(**values)
        spec._check()
        return spec

    @classmethod
    def from_string(cls, text: str, base: PlantSpec | None = None) -> PlantSpec:
        """Parse the CLI shorthand ``"python:<module:Class>"`` or ``"fmu:<path>"``.

        Parameters
        ----------
        text : str
            The shorthand.
        base : PlantSpec, optional
            The scenario's plant: its tolerances, and for an FMU its mapping, are kept.
        """
        kind, sep, rest = text.partition(":")
        if not sep or kind not in KINDS or not rest:
            raise PlantConfigError(
                f"plant {text!r} must be 'python:<module:Class>' or 'fmu:<path.fmu>' "
                "(or 'fmu:builtin:lotka_volterra')"
            )
        spec = base if base is not None and base.kind == kind else cls(kind=kind)
        if base is not None:
            spec = replace(spec, rtol=base.rtol, atol=base.atol)
        spec = replace(spec, model=rest) if kind == "python" else replace(spec, path=rest)
        spec._check()
        return spec

    def _check(self) -> None:
        if self.method not in METHODS:
            close = difflib.get_close_matches(self.method, METHODS, n=1)
            raise PlantConfigError(
                f"[plant] method {self.method!r} is not known{f'; did you mean {close[0]!r}?' if close else ''} "
                f"(methods: {', '.join(METHODS)})"
            )
        if self.kind == "python":
            if not self.model:
                raise PlantConfigError("[plant] kind = 'python' needs model = 'file.py:Class' or 'package.module:Class'")
            return
        if not self.path:
            raise PlantConfigError("[plant] kind = 'fmu' needs path = 'file.fmu' or 'builtin:<name>'")
        if self.interface not in ("cs", "me"):
            raise PlantConfigError(f"[plant] interface {self.interface!r} is not known; use 'cs' or 'me'")
        if self.fmi_version not in ("2.0", "3.0"):
            raise PlantConfigError(f"[plant] fmi_version {self.fmi_version!r} is not known; use '2.0' or '3.0'")
        if self.path.startswith(BUILTIN_PREFIX) and self.path[len(BUILTIN_PREFIX):] not in BUILTIN_MAPPINGS:
            raise PlantConfigError(
                f"[plant] path {self.path!r}: no such built-in FMU; built-in: "
                f"{', '.join(BUILTIN_PREFIX + n for n in BUILTIN_MAPPINGS)}"
            )
        if self.method not in ("dop853", "dopri5"):
            raise PlantConfigError(f"[plant] method {self.method!r} cannot integrate an FMU; use 'dop853' or 'dopri5'")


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
