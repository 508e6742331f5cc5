"""What an FMU is and whether a scenario's mapping fits it: every check made before loading a binary.

:func:`read_fmu` checks the archive, its ``modelDescription.xml``, the FMI version and
interface and the platform binaries; :func:`map_by_name` maps a controller's names onto the
FMU's own (never by position); :func:`fit_mapping` checks the states, inputs,
parameters and start values a scenario names against the variables the FMU declares.
Each refusal is an :class:`plants.errors.FMUError` naming the problem and the fix.
"""
from __future__ import annotations

import difflib
import re
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import fmpy
from fmpy.model_description import ModelDescription, ScalarVariable, read_model_description

from plants.errors import FMUError

INTERFACES = ("cs", "me")
FMI_VERSIONS = ("2.0", "3.0")
REAL_TYPES = ("Real", "Float64")
#: variable types a parameter or start value may have, per FMI version
SETTABLE_TYPES = {"2.0": ("Real", "Integer", "Boolean"), "3.0": ("Float64", "Int32", "Boolean")}
#: an input must be settable during the run, a state readable
READABLE = ("output", "local")


def read_fmu(path: str | Path, interface: str) -> ModelDescription:
    """Check that ``path`` is an FMU this adapter can run through ``interface``.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    interface : {"cs", "me"}
        Co-Simulation or Model Exchange.

    Returns
    -------
    ModelDescription
        fmpy's parsed ``modelDescription.xml``.
    """
    path = Path(path)
    if interface not in INTERFACES:
        raise FMUError(f"interface {interface!r} is not known; use 'cs' (Co-Simulation) or 'me' (Model Exchange)")
    if not path.is_file():
        raise FMUError(f"FMU file {path} does not exist; check the plant path in the scenario")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path} is not a zip archive, so not an FMU; export the model as an .fmu")
    with zipfile.ZipFile(path) as archive:
        if "modelDescription.xml" not in archive.namelist():
            raise FMUError(f"{path} is a zip archive without modelDescription.xml, so not an FMU")
        try:
            version = ElementTree.fromstring(archive.read("modelDescription.xml")).get("fmiVersion")
        except ElementTree.ParseError as exc:
            raise FMUError(f"{path}: modelDescription.xml is not well-formed XML: {exc}") from exc
    # checked before fmpy parses, so that an FMI 1.0 FMU is refused by its version, not its layout
    if version not in FMI_VERSIONS:
        raise FMUError(
            f"{path.name} is an FMI {version} FMU; supported are FMI 2.0 (Co-Simulation, Model Exchange) "
            "and FMI 3.0 (Co-Simulation)"
        )
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions for malformed descriptions
        raise FMUError(f"{path}: modelDescription.xml cannot be read: {exc}") from exc
    kinds = _interfaces(md)
    if interface not in kinds:
        offered = " and ".join({"cs": "Co-Simulation", "me": "Model Exchange"}[k] for k in kinds) or "no interface"
        raise FMUError(
            f"{path.name} does not offer {'Co-Simulation' if interface == 'cs' else 'Model Exchange'} "
            f"(it offers {offered}); set interface = {kinds[0]!r}" if kinds else f"{path.name} offers no interface"
        )
    if md.fmiVersion == "3.0" and interface == "me":
        raise FMUError(f"{path.name}: FMI 3.0 Model Exchange is not supported; use interface = 'cs'")
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform not in platforms:
        raise FMUError(
            f"{path.name} has no binary for this platform ({fmpy.platform}); it has "
            f"{', '.join(platforms) or 'no binaries'}. Export it for {fmpy.platform}"
        )
    return md


def offered_interfaces(path: str | Path) -> tuple[str, ...]:
    """The interfaces (of :data:`INTERFACES`) the FMU at ``path`` declares; empty if its
    modelDescription.xml cannot be read (:func:`read_fmu` says why)."""
    try:
        md = read_model_description(str(path), validate=False)
    except Exception:  # fmpy raises bare Exceptions for malformed descriptions
        return ()
    return _interfaces(md)


def _interfaces(md: ModelDescription) -> tuple[str, ...]:
    """The interfaces (of :data:`INTERFACES`) a model description declares, Co-Simulation first."""
    return tuple(k for k, part in (("cs", md.coSimulation), ("me", md.modelExchange)) if part is not None)


def default_mapping(path: str | Path, interface: str) -> tuple[dict[str, str], dict[str, str]]:
    """The mapping used when a scenario gives none: the FMU's Real outputs and inputs by name.

    Returns
    -------
    states, inputs : dict of str to str
        Identity maps over the output and input variable names, in modelDescription order.
    """
    md = read_fmu(path, interface)
    outputs = {v.name: v.name for v in md.modelVariables if v.causality == "output" and v.type in REAL_TYPES}
    inputs = {v.name: v.name for v in md.modelVariables if v.causality == "input" and v.type in REAL_TYPES}
    return outputs, inputs


def map_by_name(
    path: str | Path, interface: str, state_names: Sequence[str], input_names: Sequence[str]
) -> tuple[dict[str, str], dict[str, str]]:
    """Map a controller's states and inputs onto the FMU variables of the same names.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    interface : {"cs", "me"}
    state_names, input_names : sequence of str
        The controller's names, in vector order.

    Returns
    -------
    states, inputs : dict of str to str
        Identity maps in the controller's order.

    Raises
    ------
    FMUError
        Some name is not a readable (state) or input variable of the FMU: the message lists the
        FMU's variables and suggests a ``[plant]`` mapping to fill in. Nothing is bound by position.
    """
    path = Path(path)
    md = read_fmu(path, interface)
    readable = [v.name for v in md.modelVariables if v.causality in READABLE and v.type in REAL_TYPES]
    settable = [v.name for v in md.modelVariables if v.causality == "input" and v.type in REAL_TYPES]
    missing = [n for n in state_names if n not in readable] + [n for n in input_names if n not in settable]
    if not missing:
        return {n: n for n in state_names}, {n: n for n in input_names}

    def table(names: Sequence[str], candidates: list[str]) -> str:
        picks = pair_by_stem(names, candidates)
        return "{ " + ", ".join(f'{n} = "{picks.get(n, "?")}"' for n in names) + " }"

    raise FMUError(
        f"{path.name} has no variable named {missing[0]!r}"
        f"{' (nor ' + ', '.join(map(repr, missing[1:])) + ')' if missing[1:] else ''}, so the controller's "
        f"states {tuple(state_names)} and inputs {tuple(input_names)} cannot be mapped by name. Its outputs and "
        f"locals: {', '.join(readable) or 'none'}; its inputs: {', '.join(settable) or 'none'}. Map them in the "
        f"scenario; below, each name is paired with the FMU variable of the same stem (x0 with x[0]) and \"?\" "
        f"marks a name with none: fill those in, then run cosim check, which steps the plant against the "
        f"controller's model\n[plant]\nkind = \"fmu\"\npath = \"{path}\"\nstates = {table(state_names, readable)}"
        f"\ninputs = {table(input_names, settable)}"
    )


def _stem(name: str) -> str:
    """A name without case, brackets, dots or underscores: ``x[0]``, ``X_0`` and ``x0`` share ``x0``."""
    return re.sub(r"[^0-9a-z]", "", name.lower())


def pair_by_stem(names: Sequence[str], candidates: Sequence[str]) -> dict[str, str]:
    """Each name paired with the one candidate of the same stem; names with none or several are left out.

    Never by position: an FMU declaring ``x[0], x[1], v[0], v[1]`` pairs ``v0`` with ``v[0]``
    whatever the controller's order.
    """
    stems: dict[str, list[str]] = {}
    for candidate in candidates:
        stems.setdefault(_stem(candidate), []).append(candidate)
    return {n: stems[_stem(n)][0] for n in names if len(stems.get(_stem(n), ())) == 1}


@dataclass(frozen=True)
class FittedMapping:
    """The FMU variables behind a scenario's mapping, checked against the model description.

    Attributes
    ----------
    state_names, input_names : tuple of str
        Controller names, length ``nx`` and ``nu``, in vector order.
    states, inputs : tuple of ScalarVariable
        The FMU variable behind each state and input, in the same order.
    settings : tuple of (ScalarVariable, number)
        Parameters, then start values, to set before each initialization.
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    states: tuple[ScalarVariable, ...]
    inputs: tuple[ScalarVariable, ...]
    settings: tuple[tuple[ScalarVariable, Any], ...]


def fit_mapping(
    md: ModelDescription,
    path: Path,
    states: Mapping[str, str],
    inputs: Mapping[str, str],
    parameters: Mapping[str, Any] | None = None,
    start_values: Mapping[str, Any] | None = None,
) -> FittedMapping:
    """Resolve and check a scenario's mapping onto the variables of the FMU at ``path``.

    Parameters
    ----------
    md : ModelDescription
        The FMU's description, from :func:`read_fmu`.
    path : Path
        The ``.fmu`` file (its name appears in the messages).
    states : mapping of str to str
        Controller state name -> FMU variable (Real, output or local, with a settable start).
    inputs : mapping of str to str
        Controller input name -> FMU variable of causality ``input`` (Real).
    parameters, start_values : mapping of str to number, optional
        FMU parameter / variable -> value, of a type :data:`SETTABLE_TYPES` allows.
    """
    if not states:
        raise FMUError("the plant maps no states; map each controller state to an FMU variable")
    variables = {v.name: v for v in md.modelVariables}
    state_vars = [_lookup(variables, path, "state", s, fmu_name) for s, fmu_name in states.items()]
    input_vars = [_lookup(variables, path, "input", i, fmu_name) for i, fmu_name in inputs.items()]
    for name, var in zip(states, state_vars):
        _check_state(name, var, path)
    for name, var in zip(inputs, input_vars):
        _check_input(name, var, md, path)
    settings = (
        *(_check_setting(md, path, "parameter", variables, n, v) for n, v in (parameters or {}).items()),
        *(_check_setting(md, path, "start value", variables, n, v) for n, v in (start_values or {}).items()),
    )
    return FittedMapping(tuple(states), tuple(inputs), tuple(state_vars), tuple(input_vars), settings)


def _nearest(name: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(name, candidates, n=3, cutoff=0.5)
    return f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""


def _names_of(variables: list[ScalarVariable]) -> str:
    return ", ".join(v.name for v in variables) if variables else "none"


def _lookup(variables: dict[str, ScalarVariable], path: Path, role: str, name: str, fmu_name: str) -> ScalarVariable:
    if not isinstance(fmu_name, str) or fmu_name not in variables:
        raise FMUError(
            f"{role} {name!r} maps to {fmu_name!r}, which is not a variable of {path.name}"
            f"{_nearest(str(fmu_name), list(variables))}"
        )
    return variables[fmu_name]


def _check_state(name: str, var: ScalarVariable, path: Path) -> None:
    if var.type not in REAL_TYPES:
        raise FMUError(f"state {name!r} maps to {var.name!r} of type {var.type}; a state must be a Real variable")
    if var.causality not in READABLE:
        raise FMUError(
            f"state {name!r} maps to {var.name!r} whose causality is {var.causality!r}; a state must be an "
            f"output or local variable of {path.name}"
        )
    if var.initial not in ("exact", "approx", None) or var.start is None:
        raise FMUError(
            f"state {name!r} maps to {var.name!r}, which has no settable start value (initial = "
            f"{var.initial!r}), so reset(x0) cannot set it"
        )


def _check_input(name: str, var: ScalarVariable, md: ModelDescription, path: Path) -> None:
    if var.causality != "input":
        inputs = [v for v in md.modelVariables if v.causality == "input"]
        raise FMUError(
            f"input {name!r} maps to {var.name!r} whose causality is {var.causality!r}, not 'input'; "
            f"the inputs of {path.name} are: {_names_of(inputs)}"
        )
    if var.type not in REAL_TYPES:
        raise FMUError(f"input {name!r} maps to {var.name!r} of type {var.type}; an input must be Real")


def _check_setting(
    md: ModelDescription, path: Path, role: str, variables: dict[str, ScalarVariable], name: str, value: Any
) -> tuple[ScalarVariable, Any]:
    var = _lookup(variables, path, role, name, name)
    if role == "parameter" and var.causality not in ("parameter", "structuralParameter"):
        params = [v for v in variables.values() if v.causality == "parameter"]
        raise FMUError(
            f"parameter {name!r} has causality {var.causality!r} in {path.name}, not 'parameter'; its "
            f"parameters are: {_names_of(params)} (use start_values for other variables)"
        )
    if role == "start value" and (
        var.variability == "constant" or (var.causality not in ("input", "parameter") and var.initial not in ("exact", "approx"))
    ):
        raise FMUError(
            f"start value for {name!r}: the variable (causality {var.causality!r}, initial {var.initial!r}) "
            "has no start value that can be set"
        )
    settable = SETTABLE_TYPES[md.fmiVersion]
    if var.type not in settable:
        raise FMUError(f"{role} {name!r} is of type {var.type}; only {', '.join(settable)} can be set")
    if isinstance(value, bool) != (var.type == "Boolean") or not isinstance(value, (int, float)):
        raise FMUError(f"{role} {name!r} is of type {var.type}; got {value!r}")
    if var.type in ("Integer", "Int32") and float(value) != int(value):
        raise FMUError(f"{role} {name!r} is an integer variable; got {value!r}")
    return var, value
