"""Reading a run's MCAP log back: :func:`read_log` into a :class:`RunLog` of time-major arrays.

Cosim channels are decoded by the mcap protobuf decoder factory (the schema each channel
carries), foreign channels are skipped. A file whose writer was killed is refused with
:class:`~cosim.errors.TruncatedLogError`, which names ``cosim recover``.
"""
from __future__ import annotations

import dataclasses
import io
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap_protobuf.decoder import DecoderFactory

from controller.metrics import RunMetrics
from cosim import messages
from cosim.errors import LogError, TruncatedLogError
from cosim.log.writer import MAGIC, RUN_RECORD, SCENARIO_RECORD


@dataclass(frozen=True)
class RunEnd:
    """The run's :class:`cosim.messages.EndOfRun`, if it was logged."""

    samples: int
    ok: bool
    reason: str
    node: str
    code: str


#: The arrays of a :class:`RunLog` that the controller's messages fill: one row per controlled sample.
CONTROL_SIDE = ("x_ref", "constraint", "u", "solve_time", "iterations", "status", "candidate", "residual", "fallback",
                "cost", "predicted_margin", "horizon_t", "x_hat", "lam", "u_hat", "x_est", "p_diag", "innovation",
                "estimate_time")


@dataclass(frozen=True, eq=False)
class RunLog:
    """Everything a log holds, as time-major arrays in the shapes of :func:`cosim.simulate`'s result.

    The samples are the union of the ``k`` seen in ``PlantState`` and ``Control``, sorted;
    a field whose message is missing for a sample is NaN (or ``""`` / ``False``). A whole run
    of K controlled samples has ``K + 1`` states (the final ``x_K`` is logged, not controlled)
    and K controls, as ``cosim.simulate`` has: the state-side arrays (``k``, ``t_ns``, ``t``,
    ``x``, ``y``, ``deadline_miss``, ``wall_time_ns``) have ``K + 1`` rows, the control-side ones
    (everything the controller sent) ``K`` rows, so ``log.u == res.u`` and ``log.x == res.x``.
    Precisely: the control-side arrays leave out the last sample when it has a state and no
    control. :meth:`by_row` gives every array one row per sample, the layout the views index.

    Attributes
    ----------
    k : ndarray of int64, shape (K+1,)
    t_ns : ndarray of int64, shape (K+1,)
        ``k * Ts`` [ns].
    t : ndarray, shape (K+1,)
        ``t_ns`` in s.
    x : ndarray, shape (K+1, nx)
        Measured state.
    x_ref : ndarray, shape (K, nx)
        Reference at the controlled samples.
    constraint : ndarray, shape (K, nc)
        ``C_i(x_k)``; ``<= 0`` is admissible.
    u : ndarray, shape (K, nu)
        The control answered for sample k.
    solve_time : ndarray, shape (K,)
        Solve time [s].
    iterations : ndarray of int64, shape (K,)
    status, candidate : ndarray of str, shape (K,)
    residual, cost : ndarray, shape (K,)
        Of the solution behind the control; NaN where the control is a fallback (the shifted
        previous plan: no root was accepted that sample, so it has no residual or cost of its own).
    fallback : ndarray of bool, shape (K,)
    deadline_miss : ndarray of bool, shape (K+1,)
    predicted_margin : ndarray, shape (K,)
        Margin of each predicted path, finely evaluated (NaN where not logged).
    horizon_t : ndarray, shape (K, N+1)
        Horizon grid [s].
    x_hat, lam : ndarray, shape (K, N+1, nx)
        Predicted state and co-state (``lam`` is NaN for methods without co-state).
    u_hat : ndarray, shape (K, N+1, nu)
    run_id : str
    metadata : dict of str to dict of str to str
        The MCAP metadata records by name.
    state_names, input_names : tuple of str
    counts : dict of str to int
        Messages per topic.
    end : RunEnd or None
    wall_time_ns : ndarray of int64, shape (K+1,)
        Wall clock [ns] at which the plant published each state (0 where none was logged).
    truncated : bool
        Read with ``salvage`` from a file whose end is missing or damaged.
    y : ndarray, shape (K+1, ny)
        What the controller received (schema version 2; no columns when the plant sent its
        state, and in older logs).
    x_est, p_diag : ndarray, shape (K, nx)
        The estimate the solve started from and its covariance's diagonal (no columns
        without an estimator, and in older logs).
    innovation : ndarray, shape (K, ny)
    estimate_time : ndarray, shape (K,)
        Wall time of the estimator's step [s] (NaN where none).
    """

    k: np.ndarray
    t_ns: np.ndarray
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    constraint: np.ndarray
    u: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    candidate: np.ndarray
    residual: np.ndarray
    fallback: np.ndarray
    cost: np.ndarray
    deadline_miss: np.ndarray
    horizon_t: np.ndarray
    x_hat: np.ndarray
    lam: np.ndarray
    u_hat: np.ndarray
    run_id: str
    metadata: dict[str, dict[str, str]]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    counts: dict[str, int]
    end: RunEnd | None
    wall_time_ns: np.ndarray
    truncated: bool = False
    y: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    x_est: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    p_diag: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    innovation: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    estimate_time: np.ndarray = field(default_factory=lambda: np.empty(0))

    predicted_margin: np.ndarray | None = None

    @property
    def samples(self) -> int:
        """Number of samples (``K + 1`` for a whole run: its states)."""
        return int(self.k.size)

    @property
    def controlled(self) -> np.ndarray:
        """Which rows of the control-side arrays carry a control, shape (K,) of bool."""
        return self.status != ""

    def by_row(self) -> RunLog:
        """This log with one row per sample ``k`` in every array: the control-side arrays get a
        row of NaN (``""``, ``False``, 0) for the final state, as views indexed by ``k`` want."""
        n = self.k.size
        padded = {}
        for name in CONTROL_SIDE:
            value = getattr(self, name)
            if value is not None and value.shape[0] < n:
                fill = {"U": "", "b": False, "i": 0}.get(value.dtype.kind, np.nan)
                tail = np.full((n - value.shape[0], *value.shape[1:]), fill, dtype=value.dtype)
                padded[name] = np.concatenate([value, tail])
        return dataclasses.replace(self, **padded) if padded else self

    @property
    def metrics(self) -> RunMetrics:
        """The run's metrics over its controlled rows (:class:`controller.metrics.RunMetrics`)."""
        rows = self.controlled
        x = self.x[: rows.size]
        return RunMetrics.of(x[rows], self.x_ref[rows], self.constraint[rows], self.solve_time[rows],
                             self.fallback[rows], self.status[rows], self.deadline_miss, self.constraint_names,
                             None if self.predicted_margin is None else self.predicted_margin[rows])

    @property
    def schema_version(self) -> int:
        """The message schema's version the log was written with (1 for logs that do not say)."""
        text = self.metadata.get(RUN_RECORD, {}).get("schema_version", "1")
        return int(text) if text.isdigit() else 1

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the measurement columns ``y`` (``y1 ... yny`` for a log that does not name them)."""
        try:
            names = json.loads(self.metadata.get(RUN_RECORD, {}).get("output_names", "[]"))
        except json.JSONDecodeError:
            names = []
        valid = isinstance(names, list) and len(names) == self.y.shape[1] and all(isinstance(n, str) for n in names)
        return tuple(names) if valid else tuple(f"y{i + 1}" for i in range(self.y.shape[1]))

    @property
    def constraint_names(self) -> tuple[str, ...]:
        """Names of the constraint columns (``C1 ... Cnc`` for a log that does not name them)."""
        text = self.metadata.get(RUN_RECORD, {}).get("constraint_names", "[]")
        try:
            names = json.loads(text)
        except json.JSONDecodeError:
            names = []
        valid = isinstance(names, list) and len(names) == self.constraint.shape[1] and all(isinstance(n, str) for n in names)
        return tuple(names) if valid else tuple(f"C{i + 1}" for i in range(self.constraint.shape[1]))

    @property
    def wall_s(self) -> float:
        """Wall time from the first to the last state the plant published [s] (NaN if < 2)."""
        published = self.wall_time_ns[self.wall_time_ns > 0]
        return float(published.max() - published.min()) * 1e-9 if published.size >= 2 else math.nan

    @property
    def Ts(self) -> float:
        """Sampling period [s]: the median spacing of the sample times (NaN if < 2 rows)."""
        if self.k.size < 2:
            return math.nan
        return float(np.median(np.diff(self.t_ns) / np.diff(self.k))) * 1e-9

    @property
    def scenario_resolved(self) -> dict[str, Any]:
        """The resolved scenario (empty if the log has none or it is not a JSON object)."""
        text = self.metadata.get(SCENARIO_RECORD, {}).get("resolved", "")
        try:
            value = json.loads(text) if text else {}
        except json.JSONDecodeError:
            return {}
        return value if isinstance(value, dict) else {}


def _open_checked(path: str | os.PathLike[str], salvage: bool = False) -> bytes:
    """The bytes of an MCAP file that has both magics (with ``salvage``, only the first); our errors otherwise."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as file:
            data = file.read()
    except FileNotFoundError as exc:
        raise LogError(f"no such log: {name!r}") from exc
    except OSError as exc:
        raise LogError(f"cannot read log {name!r}: {exc.strerror}") from exc
    if not data.startswith(MAGIC):
        raise LogError(f"{name!r} is not an MCAP file (it does not start with the MCAP magic bytes)")
    if not salvage and (len(data) < 2 * len(MAGIC) or not data.endswith(MAGIC)):
        raise TruncatedLogError(
            f"{name!r} ends before its MCAP footer (was its writer killed?); "
            f"salvage it with `cosim recover {name} FIXED.mcap`"
        )
    return data


def iter_decoded(
    path: str | os.PathLike[str], salvage: bool = False
) -> Iterator[tuple[Schema | None, Channel, McapMessage, Any]]:
    """Messages of a finished log, cosim ones decoded by the mcap protobuf decoder factory.

    Yields ``(schema, channel, message, decoded)`` in file order; ``decoded`` is None for
    channels that are not cosim protobuf channels (foreign channels are skipped, not
    errors). Any damage (bad records, bad compression, payloads that are not their
    schema) raises :class:`LogError` - or, with ``salvage``, ends the messages: those of every
    complete chunk before the damage (or the end of a file whose writer was killed) are yielded.
    """
    name = os.fspath(path)
    data = _open_checked(name, salvage)
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    prefix = messages.PACKAGE + "."
    try:
        # One linear pass: cheaper than the seeking reader's index walk when every
        # message is wanted.
        for schema, channel, message in NonSeekingReader(io.BytesIO(data), validate_crcs=True).iter_messages(
            log_time_order=False
        ):
            decoder = decoders.get(channel.id, False)
            if decoder is False:
                ours = schema is not None and schema.name.startswith(prefix)
                decoder = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema) if ours else None
            yield schema, channel, message, decoder(message.data) if decoder is not None else None
    # The bytes are untrusted: the mcap reader, zstd and protobuf raise a zoo of
    # exception types on damaged input (McapError, struct.error, ZstdError, DecodeError,
    # KeyError, ...); every one of them means "damaged log".
    except Exception as exc:
        if salvage:
            return
        raise LogError(
            f"{name!r} is damaged or not a cosim log: {type(exc).__name__}: {exc}; `cosim recover {name} FIXED.mcap` "
            "keeps every intact chunk, before and after the damage"
        ) from exc


def read_metadata(path: str | os.PathLike[str], salvage: bool = False) -> dict[str, dict[str, str]]:
    """The metadata records of a finished log (with ``salvage``, of what is readable), by record name."""
    name = os.fspath(path)
    data = _open_checked(name, salvage)
    records: dict[str, dict[str, str]] = {}
    try:
        reader = NonSeekingReader(io.BytesIO(data)) if salvage else make_reader(io.BytesIO(data))
        for record in reader.iter_metadata():
            records[record.name] = dict(record.metadata)
    except Exception as exc:  # untrusted bytes, see iter_decoded
        if not salvage:
            raise LogError(f"{name!r} has damaged metadata: {type(exc).__name__}: {exc}") from exc
    return records


class _Columns:
    """Per-type accumulators keyed by sample k (the last message of a k wins)."""

    def __init__(self) -> None:
        self.state: dict[int, Any] = {}
        self.control: dict[int, Any] = {}
        self.horizon: dict[int, Any] = {}
        self.estimate: dict[int, Any] = {}
        self.end: Any = None
        self.counts: dict[str, int] = {}
        self.run_ids: set[str] = set()


def from_messages(by_type: dict[str, dict[int, Any]], run_id: str, metadata: dict[str, dict[str, str]],
                  end: Any = None) -> RunLog:
    """A :class:`RunLog` of decoded messages by type (``PlantState``, ``Control``,
    ``HorizonSolution``, ``Estimate``), each keyed by ``k``, assembled as :func:`read_log`
    assembles a file (the live view's batches)."""
    cols = _Columns()
    cols.state, cols.control = by_type.get("PlantState", {}), by_type.get("Control", {})
    cols.horizon, cols.estimate, cols.end = by_type.get("HorizonSolution", {}), by_type.get("Estimate", {}), end
    return _assemble(cols, run_id, metadata)


def read_log(path: str | os.PathLike[str], *, salvage: bool = False) -> RunLog:
    """Read a finished cosim MCAP log into a :class:`RunLog`.

    Parameters
    ----------
    path : str or PathLike
    salvage : bool
        Read what a truncated or damaged file still holds (every complete chunk before the
        end or the damage) instead of refusing it; the result then says ``truncated``.

    Raises
    ------
    LogError
        Missing file, not an MCAP file, damaged, or no cosim channels in it.
    TruncatedLogError
        The file ends before its footer (writer killed): run ``cosim recover`` (or pass ``salvage``).
    """
    try:
        return _read(path, salvage=False)
    except LogError:
        if not salvage:
            raise
        return dataclasses.replace(_read(path, salvage=True), truncated=True)


def _read(path: str | os.PathLike[str], salvage: bool) -> RunLog:
    name = os.fspath(path)
    metadata = read_metadata(name, salvage)
    cols = _Columns()
    prefix = messages.PACKAGE + "."
    kinds: dict[int, str] = {}  # channel id -> message type
    targets = {"PlantState": cols.state, "Control": cols.control, "HorizonSolution": cols.horizon,
               "Estimate": cols.estimate}
    for schema, channel, _message, decoded in iter_decoded(name, salvage):
        if decoded is None:
            continue
        kind = kinds.get(channel.id)
        if kind is None:
            kind = kinds[channel.id] = schema.name[len(prefix):]
        cols.counts[channel.topic] = cols.counts.get(channel.topic, 0) + 1
        target = targets.get(kind)
        if target is not None:
            target[decoded.k] = decoded
        elif kind == "EndOfRun" and (cols.end is None or messages.end_precedence(decoded) > messages.end_precedence(cols.end)):
            cols.end = decoded
        cols.run_ids.add(decoded.run_id)
    if not cols.counts:
        raise LogError(f"{name!r} holds no cosim messages (no channel with a cosim.* protobuf schema)")
    run_id = metadata.get(RUN_RECORD, {}).get("run_id") or (sorted(cols.run_ids)[0] if cols.run_ids else "")
    try:
        return _assemble(cols, run_id, metadata)
    except (ValueError, IndexError, OverflowError) as exc:
        raise LogError(f"{name!r}: messages are inconsistent: {exc}") from exc


def _assemble(cols: _Columns, run_id: str, metadata: dict[str, dict[str, str]]) -> RunLog:
    ks = np.array(sorted(set(cols.state) | set(cols.control)), dtype=np.int64)
    states = [cols.state.get(int(k)) for k in ks]
    # The final state x_K has no control: the control-side arrays end before it (simulate's shapes).
    final = ks.size and int(ks[-1]) not in cols.control
    controlled = ks[:-1] if final else ks
    K = controlled.size
    controls = [cols.control.get(int(k)) for k in controlled]
    horizons = [cols.horizon.get(int(k)) for k in controlled]
    estimates = [cols.estimate.get(int(k)) for k in controlled]

    def width(rows: list[Any], field: str) -> int:
        # getattr with a default: a log of an older schema decodes without the newer fields
        return max((len(getattr(r, field, ())) for r in rows if r is not None), default=0)

    def matrix(rows: list[Any], field: str, n: int, per_row: int = 1) -> np.ndarray:
        """(len(rows), per_row * n) from a repeated field; short or missing rows are NaN-padded."""
        width_ = per_row * n
        # [:] copies a protobuf repeated field into a list far faster than iterating it
        values = [getattr(row, field, [])[:] if row is not None else [] for row in rows]
        if all(len(v) == width_ for v in values):
            return np.array(values, dtype=float).reshape(len(rows), width_)
        out = np.full((len(rows), width_), np.nan)
        for i, v in enumerate(values):
            used = min(len(v), width_)
            out[i, :used] = v[:used]
        return out

    def scalar(rows: list[Any], field: str, fill: Any, dtype: Any) -> np.ndarray:
        return np.array([getattr(r, field) if r is not None else fill for r in rows], dtype=dtype)

    nx = max(width(states, "x"), width(controls, "x_ref"))
    nu = width(controls, "u")
    nc = width(controls, "constraint")
    t_ns = np.array(
        [(s.t_ns if s is not None else cols.control[int(k)].t_ns) for s, k in zip(states, ks, strict=True)],
        dtype=np.int64,
    )
    n1 = width(horizons, "t")
    horizon_t = matrix(horizons, "t", n1)
    x_hat = matrix(horizons, "x", nx, n1).reshape(K, n1, nx)
    lam = matrix(horizons, "lam", nx, n1).reshape(K, n1, nx)
    u_hat = matrix(horizons, "u", nu, n1).reshape(K, n1, nu)
    ny = width(states, "y")
    nx_est = width(estimates, "x")
    state_names, input_names = _names(metadata, nx, nu)
    end = None
    if cols.end is not None:
        end = RunEnd(int(cols.end.samples), bool(cols.end.ok), cols.end.reason, cols.end.node, cols.end.code)
    return RunLog(
        k=ks,
        t_ns=t_ns,
        t=t_ns * 1e-9,
        x=matrix(states, "x", nx),
        x_ref=matrix(controls, "x_ref", nx),
        constraint=matrix(controls, "constraint", nc),
        u=matrix(controls, "u", nu),
        solve_time=scalar(controls, "solve_time_ns", np.nan, float) * 1e-9,
        iterations=scalar(controls, "iterations", 0, np.int64),
        status=scalar(controls, "status", "", str),
        candidate=scalar(controls, "candidate", "", str),
        residual=scalar(controls, "residual", np.nan, float),
        fallback=scalar(controls, "fallback", False, bool),
        cost=scalar(controls, "cost", np.nan, float),
        deadline_miss=scalar(states, "deadline_miss", False, bool),
        wall_time_ns=scalar(states, "wall_time_ns", 0, np.int64),
        predicted_margin=matrix(controls, "predicted_margin", 1)[:, 0],
        horizon_t=horizon_t,
        x_hat=x_hat,
        lam=lam,
        u_hat=u_hat,
        run_id=run_id,
        metadata=metadata,
        state_names=state_names,
        input_names=input_names,
        counts=cols.counts,
        end=end,
        y=matrix(states, "y", ny),
        x_est=matrix(estimates, "x", nx_est),
        p_diag=matrix(estimates, "p_diag", nx_est),
        innovation=matrix(estimates, "innovation", ny),
        estimate_time=scalar(estimates, "time_ns", np.nan, float) * 1e-9,
    )


def _find_key(tree: Any, key: str) -> Any:
    """The first value stored under ``key`` anywhere in a JSON tree (breadth first)."""
    queue = [tree]
    while queue:
        node = queue.pop(0)
        if isinstance(node, dict):
            if key in node:
                return node[key]
            queue.extend(node.values())
        elif isinstance(node, list):
            queue.extend(node)
    return None


def _names(metadata: dict[str, dict[str, str]], nx: int, nu: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    text = metadata.get(SCENARIO_RECORD, {}).get("resolved", "")
    try:
        resolved = json.loads(text) if text else {}
    except json.JSONDecodeError:
        resolved = {}
    result = []
    for key, n, stem in (("state_names", nx, "x"), ("input_names", nu, "u")):
        names = _find_key(resolved, key)
        if isinstance(names, list) and len(names) == n and all(isinstance(s, str) for s in names):
            result.append(tuple(names))
        else:
            result.append(tuple(f"{stem}{i + 1}" for i in range(n)))
    return result[0], result[1]
