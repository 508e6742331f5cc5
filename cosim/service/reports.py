"""What a node started by ``cosim run`` reports back: its progress and its result, typed, on a
pipe of its own (its stdout and stderr stay its words to the user).

One JSON object a line, ``{"kind": "progress" | "result", "value": ...}``; the result is a
:class:`~cosim.service.nodes.common.NodeResult`, the progress the recorder's numbers
(the ``progress`` of :func:`cosim.service.nodes.recorder.run`). A forked node writes to its end of
the pipe directly; a node in a new interpreter gets the descriptor as ``--report-fd N``.
"""
from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterator, Mapping
from typing import IO, Any

from cosim import jsonable
from cosim.service.nodes.common import NodeResult


class ReportWriter:
    """The node's end of the pipe (file descriptor ``fd``, owned from now on)."""

    def __init__(self, fd: int) -> None:
        self._file = os.fdopen(fd, "w", buffering=1, encoding="utf-8")

    def progress(self, values: Mapping[str, float]) -> None:
        """Report progress (the recorder's numbers: ``k``, ``t``, ``samples_per_s``, ...)."""
        self._write("progress", dict(values))

    def result(self, result: NodeResult) -> None:
        """Report how the node's part of the run ended (once, last)."""
        self._write("result", dataclasses.asdict(result))

    def _write(self, kind: str, value: Any) -> None:
        try:
            self._file.write(jsonable.dumps({"kind": kind, "value": value}) + "\n")
            self._file.flush()
        except (BrokenPipeError, ValueError):
            pass  # cosim run is gone (the node dies with it): nobody is left to tell


def read_reports(file: IO[str]) -> Iterator[tuple[str, Any]]:
    """The reports on ``file`` until the node closes its end: ``("progress", dict)`` or ``("result", NodeResult)``.

    Raises
    ------
    ValueError
        A line is no report (not written by :class:`ReportWriter`).
    """
    for line in file:
        report = json.loads(line)
        kind, value = report["kind"], report["value"]
        if kind == "result":
            yield kind, NodeResult(**value)
        elif kind == "progress":
            yield kind, value
        else:
            raise ValueError(f"unknown report kind {kind!r}")
