"""A scenario document written back as TOML: what ``cosim inspect`` shows of the scenario a run ran.

:func:`to_toml` writes nested tables as ``[section]`` and ``[[array.of.tables]]`` headers and
small flat tables inline (``params = { alpha = 0.25 }``), so the resolved scenario of a log
reads like a scenario file - and is one: the text loads back as the same scenario.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cosim.scenario.overrides import toml_value

#: A flat table with at most this many entries is written inline.
INLINE_ENTRIES = 6


def to_toml(document: Mapping[str, Any]) -> str:
    """``document`` (nested mappings and lists of plain values) as TOML text."""
    lines: list[str] = []
    _section(lines, (), document)
    return "\n".join(lines).strip() + "\n"


def _is_tables(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)


def _inline(value: Any, top: bool = False) -> bool:
    """Written as a value on one line: not a table, or a small table of plain values below the top level."""
    if _is_tables(value) or (top and isinstance(value, Mapping)):
        return False
    if not isinstance(value, Mapping):
        return True
    return len(value) <= INLINE_ENTRIES and not any(isinstance(v, Mapping) or _is_tables(v) for v in value.values())


def _section(lines: list[str], path: tuple[str, ...], table: Mapping[str, Any], header: str = "[{}]") -> None:
    if path:
        lines += ["", header.format(".".join(path))]
    top = not path
    lines += [f"{key} = {toml_value(_plain(value))}" for key, value in table.items() if _inline(value, top)]
    for key, value in table.items():
        if isinstance(value, Mapping) and not _inline(value, top):
            _section(lines, (*path, key), value)
        elif _is_tables(value):
            for item in value:
                _section(lines, (*path, key), item, "[[{}]]")


def _plain(value: Any) -> Any:
    return dict(value) if isinstance(value, Mapping) else value
