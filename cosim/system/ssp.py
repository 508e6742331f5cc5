"""Read a system of FMUs from SSP 1.0: an ``.ssp`` archive, or a folder holding ``SystemStructure.ssd``.

What is read: the system's components (FMUs, their ``source`` inside the archive or folder;
Co-Simulation, or FMI 2.0 Model Exchange integrated here, as the component's SSP
``implementation`` asks: ``any``, the default, takes Co-Simulation where the FMU offers it), their connectors (kind ``input``, ``output`` or ``parameter``; type
``Real`` where connected), the system's own input and output connectors, the connections
(with an ``ssc:LinearTransformation``'s factor and offset, or the linear conversion between
the connectors' units from ``ssd:Units``), and each component's parameter bindings (an
``.ssv`` file, or a parameter set written inline). Everything is checked before an FMU is
instantiated; each refusal is one :class:`~cosim.errors.ConfigError` line naming the problem.

Why the standard library's XML and not pyssp-standard: pyssp-standard 0.9.1 (PyPI) reads
a connection's four names and drops what it carries (``Connection.__read__`` leaves its
``transformation`` None), so factor, offset and units would have to be read here anyway; and
it needs lxml, pint and xmlschema. The part of the format a master needs is small and is
read here with :mod:`xml.etree.ElementTree`.
"""
from __future__ import annotations

import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

from cosim.errors import ConfigError

SSD_FILE = "SystemStructure.ssd"
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
#: SSP connector type -> the FMI 2.0 / 3.0 variable types it matches
TYPES = {
    "Real": ("Real", "Float64", "Float32"),
    "Integer": ("Integer", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64"),
    "Boolean": ("Boolean",),
    "String": ("String",),
    "Enumeration": ("Enumeration",),
}
COMPONENT_KINDS = ("input", "output", "parameter")
#: SSP's ``implementation`` of a component -> the FMI interfaces it may run through, in preference order
IMPLEMENTATIONS = {"any": ("cs", "me"), "CoSimulation": ("cs",), "ModelExchange": ("me",)}
SYSTEM_KINDS = ("input", "output")
#: the exponents of a unit's BaseUnit, in SSP's order
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class Connector:
    """A connector of a component or of the system.

    Attributes
    ----------
    name : str
    kind : {"input", "output", "parameter"}
    type : str or None
        The SSP type (``"Real"``, ...), None if the connector declares none.
    unit : str or None
    """

    name: str
    kind: str
    type: str | None
    unit: str | None


@dataclass(frozen=True)
class Variable:
    """What the system needs to know of an FMU variable: causality, type and start."""

    causality: str
    type: str
    initial: str | None
    start: float | None


@dataclass(frozen=True)
class ComponentDescription:
    """One FMU of the system.

    Attributes
    ----------
    name : str
        Unique within the system.
    fmu : Path
        The ``.fmu`` file (inside the folder the archive was unpacked into).
    connectors : dict of str to Connector
    parameters : dict of str to number
        The values of its parameter bindings, in file order (a later binding wins).
    variables : dict of str to Variable
        Every variable its modelDescription.xml declares.
    feedthrough : dict of str to tuple of str
        Output -> the inputs it depends on directly.
    interface : {"cs", "me"}
        How it runs: Co-Simulation, or Model Exchange (:data:`IMPLEMENTATIONS`).
    """

    name: str
    fmu: Path
    connectors: dict[str, Connector]
    parameters: dict[str, float | int | bool]
    variables: dict[str, Variable]
    feedthrough: dict[str, tuple[str, ...]]
    interface: str = "cs"


@dataclass(frozen=True)
class ConnectionDescription:
    """``end = factor * start + offset``; an element of None is the system itself.

    Attributes
    ----------
    start, end : tuple of (str or None, str)
        (component or None, connector).
    factor, offset : float
    """

    start: tuple[str | None, str]
    end: tuple[str | None, str]
    factor: float = 1.0
    offset: float = 0.0

    def __str__(self) -> str:
        return f"{_dotted(self.start)} -> {_dotted(self.end)}"


@dataclass(frozen=True)
class SystemDescription:
    """A system of FMUs as an SSD describes it, checked.

    Attributes
    ----------
    name : str
    source : Path
        The archive or folder it was read from.
    components : dict of str to ComponentDescription
        In the SSD's order (the default Gauss-Seidel sequence).
    connectors : dict of str to Connector
        The system's own inputs and outputs.
    connections : tuple of ConnectionDescription
    """

    name: str
    source: Path
    components: dict[str, ComponentDescription]
    connectors: dict[str, Connector]
    connections: tuple[ConnectionDescription, ...]


def unpack(path: str | Path, into: str | Path) -> Path:
    """The folder holding the system's ``SystemStructure.ssd``: ``path`` itself, or the archive unpacked ``into``.

    Raises
    ------
    ConfigError
        ``path`` is neither a folder with an SSD nor a zip archive with one at its root.
    """
    path = Path(path)
    if path.is_dir():
        if not (path / SSD_FILE).is_file():
            raise ConfigError(f"{path} is a folder without {SSD_FILE}; an SSP system needs one at its root")
        return path
    if not path.is_file():
        raise ConfigError(f"SSP file {path} does not exist; check the plant path in the scenario")
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"{path} is not a zip archive, so not an .ssp; zip {SSD_FILE} and its resources")
    with zipfile.ZipFile(path) as archive:
        if SSD_FILE not in archive.namelist():
            raise ConfigError(f"{path.name} has no {SSD_FILE} at its root, so it is not an SSP archive")
        archive.extractall(into)
    return Path(into)


def read_system(folder: str | Path, source: str | Path | None = None) -> SystemDescription:
    """Read and check the system in ``folder`` (from :func:`unpack`).

    Parameters
    ----------
    folder : str or Path
        Holds ``SystemStructure.ssd`` and the files it names.
    source : str or Path, optional
        The archive or folder the user named, for the messages (default ``folder``).

    Raises
    ------
    ConfigError
        A missing FMU, an unknown connector, a type or causality mismatch, an input connected
        twice, or a malformed SSD, SSV or unit; the first found, one line.
    """
    folder = Path(folder)
    source = Path(source) if source is not None else folder
    root = _parse(folder / SSD_FILE, source.name)
    system = root.find("ssd:System", NS)
    if system is None:
        raise ConfigError(f"{source.name}: {SSD_FILE} has no ssd:System element")
    units = _units(root, source.name)
    components = {}
    for element in system.findall("ssd:Elements/*", NS):
        if element.tag != f"{{{NS['ssd']}}}Component":
            raise ConfigError(f"{source.name}: element {element.get('name')!r} is not an ssd:Component; nested systems "
                              "are not supported, flatten them into one system")
        component = _component(element, folder, source.name)
        if component.name in components:
            raise ConfigError(f"{source.name}: two components are named {component.name!r}; names must be unique")
        components[component.name] = component
    connectors = {c.name: c for c in _connectors(system, f"system {system.get('name')!r}", SYSTEM_KINDS)}
    connections = tuple(
        _connection(c, components, connectors, units, source.name) for c in system.findall("ssd:Connections/ssd:Connection", NS)
    )
    fed: dict[tuple[str | None, str], ConnectionDescription] = {}
    for c in connections:
        if c.end in fed:
            raise ConfigError(f"{source.name}: input {_dotted(c.end)} is connected twice: from {_dotted(fed[c.end].start)} "
                              f"and from {_dotted(c.start)}; connect each input once")
        fed[c.end] = c
    return SystemDescription(system.get("name") or source.stem, source, components, connectors, connections)


def _parse(path: Path, label: str) -> ElementTree.Element:
    try:
        return ElementTree.parse(path).getroot()
    except ElementTree.ParseError as exc:
        raise ConfigError(f"{label}: {path.name} is not well-formed XML: {exc}") from exc


def _dotted(end: tuple[str | None, str]) -> str:
    return end[1] if end[0] is None else f"{end[0]}.{end[1]}"


def _connectors(parent: ElementTree.Element, owner: str, kinds: tuple[str, ...]) -> list[Connector]:
    found = []
    for c in parent.findall("ssd:Connectors/ssd:Connector", NS):
        name, kind = c.get("name"), c.get("kind")
        if not name:
            raise ConfigError(f"{owner}: a connector has no name")
        if kind not in kinds:
            raise ConfigError(f"{owner}: connector {name!r} has kind {kind!r}; supported kinds: {', '.join(kinds)}")
        typed = [child for child in c if child.tag.startswith(f"{{{NS['ssc']}}}") and child.tag.split("}")[1] in TYPES]
        kind_of = typed[0].tag.split("}")[1] if typed else None
        found.append(Connector(name, kind, kind_of, typed[0].get("unit") if typed else None))
    return found


def _component(element: ElementTree.Element, folder: Path, label: str) -> ComponentDescription:
    name, source = element.get("name"), element.get("source")
    if not name or not source:
        raise ConfigError(f"{label}: every ssd:Component needs a name and a source (the FMU)")
    kind = element.get("type", "application/x-fmu-sharedlibrary")
    if kind != "application/x-fmu-sharedlibrary":
        raise ConfigError(f"{label}: component {name!r} is of type {kind!r}; only FMUs (application/x-fmu-sharedlibrary) are supported")
    fmu = folder / source
    if not fmu.is_file():
        raise ConfigError(f"{label}: component {name!r} names the FMU {source!r}, which is not in the archive; add it "
                          f"(as {source}) or correct the source")
    implementation = element.get("implementation", "any")
    if implementation not in IMPLEMENTATIONS:
        raise ConfigError(f"{label}: component {name!r} asks for implementation {implementation!r}; supported are "
                          f"{', '.join(IMPLEMENTATIONS)}")
    interface, md = _interface(fmu, implementation, f"{label}: component {name!r}")
    variables = {
        v.name: Variable(v.causality, v.type, v.initial, float(v.start) if v.type in TYPES["Real"] and v.start is not None else None)
        for v in md.modelVariables
    }
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    declared = {u.variable.name: u.dependencies for u in md.outputs}
    feedthrough = {
        v.name: tuple(inputs) if declared.get(v.name) is None else tuple(d.name for d in declared[v.name] if d.name in inputs)
        for v in md.modelVariables if v.causality == "output"
    }
    connectors = {}
    for c in _connectors(element, f"{label}: component {name!r}", COMPONENT_KINDS):
        var = variables.get(c.name)
        if var is None:
            raise ConfigError(f"{label}: component {name!r} has a connector {c.name!r} that is not a variable of "
                              f"{fmu.name} (its variables: {', '.join(variables)})")
        if var.causality != c.kind:
            raise ConfigError(f"{label}: connector {name}.{c.name} is declared {c.kind!r} but is an {var.causality!r} "
                              f"variable of {fmu.name}; declare it {var.causality!r}")
        if c.type is not None and var.type not in TYPES[c.type]:
            raise ConfigError(f"{label}: connector {name}.{c.name} is declared {c.type} but is a {var.type} variable "
                              f"of {fmu.name}; declare it with the FMU's type")
        connectors[c.name] = c
    parameters: dict[str, float | int | bool] = {}
    for binding in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        parameters |= _binding(binding, name, folder, variables, label)
    return ComponentDescription(name, fmu, connectors, parameters, variables, feedthrough, interface)


def _interface(fmu: Path, implementation: str, where: str):
    """The first interface of ``implementation`` (:data:`IMPLEMENTATIONS`) the FMU offers, and its
    model description; else the refusal: which implementation to ask for instead, or why it cannot run."""
    from plants.errors import FMUError
    from plants.fmu import offered_interfaces, read_fmu

    first: FMUError | None = None
    for interface in IMPLEMENTATIONS[implementation]:
        try:
            return interface, read_fmu(fmu, interface)
        except FMUError as exc:
            first = first or exc
    if implementation != "any":
        offered = [{"cs": "CoSimulation", "me": "ModelExchange"}[k] for k in offered_interfaces(fmu)]
        if offered and implementation not in offered:
            raise ConfigError(f"{where} asks for implementation {implementation!r}, but {fmu.name} offers only "
                              f"{offered[0]}; set implementation=\"{offered[0]}\" (or \"any\") in the SSD") from first
    raise ConfigError(f"{where}: {first}") from first


def _binding(binding: ElementTree.Element, component: str, folder: Path, variables: Mapping[str, Variable],
             label: str) -> dict[str, float | int | bool]:
    where = f"{label}: component {component!r}'s parameter binding"
    if binding.get("prefix"):
        raise ConfigError(f"{where} has prefix {binding.get('prefix')!r}, which is not supported; name the parameters "
                          "in the set as the component's variables")
    if binding.find("ssd:ParameterMapping", NS) is not None:
        raise ConfigError(f"{where} has a ParameterMapping, which is not supported; name the parameters as the "
                          "component's variables")
    if binding.get("source"):
        ssv = folder / binding.get("source")
        if not ssv.is_file():
            raise ConfigError(f"{where} names {binding.get('source')!r}, which is not in the archive; add it or correct the source")
        parameter_set = _parse(ssv, label)
    else:
        parameter_set = binding.find("ssd:ParameterValues/ssv:ParameterSet", NS)
        if parameter_set is None:
            raise ConfigError(f"{where} has neither a source (an .ssv file) nor inline ssd:ParameterValues")
    values: dict[str, float | int | bool] = {}
    for p in parameter_set.findall("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        if name not in variables:
            raise ConfigError(f"{where} sets {name!r}, which is not a variable of the component's FMU")
        if variables[name].causality not in ("parameter", "input") and variables[name].initial not in ("exact", "approx"):
            raise ConfigError(f"{where} sets {name!r}, whose start value cannot be set (causality "
                              f"{variables[name].causality!r}, initial {variables[name].initial!r})")
        values[name] = _value(p, f"{where}, parameter {name!r}", variables[name])
    return values


def _value(p: ElementTree.Element, where: str, var: Variable) -> float | int | bool:
    typed = [child for child in p if child.tag.startswith(f"{{{NS['ssv']}}}")]
    if len(typed) != 1 or typed[0].get("value") is None:
        raise ConfigError(f"{where} needs one typed value, e.g. <ssv:Real value=\"1.5\"/>")
    kind, text = typed[0].tag.split("}")[1], typed[0].get("value")
    if kind not in ("Real", "Integer", "Boolean") or var.type not in TYPES[kind]:
        raise ConfigError(f"{where} is given as {kind} but the variable is {var.type}")
    try:
        if kind == "Boolean":
            if text not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return text in ("true", "1")
        return float(text) if kind == "Real" else int(text)
    except ValueError:
        raise ConfigError(f"{where}: {text!r} is not a {kind}") from None


def _units(root: ElementTree.Element, label: str) -> dict[str, tuple[tuple[int, ...], float, float]]:
    units = {}
    for unit in root.findall("ssd:Units/ssc:Unit", NS):
        base = unit.find("ssc:BaseUnit", NS)
        if base is None:
            raise ConfigError(f"{label}: unit {unit.get('name')!r} has no ssc:BaseUnit")
        try:
            exponents = tuple(int(base.get(b, "0")) for b in BASE_UNITS)
            units[unit.get("name")] = (exponents, float(base.get("factor", "1")), float(base.get("offset", "0")))
        except ValueError as exc:
            raise ConfigError(f"{label}: unit {unit.get('name')!r}: {exc}") from None
    return units


def _end(element: ElementTree.Element, which: str, components: Mapping[str, ComponentDescription],
         connectors: Mapping[str, Connector], label: str) -> tuple[tuple[str | None, str], Connector]:
    owner, name = element.get(f"{which}Element"), element.get(f"{which}Connector")
    shown = f"{owner}.{name}" if owner else str(name)
    if owner is None:
        if name not in connectors:
            raise ConfigError(f"{label}: connection {which} {shown!r}: the system has no connector {name!r} "
                              f"(its connectors: {', '.join(connectors) or 'none'})")
        return (None, name), connectors[name]
    if owner not in components:
        raise ConfigError(f"{label}: connection {which} {shown!r}: no component named {owner!r} "
                          f"(components: {', '.join(components)})")
    known = components[owner].connectors
    if name not in known:
        raise ConfigError(f"{label}: connection {which} {shown!r}: component {owner!r} has no connector {name!r} "
                          f"(its connectors: {', '.join(known) or 'none'})")
    return (owner, name), known[name]


def _connection(element: ElementTree.Element, components: Mapping[str, ComponentDescription],
                connectors: Mapping[str, Connector], units: Mapping[str, tuple[tuple[int, ...], float, float]],
                label: str) -> ConnectionDescription:
    start, source = _end(element, "start", components, connectors, label)
    end, target = _end(element, "end", components, connectors, label)
    shown = f"{_dotted(start)} -> {_dotted(end)}"
    # a value flows from a component's output or the system's input to a component's input or the system's output
    if source.kind != ("input" if start[0] is None else "output"):
        raise ConfigError(f"{label}: connection {shown}: its start {_dotted(start)} is a {source.kind}; a connection starts "
                          f"at {'a system input' if start[0] is None else 'an output'}")
    if target.kind != ("output" if end[0] is None else "input"):
        raise ConfigError(f"{label}: connection {shown}: its end {_dotted(end)} is a {target.kind}; a connection ends "
                          f"at {'a system output' if end[0] is None else 'an input'}")
    if start[0] is None and end[0] is None:
        raise ConfigError(f"{label}: connection {shown} joins two system connectors; connect each to a component")
    for end_, connector in ((start, source), (end, target)):
        if connector.type not in (None, "Real"):
            raise ConfigError(f"{label}: connection {shown}: {_dotted(end_)} is {connector.type}; only Real connectors "
                              "can be connected")
        if connector.type is None and end_[0] is not None:
            var = components[end_[0]].variables[end_[1]]
            if var.type not in TYPES["Real"]:
                raise ConfigError(f"{label}: connection {shown}: {_dotted(end_)} is a {var.type} variable; only Real "
                                  "connectors can be connected")
    factor, offset = 1.0, 0.0
    transformation = element.find("ssc:LinearTransformation", NS)
    if transformation is not None:
        try:
            factor, offset = float(transformation.get("factor", "1")), float(transformation.get("offset", "0"))
        except ValueError as exc:
            raise ConfigError(f"{label}: connection {shown}: LinearTransformation: {exc}") from None
    if element.get("suppressUnitConversion", "false") != "true" and source.unit != target.unit and source.unit and target.unit:
        if transformation is not None:
            raise ConfigError(f"{label}: connection {shown} has both a LinearTransformation and a unit conversion "
                              f"({source.unit} -> {target.unit}); keep one, or set suppressUnitConversion=\"true\"")
        for unit in (source.unit, target.unit):
            if unit not in units:
                raise ConfigError(f"{label}: connection {shown}: unit {unit!r} is not defined in ssd:Units")
        (e_s, f_s, o_s), (e_t, f_t, o_t) = units[source.unit], units[target.unit]
        if e_s != e_t:
            raise ConfigError(f"{label}: connection {shown}: units {source.unit!r} and {target.unit!r} measure different "
                              "quantities and cannot be converted")
        # both to the base unit: f_s v + o_s = f_t w + o_t
        factor, offset = f_s / f_t, (o_s - o_t) / f_t
    return ConnectionDescription(start, end, factor, offset)
