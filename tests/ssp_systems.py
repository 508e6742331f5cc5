"""Small SSP systems written out for the tests: an SSD from its parts, zipped with FMUs built from plants/fmu_src."""
from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path

from plants.fmu.build import build_fmu

HEADER = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription version="1.0" name="test" '
          'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
          'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
          'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">')


def connectors(types: Mapping[str, str] | None = None, **kinds: str) -> str:
    """``<ssd:Connectors>`` of ``name=kind`` pairs, each Real unless ``types`` says otherwise."""
    types = types or {}
    return "<ssd:Connectors>" + "".join(
        f'<ssd:Connector name="{n}" kind="{k}"><ssc:{types.get(n, "Real")}/></ssd:Connector>' for n, k in kinds.items()
    ) + "</ssd:Connectors>"


def component(name: str, fmu: str, inner: str = "", types: Mapping[str, str] | None = None,
              implementation: str | None = None, **kinds: str) -> str:
    """An ``ssd:Component`` of the built-in FMU ``fmu`` with connectors ``name=kind``, ``inner`` XML and
    SSP's ``implementation`` attribute if given."""
    asks = "" if implementation is None else f' implementation="{implementation}"'
    return (f'<ssd:Component name="{name}" source="resources/{fmu}.fmu"{asks}>{connectors(types, **kinds)}{inner}'
            '</ssd:Component>')


def connection(start_element: str | None, start: str, end_element: str | None, end: str, inner: str = "") -> str:
    """An ``ssd:Connection``; an element of None is the system's own connector."""
    ends = "".join(f' {k}="{v}"' for k, v in (("startElement", start_element), ("startConnector", start),
                                              ("endElement", end_element), ("endConnector", end)) if v is not None)
    return f"<ssd:Connection{ends}>{inner}</ssd:Connection>"


def ssd(components: str, connections: str, system_connectors: str = "", before_system: str = "") -> str:
    """A whole SystemStructure.ssd."""
    return (f"{HEADER}{before_system}<ssd:System name=\"test\">{system_connectors}<ssd:Elements>{components}</ssd:Elements>"
            f"<ssd:Connections>{connections}</ssd:Connections></ssd:System></ssd:SystemStructureDescription>")


def archive(path: Path, text: str, fmus: tuple[str, ...], files: Mapping[str, str] | None = None,
            fmi_version: str = "2.0") -> Path:
    """Zip ``text`` as the SSD with the built-in ``fmus`` under resources/ and ``files`` (name -> text) at ``path``."""
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", text)
        for fmu in fmus:
            z.write(build_fmu(fmu, fmi_version), f"resources/{fmu}.fmu")
        for name, content in (files or {}).items():
            z.writestr(name, content)
    return path
