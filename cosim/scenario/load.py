"""Reading a scenario: find the file, parse the TOML, apply the overrides, validate, build.

One path for every entry point::

    text --tomllib--> document --overrides--> document --schema--> structure --build--> Scenario

:func:`load_scenario` takes a shipped name or a file (TOML, or a resolved scenario:
:mod:`.resolved`), :func:`parse_scenario` TOML text,
:func:`scenario_from_mapping` an already parsed document (e.g. :meth:`Scenario.resolved`
read back from a log). Structural problems are reported all at once (:mod:`.schema`); the
checks that need the model run only on a valid structure (:mod:`.build`).
"""
from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from cosim.errors import ConfigError
from cosim.scenario import resolved
from cosim.scenario.build import build_scenario
from cosim.scenario.overrides import apply_overrides, override_items
from cosim.scenario.scenario import Scenario
from cosim.scenario.schema import validate_document

#: The scenario ``load_scenario(None)`` and ``cosim run`` load: the paper's example with its disk held (Fig. 2).
DEFAULT_SCENARIO = "paper_keepout"


def shipped_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped with the package (``cosim/scenario/shipped/*.toml``)."""
    folder = resources.files("cosim.scenario") / "shipped"
    return tuple(sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_source(source: str | Path) -> Path | None:
    """The TOML file ``source`` names: an existing file, else a shipped scenario's; None if neither."""
    file = Path(source)
    if file.is_file():
        return file
    if isinstance(source, str) and source in shipped_scenarios():
        return Path(str(resources.files("cosim.scenario") / "shipped" / f"{source}.toml"))
    return None


def load_scenario(source: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    source : str, Path or None
        A TOML file; or the name of a shipped scenario (``"paper_literal"``); ``None`` is
        the paper's example (``"paper"``); or a scenario as resolved, a ``.json`` file of
        :func:`cosim.scenario.resolved.write_resolved` (the keep-out rule is not run again).
    overrides : mapping of str to value, optional
        Dotted keys into the document, applied before validation, e.g.
        ``{"run.duration": 1.0, "controller.penalty.0.a": 1e4, "plant": "fmu:lv.fmu"}``
        (see :mod:`cosim.scenario.overrides`).

    Raises
    ------
    ConfigError
        The file is missing or unreadable, not TOML, or any value is invalid; the message
        names the key and what to do (one line per structural problem).
    """
    if source is None:
        source = DEFAULT_SCENARIO
    if not isinstance(source, (str, Path)):
        raise ConfigError(f"a scenario is a TOML file path or a shipped name, got {source!r}")
    file = load_source(source)
    if file is None:
        names = ", ".join(shipped_scenarios())
        raise ConfigError(f"scenario file {str(source)!r} does not exist; give a TOML file or one of: {names}")
    shipped = not Path(source).is_file()
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read scenario {str(file)!r}: {exc}") from exc
    if not shipped and file.suffix == resolved.SUFFIX:
        return resolved.read_resolved(text, str(file.resolve()), overrides)
    return _parse(text, file.resolve().parent, file.stem, str(source) if shipped else str(file.resolve()), overrides)


def parse_scenario(
    text: str, *, base_dir: Path, name: str, overrides: Mapping[str, Any] | None = None
) -> Scenario:
    """Validate a scenario given as TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    base_dir : Path
        Folder that relative paths in it resolve against.
    name : str
        The scenario's name (a file's stem); also its ``source``.
    overrides : mapping, optional
        As for :func:`load_scenario`.

    Raises
    ------
    ConfigError
        Every structural problem, one per line; or the first problem found with the model.
    """
    return _parse(text, Path(base_dir), name, name, overrides)


def _parse(text: Any, base_dir: Path, name: str, source: str, overrides: Mapping[str, Any] | None) -> Scenario:
    if not isinstance(text, str):
        raise ConfigError(f"scenario {name!r}: expected TOML text, got {type(text).__name__}")
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario {name!r} is not valid TOML: {exc}") from exc
    except (RecursionError, ValueError) as exc:
        raise ConfigError(f"scenario {name!r} is not valid TOML ({type(exc).__name__})") from exc
    return scenario_from_document(
        document, base_dir=base_dir, name=name, source=source, source_text=text, overrides=override_items(overrides)
    )


def scenario_from_mapping(
    document: Mapping[str, Any],
    *,
    base_dir: Path,
    name: str,
    source_text: str = "",
    overrides: Mapping[str, Any] | None = None,
) -> Scenario:
    """Validate a scenario already parsed into nested mappings (e.g. :meth:`Scenario.resolved`).

    Keys added by :meth:`Scenario.resolved` for readers (``name``, ``state_names``,
    ``input_names``, ``Tp``) are accepted and ignored.
    """
    return scenario_from_document(
        document, base_dir=Path(base_dir), name=name, source=name, source_text=source_text,
        overrides=override_items(overrides),
    )  # fmt: skip


def scenario_from_document(
    document: Any,
    *,
    base_dir: Path,
    name: str,
    source: str,
    source_text: str,
    overrides: Sequence[tuple[str, Any]],
) -> Scenario:
    """The pipeline behind every entry point (and :meth:`Scenario.with_overrides`).

    ``overrides`` are ``(dotted key, value)`` pairs, applied in order; relative files in
    them resolve against the current working directory.
    """
    if not isinstance(document, Mapping):
        raise ConfigError(f"the scenario must be a table, got {type(document).__name__}")
    changed, applied = apply_overrides(document, overrides, Path.cwd())
    structure = validate_document(changed)
    return build_scenario(
        structure, base_dir=base_dir, name=name, source=source, source_text=source_text,
        overrides=applied, document=copy.deepcopy(dict(document)),
    )  # fmt: skip
