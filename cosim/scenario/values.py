"""The kinds of values a scenario holds, each a pydantic type that words its own problems.

A leaf checks one value and raises :func:`~cosim.scenario.problems.problem` with a message
that follows the value's location, e.g. ``must be a positive number of seconds, e.g.
Ts = 0.001; got str 'fast'``. Lists whose length is the controller model's (``x0``,
``Q``, ``u_min``) have their entries checked here and their length later (:mod:`.build`):
a value that is not a list at all passes, to be told the shape it needs.
"""
from __future__ import annotations

import ipaddress
import math
import re
import sys
from collections.abc import Callable
from typing import Annotated, Any

from pydantic import PlainValidator, WrapValidator

from cosim.scenario.problems import did_you_mean, kind, problem

MODES = ("lockstep", "realtime")
U_REF_WORDS = ("feedforward", "zero")
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic")
_ENDPOINT = re.compile(r"^(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})\Z")
_MODULE = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*\Z")


def _is_number(value: Any) -> bool:
    """An int or a float, as a float: TOML's integers have 64 bits, an override's may have more."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return isinstance(value, float) or abs(value) <= sys.float_info.max


def leaf(check: Callable[[Any], Any], python_type: Any = Any) -> Any:
    return Annotated[python_type, PlainValidator(check)]


def positive(unit: str) -> Any:
    def check(value: Any) -> float:
        if not _is_number(value) or not math.isfinite(value) or value <= 0:
            raise problem(f"must be a positive number of {unit}; got {kind(value)}")
        return float(value)

    return leaf(check, float)


def integer(at_least: int, what: str) -> Any:
    def check(value: Any) -> int:
        if not isinstance(value, int) or isinstance(value, bool) or value < at_least:
            raise problem(f"must be {what} >= {at_least}, got {kind(value)}")
        return value

    return leaf(check, int)


def word(choices: tuple[str, ...]) -> Any:
    def check(value: Any) -> str:
        if value not in choices:
            raise problem(f"= {value!r} must be one of {choices}{did_you_mean(value, choices)}")
        return value

    return leaf(check, str)


def text(what: str, *, empty: bool = False) -> Any:
    def check(value: Any) -> str:
        if not isinstance(value, str) or (not value and not empty):
            raise problem(f"must be {what}, got {kind(value)}")
        return value

    return leaf(check, str)


def _finite_number(value: Any) -> float:
    if not _is_number(value) or not math.isfinite(value):
        raise problem(f"must be a finite number, got {kind(value)}")
    return float(value)


def _bound(value: Any) -> float:
    if value in ("inf", "+inf", "-inf"):
        value = float(value)
    if not _is_number(value) or math.isnan(value):
        raise problem(f"must be a number, 'inf' or '-inf', got {kind(value)}")
    return float(value)


def _finite_data(value: Any, at: str = "") -> Any:
    """Any TOML value without inf or NaN in it: no parameter or option means anything at infinity."""
    if isinstance(value, float) and not math.isfinite(value):
        raise problem(f"must be a finite number, got {value}", at)
    if isinstance(value, dict):
        for key, item in value.items():
            _finite_data(item, f"{at} {key}")
    if isinstance(value, list):
        for i, item in enumerate(value):
            _finite_data(item, f"{at}[{i}]")
    return value


def _reference_entry(value: Any) -> float | str:
    if not (_is_number(value) or isinstance(value, str)):
        raise problem(f"must be a number or an expression of t, got {kind(value)}")
    return value


def _weight(value: Any) -> Any:
    """The entries of a weight: a diagonal or rows of numbers (its shape is the model's)."""
    if not isinstance(value, list):
        return value
    if value and all(isinstance(row, list) for row in value):
        for i, row in enumerate(value):
            for j, item in enumerate(row):
                if not _is_number(item) or not math.isfinite(item):
                    raise problem(f"must be a finite number, got {kind(item)}", f"[{i}][{j}]")
        return [[float(v) for v in row] for row in value]
    for i, item in enumerate(value):
        if not _is_number(item) or not math.isfinite(item):
            raise problem(f"must be a finite number, got {kind(item)}", f"[{i}]")
    return [float(v) for v in value]


def _u_ref(value: Any) -> Any:
    if isinstance(value, str) and value not in U_REF_WORDS:
        raise problem(
            f"= {value!r} is not one of {U_REF_WORDS}{did_you_mean(value, U_REF_WORDS)}; "
            "or give a list of expressions of t, one per input"
        )
    if isinstance(value, list):
        for i, item in enumerate(value):
            if not (_is_number(item) or isinstance(item, str)):
                raise problem(f"must be a number or an expression of t, got {kind(item)}", f"[{i}]")
    return value


def _model_reference(value: Any) -> str:
    """``module:Class`` or ``file.py:Class``; the file is found later, against the scenario's folder."""
    if not isinstance(value, str) or value.count(":") < 1:
        raise problem(f"must be 'package.module:Class' or 'path/to/file.py:Class', got {value!r}")
    target, _, cls = value.rpartition(":")
    if not cls.isidentifier():
        raise problem(f"= {value!r}: {cls!r} is not a class name")
    if not target.endswith(".py") and not _MODULE.match(target):
        raise problem(f"= {value!r}: {target!r} is neither a module name nor a .py file")
    return value


def _endpoint(value: Any) -> str:
    example = "write it like 'tcp/127.0.0.1:7447'"
    match = _ENDPOINT.match(value) if isinstance(value, str) else None
    if match is None:
        raise problem(f"= {value!r} is not an endpoint; {example}")
    if match["proto"] not in ENDPOINT_PROTOCOLS:
        raise problem(f"= {value!r}: protocol must be one of {ENDPOINT_PROTOCOLS}; {example}")
    if not 0 <= int(match["port"]) <= 65535:
        raise problem(f"= {value!r}: port must be 0-65535; {example}")
    host = match["host"].strip("[]")
    if host[0].isdigit() or ":" in host:
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise problem(f"= {value!r}: {host!r} is not an IP address; {example}") from None
    return value


def _boolean(value: Any) -> bool:
    if not isinstance(value, bool):
        raise problem(f"must be true or false, got {kind(value)}")
    return value


def _tolerance(value: Any) -> float:
    if not _is_number(value):
        raise problem(f"must be a positive number, got {value!r}")
    if not math.isfinite(value):
        raise problem(f"must be a finite number, got {value}")
    if value <= 0:
        raise problem(f"must be a positive number, got {value!r}")
    return float(value)


def _margin(value: Any) -> float:
    if not _is_number(value) or not math.isfinite(value) or value < 0:
        raise problem(f"must be a number >= 0 [C-units], got {kind(value)}")
    return float(value)


def _variable_names(value: Any) -> dict[str, str]:
    if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
        raise problem("must map controller names to FMU variable names (strings)")
    return value


def listed(entry: Any, message: str) -> Any:
    """A list of ``entry``; anything else is refused with ``message``."""

    def check(value: Any, handler: Callable[[Any], Any]) -> Any:
        if not isinstance(value, list):
            raise problem(f"{message}, got {kind(value)}")
        return handler(value)

    return Annotated[list[entry], WrapValidator(check)]


def sized(entry: Any) -> Any:
    """A list whose length is the model's: entries checked here, anything not a list later, with its shape."""

    def check(value: Any, handler: Callable[[Any], Any]) -> Any:
        return handler(value) if isinstance(value, list) else value

    return Annotated[list[entry], WrapValidator(check)]


def table_of(entry: Any) -> Any:
    def check(value: Any, handler: Callable[[Any], Any]) -> Any:
        if not isinstance(value, dict):
            raise problem(f"must be a table, got {kind(value)}")
        return handler(value)

    return Annotated[dict[str, entry], WrapValidator(check)]


FiniteData = leaf(_finite_data)
FiniteNumber = leaf(_finite_number, float)
Params = table_of(FiniteData)
ModelReference = leaf(_model_reference, str)
FilePath = text("a file path")
PathText = text("a non-empty path string")
NonEmpty = text("a non-empty string")
Constraint = text("an expression of the state (C(x) <= 0 is allowed)")
Tolerance = leaf(_tolerance, float)
VariableNames = leaf(_variable_names, dict)
Margin = leaf(_margin, float)
Weight = leaf(_weight)
Vector = sized(FiniteNumber)
Reference = sized(leaf(_reference_entry))
InputReference = leaf(_u_ref)
Bounds = sized(leaf(_bound, float))
Boolean = leaf(_boolean, bool)
Endpoints = listed(leaf(_endpoint, str), "must be a list of endpoints like ['tcp/127.0.0.1:7447']")
