"""The MCAP log of a run: :class:`LogWriter` writes it, :func:`read_log` reads it back.

One MCAP file per run. Each message type of :mod:`cosim.messages` has one channel whose
topic is its zenoh key, with the protobuf ``FileDescriptorSet`` as schema, so Rerun and
Foxglove decode the log natively. The writer stores the very bytes that travelled on
zenoh. Log times are integer ns from ``k * Ts`` (simulated time, not wall clock).

Crash safety: chunks are closed every ``chunk_duration_ns`` of simulated time (0.1 s
by default, i.e. <= 100 samples of each channel at Ts = 1 ms) and pushed to the OS, so a
writer killed with ``-9`` loses at most the chunk in progress; :func:`cosim.recover.recover`
turns the rest into a valid file.

Metadata records written at open (``name: keys``):

- ``cosim.run``: ``run_id``, ``start_time_ns`` and ``start_time`` (wall clock, UTC ISO
  8601), ``host``, ``platform``, ``python``, plus the caller's ``metadata`` items;
- ``cosim.scenario``: ``toml`` (the scenario as given) and ``resolved`` (as resolved, JSON);
- ``cosim.versions``: the versions of the packages that shaped the run.
"""
from __future__ import annotations

import datetime as _dt
import io
import json
import math
import os
import platform
import re
import socket
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import metadata as _importlib_metadata
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

from cosim import messages
from cosim.errors import LogError, TruncatedLogError

#: The 8 bytes every MCAP file starts and ends with.
MAGIC = b"\x89MCAP0\r\n"
#: Metadata record names.
RUN_RECORD = "cosim.run"
SCENARIO_RECORD = "cosim.scenario"
VERSIONS_RECORD = "cosim.versions"
#: Distributions whose versions are logged (``cosim.versions``).
PACKAGES = (
    "cosim-pmp", "numpy", "scipy", "casadi", "fmpy", "mcap", "mcap-protobuf-support",
    "protobuf", "rerun-sdk", "eclipse-zenoh", "matplotlib",
)
_RESERVED_RUN_KEYS = ("run_id", "start_time_ns", "start_time", "host", "platform", "python")


def package_versions() -> dict[str, str]:
    """Installed version of each of :data:`PACKAGES` (``"not installed"`` if absent)."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = _importlib_metadata.version(name)
        except _importlib_metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


class LogWriter:
    """Write one run's MCAP log; a context manager whose :meth:`finish` is idempotent.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mcap`` file to create (its parent directory is created).
    run_id : str
        The run id; channel topics are ``cosim/<run_id>/...``.
    metadata : mapping of str to str, optional
        Extra items for the ``cosim.run`` record (e.g. ``mode``, ``plant``).
    scenario_toml : str
        The scenario as given (TOML text).
    scenario_resolved : str or mapping
        The scenario as resolved; a mapping is serialized to JSON, a str must be JSON.
    chunk_duration_ns : int
        Simulated time covered by one chunk [ns]; a killed writer loses at most this much.
    chunk_bytes : int
        Upper bound on the uncompressed size of a chunk [bytes].

    Notes
    -----
    The recorder should install SIGINT/SIGTERM handlers that call :meth:`finish`; after a
    ``kill -9`` use ``cosim recover``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        run_id: str,
        metadata: Mapping[str, str] | None = None,
        *,
        scenario_toml: str = "",
        scenario_resolved: str | Mapping[str, Any] = "",
        chunk_duration_ns: int = 100_000_000,
        chunk_bytes: int = 1 << 20,
    ) -> None:
        self.run_id = messages.check_run_id(run_id)
        self.path = os.fspath(path)
        if int(chunk_duration_ns) <= 0 or int(chunk_bytes) <= 0:
            raise LogError("chunk_duration_ns and chunk_bytes must be positive")
        self._chunk_duration_ns = int(chunk_duration_ns)
        run_record = _run_record(self.run_id, metadata)
        scenario_record = {"toml": str(scenario_toml), "resolved": _resolved_json(scenario_resolved)}

        parent = os.path.dirname(self.path)
        try:
            if parent:
                os.makedirs(parent, exist_ok=True)
            self._file: BinaryIO | None = open(self.path, "wb")
        except OSError as exc:
            raise LogError(f"cannot create log {self.path!r}: {exc.strerror}") from exc
        self._writer = Writer(self._file, chunk_size=int(chunk_bytes), compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"cosim/{package_versions()['cosim-pmp']}")
        schema_data = messages.file_descriptor_set()
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        for message_type in messages.SCHEMA:
            schema_id = self._writer.register_schema(
                name=messages.full_name(message_type), encoding="protobuf", data=schema_data
            )
            self._channels[message_type] = self._writer.register_channel(
                topic=messages.key(self.run_id, message_type), message_encoding="protobuf", schema_id=schema_id
            )
            self._sequence[message_type] = 0
        self._writer.add_metadata(RUN_RECORD, run_record)
        self._writer.add_metadata(SCENARIO_RECORD, scenario_record)
        self._writer.add_metadata(VERSIONS_RECORD, package_versions())
        self._writer.flush()
        self._bucket: int | None = None
        self.counts: dict[str, int] = dict.fromkeys(messages.SCHEMA, 0)

    def write(
        self, message_type: str, log_time_ns: int, payload: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Append one message: the serialized ``payload`` exactly as it travelled on zenoh.

        Parameters
        ----------
        message_type : str
            A key of :data:`cosim.messages.SCHEMA`, e.g. ``"Control"``.
        log_time_ns : int
            ``k * Ts`` of the sample [ns], >= 0.
        payload : bytes
            The protobuf bytes (not re-encoded here).
        publish_time_ns : int, optional
            Defaults to ``log_time_ns``.
        """
        if self._file is None:
            raise LogError(f"log {self.path!r} is finished; no more writes")
        channel_id = self._channels.get(message_type)
        if channel_id is None:
            raise LogError(f"unknown message type {message_type!r}; known: {', '.join(self._channels)}")
        log_time = int(log_time_ns)
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        if log_time < 0 or publish_time < 0:
            raise LogError(f"log and publish times must be >= 0 ns, got {log_time}, {publish_time}")
        # Close the chunk when simulated time enters a new bucket, so a crash loses at
        # most one bucket; a late message of an older bucket joins the current chunk.
        bucket = log_time // self._chunk_duration_ns
        if self._bucket is None:
            self._bucket = bucket
        elif bucket > self._bucket:
            self._writer.flush()
            self._bucket = bucket
        self._sequence[message_type] += 1
        self._writer.add_message(
            channel_id, log_time=log_time, data=bytes(payload), publish_time=publish_time,
            sequence=self._sequence[message_type] & 0xFFFFFFFF,
        )
        self.counts[message_type] += 1

    def finish(self) -> None:
        """Write the summary and footer and close the file; later calls do nothing."""
        if self._file is None:
            return
        file, self._file = self._file, None
        try:
            self._writer.finish()
            file.flush()
            os.fsync(file.fileno())
        finally:
            file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.finish()


def _run_record(run_id: str, metadata: Mapping[str, str] | None) -> dict[str, str]:
    now_ns = time.time_ns()
    record = {
        "run_id": run_id,
        "start_time_ns": str(now_ns),
        "start_time": _dt.datetime.fromtimestamp(now_ns / 1e9, tz=_dt.UTC).isoformat(),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    for key, value in (metadata or {}).items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise LogError(f"metadata must map str to str, got {key!r}: {value!r}")
        if key in _RESERVED_RUN_KEYS:
            raise LogError(f"metadata key {key!r} is set by the writer; choose another name")
        record[key] = value
    return record


def _resolved_json(resolved: str | Mapping[str, Any]) -> str:
    if isinstance(resolved, Mapping):
        try:
            return json.dumps(resolved, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise LogError(f"resolved scenario is not JSON-serializable: {exc}") from exc
    if resolved:
        try:
            json.loads(resolved)
        except json.JSONDecodeError as exc:
            raise LogError(f"resolved scenario must be JSON text: {exc}") from exc
    return str(resolved)


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class RunEnd:
    """The run's :class:`cosim.messages.EndOfRun`, if it was logged."""

    samples: int
    ok: bool
    reason: str
    node: str


@dataclass(frozen=True, eq=False)
class RunLog:
    """Everything a log holds, as time-major arrays with one row per sample ``k``.

    Rows are the union of the samples seen in ``PlantState`` and ``Control``, sorted by
    ``k``; a field whose message is missing for a row is NaN (or ``""`` / ``False``).

    Attributes
    ----------
    k : ndarray of int64, shape (K,)
    t_ns : ndarray of int64, shape (K,)
        ``k * Ts`` [ns].
    t : ndarray, shape (K,)
        ``t_ns`` in s.
    x, x_ref : ndarray, shape (K, nx)
        Measured state and reference.
    constraint : ndarray, shape (K, nc)
        ``C_i(x_k)``; ``<= 0`` is admissible.
    u : ndarray, shape (K, nu)
        The control answered for sample k.
    solve_time : ndarray, shape (K,)
        Solve time [s].
    iterations : ndarray of int64, shape (K,)
    status, candidate : ndarray of str, shape (K,)
    residual, cost : ndarray, shape (K,)
    fallback, deadline_miss : ndarray of bool, shape (K,)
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

    @property
    def samples(self) -> int:
        """Number of rows K."""
        return int(self.k.size)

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


def _open_checked(path: str | os.PathLike[str]) -> bytes:
    """The bytes of an MCAP file that has both magics; our errors otherwise."""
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
    if len(data) < 2 * len(MAGIC) or not data.endswith(MAGIC):
        raise TruncatedLogError(
            f"{name!r} ends before its MCAP footer (was its writer killed?); "
            f"salvage it with `cosim recover {name} FIXED.mcap`"
        )
    return data


def iter_decoded(path: str | os.PathLike[str]) -> Iterator[tuple[Schema | None, Channel, McapMessage, Any]]:
    """Messages of a finished log, cosim ones decoded by the mcap protobuf decoder factory.

    Yields ``(schema, channel, message, decoded)`` in file order; ``decoded`` is None for
    channels that are not cosim protobuf channels (foreign channels are skipped, not
    errors). Any damage (bad records, bad compression, payloads that are not their
    schema) raises :class:`LogError`.
    """
    name = os.fspath(path)
    data = _open_checked(name)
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
        raise LogError(f"{name!r} is damaged or not a cosim log: {type(exc).__name__}: {exc}") from exc


def read_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """The metadata records of a finished log, by record name."""
    name = os.fspath(path)
    data = _open_checked(name)
    try:
        reader = make_reader(io.BytesIO(data))
        return {record.name: dict(record.metadata) for record in reader.iter_metadata()}
    except Exception as exc:  # untrusted bytes, see iter_decoded
        raise LogError(f"{name!r} has damaged metadata: {type(exc).__name__}: {exc}") from exc


class _Columns:
    """Per-type accumulators keyed by sample k (the last message of a k wins)."""

    def __init__(self) -> None:
        self.state: dict[int, Any] = {}
        self.control: dict[int, Any] = {}
        self.horizon: dict[int, Any] = {}
        self.end: Any = None
        self.counts: dict[str, int] = {}
        self.run_ids: set[str] = set()


def read_log(path: str | os.PathLike[str]) -> RunLog:
    """Read a finished cosim MCAP log into a :class:`RunLog`.

    Raises
    ------
    LogError
        Missing file, not an MCAP file, damaged, or no cosim channels in it.
    TruncatedLogError
        The file ends before its footer (writer killed): run ``cosim recover``.
    """
    name = os.fspath(path)
    metadata = read_metadata(name)
    cols = _Columns()
    prefix = messages.PACKAGE + "."
    kinds: dict[int, str] = {}  # channel id -> message type
    targets = {"PlantState": cols.state, "Control": cols.control, "HorizonSolution": cols.horizon}
    for schema, channel, _message, decoded in iter_decoded(name):
        if decoded is None:
            continue
        kind = kinds.get(channel.id)
        if kind is None:
            kind = kinds[channel.id] = schema.name[len(prefix):]
        cols.counts[channel.topic] = cols.counts.get(channel.topic, 0) + 1
        target = targets.get(kind)
        if target is not None:
            target[decoded.k] = decoded
        elif kind == "EndOfRun":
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
    K = ks.size
    states = [cols.state.get(int(k)) for k in ks]
    controls = [cols.control.get(int(k)) for k in ks]
    horizons = [cols.horizon.get(int(k)) for k in ks]

    def width(rows: list[Any], field: str) -> int:
        return max((len(getattr(r, field)) for r in rows if r is not None), default=0)

    def matrix(rows: list[Any], field: str, n: int, per_row: int = 1) -> np.ndarray:
        """(K, per_row * n) from a repeated field; short or missing rows are NaN-padded."""
        width_ = per_row * n
        # [:] copies a protobuf repeated field into a list far faster than iterating it
        values = [getattr(row, field)[:] if row is not None else [] for row in rows]
        if all(len(v) == width_ for v in values):
            return np.array(values, dtype=float).reshape(K, width_)
        out = np.full((K, width_), np.nan)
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
        [(s.t_ns if s is not None else c.t_ns) for s, c in zip(states, controls, strict=True)], dtype=np.int64
    )
    n1 = width(horizons, "t")
    horizon_t = matrix(horizons, "t", n1)
    x_hat = matrix(horizons, "x", nx, n1).reshape(K, n1, nx)
    lam = matrix(horizons, "lam", nx, n1).reshape(K, n1, nx)
    u_hat = matrix(horizons, "u", nu, n1).reshape(K, n1, nu)
    state_names, input_names = _names(metadata, nx, nu)
    end = None
    if cols.end is not None:
        end = RunEnd(int(cols.end.samples), bool(cols.end.ok), cols.end.reason, cols.end.node)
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
    ``x1, x2``) and objects with a ``center`` and a positive ``radius``, anywhere in the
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
            text = node.get("constraint")
            if isinstance(text, str):
                disk = _disk_from_text(text, run.state_names)
                if disk is not None:
                    found.append(disk)
            queue.extend(node.values())
        elif isinstance(node, list):
            queue.extend(node)
    return found
