"""The one JSON encoding of the service's data: strict JSON, whatever the numbers.

NaN becomes ``null`` and the infinities become the strings ``"inf"`` / ``"-inf"`` (the
scenario's own spelling of an unbounded input), so every file, summary and table the
service writes is strict JSON (``allow_nan=False``) that any reader accepts. Paths become
strings, tuples lists, numpy scalars and arrays plain numbers and lists, dataclasses dicts.
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

import numpy as np


def to_jsonable(value: Any) -> Any:
    """``value`` as plain data that :func:`json.dumps` accepts with ``allow_nan=False``."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return number(float(value))
    if isinstance(value, PurePath):
        return str(value)
    return value


def number(value: float) -> float | str | None:
    """A float as JSON: itself if finite, ``"inf"`` / ``"-inf"``, or ``None`` for NaN."""
    if math.isfinite(value):
        return value
    return None if math.isnan(value) else ("inf" if value > 0 else "-inf")


def dumps(value: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``value`` (see the module docstring); ``kwargs`` go to :func:`json.dumps`."""
    return json.dumps(to_jsonable(value), allow_nan=False, **kwargs)
