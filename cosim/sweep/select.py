"""Choosing rows of a sweep: ``--where KEY=VALUE`` and the logs of a sweep folder.

A condition compares a column of the table (a varied key such as ``run.x0``, or ``status``,
``tracking_error``, ... see :mod:`.results`) with a TOML value: ``run.x0=[30, 45]``,
``status!=ok``, ``tracking_error>0.5``, ``controller.P<=[100, 350]`` (lists compare as
Python lists). Conditions given together must all hold. ``cosim replay``, ``cosim plot``
and ``cosim inspect`` take a sweep folder in place of a log and use these.
"""
from __future__ import annotations

import operator
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from cosim.errors import ConfigError
from cosim.scenario.overrides import parse_override

#: The file that makes a folder a sweep folder.
MARKER = "sweep.json"
_CONDITION = re.compile(r"^\s*([A-Za-z0-9_.\-]+)\s*(<=|>=|!=|=|<|>)(.*)$")
_OPERATORS: dict[str, Callable[[Any, Any], bool]] = {
    "=": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
}


def is_sweep_folder(path: str | Path) -> bool:
    """True if ``path`` is a folder ``cosim sweep`` wrote."""
    return Path(path).is_dir() and (Path(path) / MARKER).is_file()


def parse_where(text: str) -> tuple[str, str, Any]:
    """``"KEY<op>VALUE"`` as ``(key, op, value)``; VALUE is a TOML value, else the text itself.

    Raises
    ------
    ConfigError
        No operator, or no key.
    """
    match = _CONDITION.match(text)
    if match is None:
        raise ConfigError(f"--where {text!r} is not KEY=VALUE (or !=, <, <=, >, >=); e.g. --where status=failed "
                          "or --where 'run.x0=[30, 45]'")
    key, op, raw = match.groups()
    return key, op, parse_override(f"value={raw.strip()}")[1]


def select(rows: Sequence[Mapping[str, Any]], where: Sequence[str]) -> list[Mapping[str, Any]]:
    """The rows for which every condition in ``where`` holds."""
    conditions = [parse_where(text) for text in where]
    columns = set(rows[0]) if rows else set()
    for key, _, _ in conditions:
        if rows and key not in columns:
            raise ConfigError(f"--where: the sweep's table has no column {key!r}; its columns: {', '.join(rows[0])}")
    chosen = []
    for row in rows:
        try:
            if all(_OPERATORS[op](row[key], value) for key, op, value in conditions):
                chosen.append(row)
        except TypeError:  # None (no value), or a list against a number: the condition does not hold
            continue
    return chosen


def sweep_logs(folder: str | Path, where: Sequence[str] = ()) -> list[Path]:
    """The logs of the chosen rows of the sweep in ``folder``, in run order.

    Raises
    ------
    ConfigError
        No chosen row kept a log.
    """
    from cosim.sweep.results import read_results

    rows = select(read_results(folder), where)
    logs = [Path(folder) / row["log"] for row in rows if row["log"]]
    if not logs:
        kept = "no row matches --where" if not rows else "none of the chosen runs kept a log ([execution] logs)"
        raise ConfigError(f"sweep folder {folder}: {kept}")
    return logs


def expand_logs(paths: Sequence[str], where: Sequence[str] = ()) -> list[str]:
    """Each sweep folder in ``paths`` replaced by its chosen logs; other paths as given."""
    out: list[str] = []
    for path in paths:
        out += [str(p) for p in sweep_logs(path, where)] if is_sweep_folder(path) else [path]
    return out
