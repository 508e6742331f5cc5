"""Dotted overrides: change a scenario's TOML document by key, from code or a command line.

A key names a place in the document the way the file is read: ``"run.duration"``,
``"controller.P"``, ``"controller.penalty.0.a"`` (list entries by index, one past the end
appends), ``"plant.params.alpha"``; missing tables are created. The values are applied to
the parsed document before it is validated, so a wrong key or value is reported as it
would be in the file (``unknown key 'duraton' in [run]; did you mean 'duration'?``).

Two things differ from writing the value into the file:

- files named in an override are found against the working directory (it comes from a
  command line or a notebook), not the scenario's folder; they are made absolute here;
- ``plant`` may be the shorthand ``"fmu:PATH"`` or ``"python:module:Class"``, as
  ``--plant``: it keeps the scenario's plant tolerances, and an FMU replacing an FMU keeps
  its mapping (and a Python model replacing a Python model its params). It is recorded as
  the table it became, so that replaying the overrides needs no scenario to merge with.

On a command line, ``--set KEY=VALUE`` takes a TOML value (:func:`parse_override`);
:func:`format_override` writes one back, for child processes.
"""
from __future__ import annotations

import copy
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from cosim.errors import ConfigError
from cosim.scenario.paths import absolute_within
from cosim.scenario.problems import kind
from cosim.scenario.schema import UNCERTAINTY_KEYS, default_plant
from plants.spec import KINDS

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+\Z")
_EXAMPLE = "e.g. --set run.duration=1.0"


def override_items(overrides: Mapping[str, Any] | None) -> tuple[tuple[str, Any], ...]:
    """``overrides`` as checked ``(key, value)`` pairs, values as plain TOML data (lists, dicts, str)."""
    if overrides is None:
        return ()
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"overrides must be a mapping of dotted keys to values, got {kind(overrides)}")
    items = []
    for key, value in overrides.items():
        if not isinstance(key, str):
            raise ConfigError(f"an override key must be a dotted string like 'run.duration', got {kind(key)}")
        _segments(key)
        items.append((key, _plain(value)))
    return tuple(items)


def apply_overrides(
    document: Mapping[str, Any], overrides: Sequence[tuple[str, Any]], cwd: Path
) -> tuple[dict[str, Any], tuple[tuple[str, Any], ...]]:
    """A copy of ``document`` with ``overrides`` applied in order, and the overrides as applied.

    An override makes every earlier one at its key or below it moot; those are dropped
    from the result, so that its keys are unique and ``dict(result)`` replays it.
    """
    doc = copy.deepcopy(dict(document))
    applied: list[tuple[str, Any]] = []
    for key, value in overrides:
        segments = _segments(key)
        if segments == ["plant"] and isinstance(value, str):
            value = _plant_from_shorthand(value, doc)
        value = absolute_within(tuple(segments), value, cwd)
        _place(doc, segments, copy.deepcopy(value), key)
        applied = [(k, v) for k, v in applied if k != key and not k.startswith(key + ".")] + [(key, value)]
    return doc, tuple(applied)


def _segments(key: str) -> list[str]:
    segments = key.split(".")
    if not key or any(not s for s in segments):
        raise ConfigError(f"override key {key!r} has an empty part; write dotted keys like 'run.duration' or 'controller.P'")
    return segments


def _place(doc: dict[str, Any], segments: list[str], value: Any, key: str) -> None:
    node: Any = doc
    for depth, segment in enumerate(segments):
        last = depth == len(segments) - 1
        here = ".".join(segments[:depth])
        if isinstance(node, dict):
            if last:
                node[segment] = value
                return
            node = node.setdefault(segment, {})
        elif isinstance(node, list):
            if not segment.isdigit():
                raise ConfigError(f"override {key!r}: {here} is a list; index it by number, e.g. {here}.0")
            index = int(segment)
            if index > len(node):
                raise ConfigError(f"override {key!r}: {here} has {len(node)} entries; index {index} is past its end")
            if index == len(node):
                node.append(value if last else {})
            elif last:
                node[index] = value
            if last:
                return
            node = node[index]
        else:
            raise ConfigError(f"override {key!r}: {here} is {kind(node)}, not a table or a list")


def _plant_from_shorthand(text: str, doc: Mapping[str, Any]) -> dict[str, Any]:
    plant_kind, sep, rest = text.partition(":")
    if not sep or plant_kind not in KINDS or not rest:
        raise ConfigError(
            f"override plant = {text!r} must be like 'fmu:path/to/model.fmu' or 'python:package.module:Class' "
            "(or 'fmu:builtin:lotka_volterra')"
        )
    base = doc.get("plant")
    if not isinstance(base, dict):
        controller = doc.get("controller") if isinstance(doc.get("controller"), dict) else {}
        base = default_plant(controller.get("model"), controller.get("params"))
    if base.get("kind") == plant_kind:
        table = copy.deepcopy(base)
    else:
        # Another kind of plant, the same run: tolerances, noise, disturbances and measurement stay.
        table = {"kind": plant_kind, **{k: base[k] for k in ("rtol", "atol", *UNCERTAINTY_KEYS) if k in base}}
    table["model" if plant_kind == "python" else "path"] = rest
    return table


def _plain(value: Any) -> Any:
    """Values from code as TOML data: tuples and arrays as lists, paths as strings."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, PurePath):
        return str(value)
    return value


# --- the command line's --set KEY=VALUE ------------------------------------------------------


def parse_override(text: str) -> tuple[str, Any]:
    """``"KEY=VALUE"`` as ``(key, value)``; VALUE is a TOML value, or else the text itself.

    ``run.duration=1.0`` -> ``("run.duration", 1.0)``; ``run.x0=[30, 45]``;
    ``plant.params={ alpha = 0.2 }``; ``run.mode=realtime`` (not TOML: the string).

    Raises
    ------
    ConfigError
        No ``=``, or an empty key or key part.
    """
    if not isinstance(text, str):
        raise ConfigError(f"an override is text KEY=VALUE, got {kind(text)}")
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep:
        raise ConfigError(f"override {text!r} has no '='; write KEY=VALUE, {_EXAMPLE}")
    if not key:
        raise ConfigError(f"override {text!r} has an empty key; write KEY=VALUE, {_EXAMPLE}")
    _segments(key)
    return key, _toml_or_text(raw.strip())


def _toml_or_text(text: str) -> Any:
    try:
        parsed = tomllib.loads(f"value = {text}")
    except (tomllib.TOMLDecodeError, RecursionError):
        return text
    return parsed["value"] if list(parsed) == ["value"] else text  # "1\nother = 2" is not one value


def format_override(key: str, value: Any) -> str:
    """``"KEY=VALUE"`` with VALUE written as a TOML inline value: the inverse of :func:`parse_override`."""
    _segments(key)
    return f"{key}={toml_value(_plain(value))}"


def toml_value(value: Any) -> str:
    """``value`` (numbers, booleans, strings, lists, tables) as a TOML inline value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        if not value:
            return "{}"
        keys = (k if _BARE_KEY.match(k) else _toml_string(k) for k in map(str, value))
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in zip(keys, value.values())) + " }"
    raise ConfigError(f"override value {kind(value)} has no TOML form; use numbers, booleans, strings, lists and tables")


_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_string(text: str) -> str:
    out = []
    for ch in text:
        code = ord(ch)
        if 0xD800 <= code <= 0xDFFF:
            raise ConfigError(f"override text {text!r} holds a lone surrogate, which TOML cannot write")
        out.append(_ESCAPES.get(ch) or (f"\\u{code:04x}" if code < 0x20 or code == 0x7F else ch))
    return '"' + "".join(out) + '"'
