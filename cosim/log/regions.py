"""The forbidden regions of a run's constraints, recognised for drawing (replay, plots).

Only disk-shaped constraints ``C(x) = r - ||x - c||`` in the first two states are
recognised; other shapes are not drawn.
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np

from cosim.log.reader import RunLog

_NUMBER = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
_SQUARE = rf"\(\s*(\w+)\s*-\s*{_NUMBER}\s*\)\s*(?:\^|\*\*)\s*2"
#: ``r - sqrt((xi - a)^2 + (xj - b)^2)``, the scenario text of a disk constraint.
_DISK = re.compile(rf"^\s*{_NUMBER}\s*-\s*sqrt\(\s*{_SQUARE}\s*\+\s*{_SQUARE}\s*\)\s*$")


def _disk_from_text(text: str, state_names: tuple[str, ...]) -> tuple[np.ndarray, float] | None:
    match = _DISK.match(text)
    if match is None:
        return None
    radius, first, a, second, b = match.groups()
    index = {name: i for i, name in enumerate(state_names)} | {f"x{i + 1}": i for i in range(len(state_names))}
    if index.get(first) != 0 or index.get(second) != 1 or float(radius) <= 0:
        return None  # a disk in other coordinates than the phase plane's (x1, x2)
    return np.array([float(a), float(b)]), float(radius)


def disks(run: RunLog) -> list[tuple[np.ndarray, float]]:
    """Disk-shaped forbidden regions ``C(x) = r - ||x - c|| > 0`` of the resolved scenario.

    Recognises constraint texts ``"r - sqrt((x1 - a)^2 + (x2 - b)^2)"`` (state names or
    ``x1, x2``; a penalty's ``constraint`` or a keep-out constraint's ``expr``) and objects with a ``center`` and a positive ``radius``, anywhere in the
    resolved scenario. Returns ``[(center (2,) or (nx,), radius)]``, possibly empty: other
    constraint shapes are not drawn.
    """
    found: list[tuple[np.ndarray, float]] = []
    queue: list[Any] = [run.scenario_resolved]
    while queue:
        node = queue.pop(0)
        if isinstance(node, dict):
            center, radius = node.get("center"), node.get("radius")
            if (
                isinstance(center, list) and all(isinstance(c, int | float) for c in center) and center
                and isinstance(radius, int | float) and radius > 0
            ):
                found.append((np.asarray(center, dtype=float), float(radius)))
            for key in ("constraint", "expr"):  # [[controller.penalty]] and [[controller.constraint]]
                text = node.get(key)
                disk = _disk_from_text(text, run.state_names) if isinstance(text, str) else None
                if disk is not None:
                    found.append(disk)
            queue.extend(node.values())
        elif isinstance(node, list):
            queue.extend(node)
    return found
