"""A scenario as resolved, in a file: what a node started in another process or on another host loads.

The file is JSON: :meth:`Scenario.resolved` (every value as used, the keep-out rule's choice
in each constraint's ``chosen`` table) with the scenario's name, its folder and the TOML as
given. Loading it gives the same scenario (the same resolved values, name and text as given),
without running the keep-out rule again::

    {"resolved_scenario": 1, "name": "paper", "base_dir": "/abs/dir", "toml": "...", "resolved": {...}}

:func:`cosim.scenario.load_scenario` reads such a file (a path ending in ``.json``).
"""
from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cosim import jsonable
from cosim.errors import ConfigError
from cosim.scenario.scenario import Scenario

#: The format's version, under this key.
FORMAT_KEY, FORMAT_VERSION = "resolved_scenario", 1
#: The suffix :func:`cosim.scenario.load_scenario` reads as a resolved scenario.
SUFFIX = ".json"


def write_resolved(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` as resolved to ``path`` (a ``.json`` file); returns the path."""
    path = Path(path)
    if path.suffix != SUFFIX:
        raise ConfigError(f"a resolved scenario is a {SUFFIX} file, not {str(path)!r}")
    document = {FORMAT_KEY: FORMAT_VERSION, "name": scenario.name, "base_dir": str(Path(scenario.base_dir).resolve()),
                "toml": scenario.source_text, "resolved": scenario.resolved()}
    path.write_text(jsonable.dumps(document, sort_keys=True), encoding="utf-8")
    return path


def read_resolved(text: str, source: str, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """The scenario a :func:`write_resolved` file holds (``text``, read from ``source``), with ``overrides``."""
    from cosim.scenario.load import scenario_from_document  # load reads these files through this module
    from cosim.scenario.overrides import override_items

    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"resolved scenario {source!r} is not JSON: {exc}") from None
    if not isinstance(document, dict) or document.get(FORMAT_KEY) != FORMAT_VERSION:
        raise ConfigError(f"{source!r} is no resolved scenario (written by cosim.scenario.write_resolved); "
                          "give a TOML scenario file or a shipped name")
    try:
        name, base_dir, toml, resolved = (document[k] for k in ("name", "base_dir", "toml", "resolved"))
    except KeyError as exc:
        raise ConfigError(f"resolved scenario {source!r} has no {exc.args[0]!r}; write it again") from None
    return scenario_from_document(resolved, base_dir=Path(base_dir), name=name, source=source, source_text=toml,
                                  overrides=override_items(overrides))
