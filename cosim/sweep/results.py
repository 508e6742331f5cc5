"""The sweep's table: one row per run, written in parts as runs finish, read back whole.

Columns, in order: ``run_id``, ``index``, one column per varied key (named by the dotted key,
e.g. ``run.x0``; numbers and lists of numbers as such, anything else as its TOML text),
``status`` (``ok`` | ``failed`` | ``invalid`` | ``lost``), ``message``, ``attempts``,
``wall_s``, ``node_id``, ``node_ip``, ``pid``, ``built`` (the worker built the controller for
this run), ``log`` (the MCAP file relative to the sweep folder, or ``""``), then every
:class:`controller.metrics.RunMetrics` field: ``samples``, ``tracking_error``,
``constraint_margin``, ``violations``, ``solve_time_mean`` .. ``solve_time_sd`` [s],
``fallbacks``, ``not_converged``, ``deadline_misses``, ``statuses`` and ``constraints``
(JSON text: samples per solver status; each constraint's name, margin and violations),
``predicted_margin``, ``predicted_violations``, ``final_error``, ``at_reference`` and
``stalled`` (kept out but stopped approaching the reference: see :mod:`controller.metrics`):
the columns follow the class's fields.

Rows go to ``parts/part-NNNNN.parquet`` as they arrive (the first at once, then a part after
:data:`FLUSH_ROWS` rows or for a row :data:`FLUSH_S` after the last part, and a timer writes the
rows waiting every :data:`FLUSH_S`), so an interrupted sweep keeps every row and a killed one
every row but those of its last :data:`FLUSH_S`; ``results.parquet`` is all parts, the last row of each run id kept, in run
order. pyarrow is imported here only.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from controller.metrics import RunMetrics, SolveTimeStats
from cosim import jsonable
from cosim.scenario.overrides import toml_value

RESULTS = "results.parquet"
PARTS = "parts"
#: A part is written after this many rows, and by a timer every this many seconds if rows wait.
FLUSH_ROWS, FLUSH_S = 64, 2.0

_RUN_COLUMNS = [
    ("status", pa.string()), ("message", pa.string()), ("attempts", pa.int64()), ("wall_s", pa.float64()),
    ("node_id", pa.string()), ("node_ip", pa.string()), ("pid", pa.int64()), ("built", pa.bool_()),
    ("log", pa.string()),
]
_SOLVE_TIME = tuple(f.name for f in dataclasses.fields(SolveTimeStats))


def _metric_columns() -> list[tuple[str, pa.DataType]]:
    """One column per :class:`RunMetrics` field, found from the class: the solve-time statistics
    flattened (``solve_time_p99``), counts as integers, flags as booleans, tables (statuses,
    constraints) as JSON."""
    columns = []
    for f in dataclasses.fields(RunMetrics):
        kind = str(f.type)
        if kind == "SolveTimeStats":
            columns += [(f"solve_time_{name}", pa.float64()) for name in _SOLVE_TIME]
        elif kind == "int":
            columns.append((f.name, pa.int64()))
        elif kind == "float":
            columns.append((f.name, pa.float64()))
        elif kind == "bool":
            columns.append((f.name, pa.bool_()))
        else:
            columns.append((f.name, pa.string()))
    return columns


_METRIC_COLUMNS = _metric_columns()
#: Metric columns, as the end summary and ``--where`` know them.
METRICS = tuple(name for name, _ in _METRIC_COLUMNS)


def value_type(values: Sequence[Any]) -> pa.DataType:
    """The column type of a varied key's values: numbers or lists of numbers as such, else text."""
    try:
        kind = pa.array(list(values)).type
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
        return pa.string()
    numeric = pa.types.is_integer(kind) or pa.types.is_floating(kind)
    if pa.types.is_list(kind):
        numeric = pa.types.is_integer(kind.value_type) or pa.types.is_floating(kind.value_type)
    if not numeric:
        return pa.string()
    if pa.types.is_list(kind):
        return pa.list_(pa.float64())
    return pa.int64() if pa.types.is_integer(kind) else pa.float64()


def schema(value_types: Mapping[str, pa.DataType]) -> pa.Schema:
    """The table's schema for the varied keys ``value_types`` (key -> :func:`value_type`)."""
    return pa.schema([("run_id", pa.string()), ("index", pa.int64()), *value_types.items(), *_RUN_COLUMNS,
                      *_METRIC_COLUMNS])


def metric_fields(metrics: RunMetrics) -> dict[str, Any]:
    """``metrics`` as the table's metric columns."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(RunMetrics):
        value = getattr(metrics, f.name)
        if isinstance(value, SolveTimeStats):
            out |= {f"solve_time_{name}": getattr(value, name) for name in _SOLVE_TIME}
        elif isinstance(value, (dict, tuple, list)):
            out[f.name] = jsonable.dumps(dataclasses.asdict(metrics)[f.name])
        else:
            out[f.name] = value
    return out


def cell(value: Any, kind: pa.DataType) -> Any:
    """A varied value as its column stores it."""
    if pa.types.is_string(kind):
        return value if isinstance(value, str) else toml_value(value)
    if pa.types.is_list(kind):
        return [float(v) for v in value]
    return value


class ResultWriter:
    """Appends rows to the sweep folder's parts; :meth:`finish` writes ``results.parquet``.

    Parameters
    ----------
    folder : Path
        The sweep folder.
    value_types : mapping of str to pyarrow.DataType
        The varied keys' column types.
    """

    def __init__(self, folder: Path, value_types: Mapping[str, pa.DataType]) -> None:
        self.folder = Path(folder)
        self.schema = schema(value_types)
        self._rows: list[dict[str, Any]] = []
        self._last = -math.inf  # when the last part was written (time.monotonic)
        self._lock = threading.Lock()
        (self.folder / PARTS).mkdir(parents=True, exist_ok=True)
        self._next = 1 + max((int(p.stem.split("-")[1]) for p in (self.folder / PARTS).glob("part-*.parquet")),
                             default=0)
        # The driver waits on Ray between rows: without a timer the last rows before a quiet
        # spell (or a kill) would wait for the next row to be written.
        self._stop = threading.Event()
        self._timer = threading.Thread(target=self._flush_every, name="sweep-results-flush", daemon=True)
        self._timer.start()

    def _flush_every(self) -> None:
        while not self._stop.wait(FLUSH_S):
            self.flush()

    def add(self, row: Mapping[str, Any]) -> None:
        """Queue one row (every column of :attr:`schema`); written at once when due, else by the timer."""
        with self._lock:
            self._rows.append(dict(row))
            due = len(self._rows) >= FLUSH_ROWS or time.monotonic() - self._last >= FLUSH_S
        if due:
            self.flush()

    def flush(self) -> None:
        """Write the queued rows as the next part (atomically: a part is whole or absent)."""
        with self._lock:
            if not self._rows:
                return
            table = pa.Table.from_pylist(self._rows, schema=self.schema)
            path = self.folder / PARTS / f"part-{self._next:05d}.parquet"
            staging = path.with_suffix(".tmp")
            pq.write_table(table, staging)
            staging.replace(path)
            self._next += 1
            self._rows, self._last = [], time.monotonic()

    def finish(self) -> Path:
        """Stop the timer, flush, then write ``results.parquet`` from every part; return its path."""
        self._stop.set()
        self._timer.join()
        self.flush()
        table = read_parts(self.folder)
        path = self.folder / RESULTS
        staging = path.with_suffix(".tmp")
        pq.write_table(table if table is not None else self.schema.empty_table(), staging)
        staging.replace(path)
        return path


def read_parts(folder: Path) -> pa.Table | None:
    """Every part of ``folder`` as one table, the last row per run id, in run order; None: no part."""
    parts = sorted((Path(folder) / PARTS).glob("part-*.parquet"))
    if not parts:
        return None
    table = pa.concat_tables([pq.read_table(p) for p in parts])
    last: dict[str, int] = {}
    for i, run_id in enumerate(table.column("run_id").to_pylist()):
        last[run_id] = i
    keep = sorted(last.values(), key=lambda i: table.column("index")[i].as_py())
    return table.take(pa.array(keep, type=pa.int64()))


def read_results(folder: str | Path) -> list[dict[str, Any]]:
    """The rows of a sweep folder as dicts (from its parts, so also of an interrupted sweep)."""
    table = read_parts(Path(folder))
    if table is None:
        path = Path(folder) / RESULTS
        table = pq.read_table(path) if path.exists() else None
    return [] if table is None else table.to_pylist()


def read_table(folder: str | Path) -> pa.Table:
    """A sweep folder's table (``results.parquet``, else its parts)."""
    path = Path(folder) / RESULTS
    if path.exists():
        return pq.read_table(path)
    table = read_parts(Path(folder))
    if table is None:
        raise FileNotFoundError(f"{folder} holds no sweep results")
    return table
