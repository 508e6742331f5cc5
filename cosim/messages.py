"""Wire and log messages: one protobuf schema per message type and one encoder each, defined here.

The bytes of each log record are the bytes that travelled on zenoh: the plant's state as
the controller received it, the controller's full control and horizon solution as it
would serialize them, carried to the recorder in a :class:`LogBatch` (:func:`decode_batch`
gives them back, for the recorder and any live viewer alike: the controller packs a
sample's two as numbers, :func:`control_sample`, and the reader encodes them) and written
to MCAP unchanged, so Rerun and Foxglove decode the log natively. The critical path carries a
:func:`command` (a ``Control`` with ``k`` and ``u`` only). The schema is built in code from
descriptor protos (no generated ``_pb2`` files, no ``protoc`` at install time);
:func:`file_descriptor_set` gives the serialized ``FileDescriptorSet`` of the log's
messages (:data:`SCHEMA`) that MCAP stores as each channel's schema; the wire-only messages
(:data:`WIRE_SCHEMA`) are not in the log.

Keys: every key of a run lives under ``cosim/<run_id>/``; :func:`key` builds them and
the MCAP topic of a message is its zenoh key. The encoders (:func:`plant_state`,
:func:`control`, :func:`command`, :func:`horizon`, :func:`horizon_bytes`,
:func:`end_of_run`, :func:`log_batch`, :func:`hello`, and :func:`control_sample` with its
expansion in :func:`decode_batch`) are the only places a message is built, by the nodes and by the in-process log alike; times are integer nanoseconds from
``k`` and ``Ts``, never accumulated floats.
"""
from __future__ import annotations

import re
import struct
import time
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError, Message

from controller.result import ControlResult
from cosim.errors import MessageError

PACKAGE = "cosim"
_FILE = "cosim/messages.proto"

_T = descriptor_pb2.FieldDescriptorProto
_SCALAR = {
    "double": _T.TYPE_DOUBLE,
    "int64": _T.TYPE_INT64,
    "uint64": _T.TYPE_UINT64,
    "uint32": _T.TYPE_UINT32,
    "bool": _T.TYPE_BOOL,
    "string": _T.TYPE_STRING,
    "bytes": _T.TYPE_BYTES,
}

#: Version of :data:`SCHEMA`, logged in each run's metadata (``schema_version``; a log without
#: it is version 1). 2: ``PlantState.y`` and the ``Estimate`` message (measurement, estimation).
#: 3: ``PlantState.signals`` (a system plant's other component outputs).
SCHEMA_VERSION = 3

#: Message name -> fields as (name, type, repeated). Field numbers follow the order;
#: append new fields at the end to stay wire-compatible.
SCHEMA: dict[str, list[tuple[str, str, bool]]] = {
    # Plant -> controller, one per sample k.
    "PlantState": [
        ("run_id", "string", False),
        ("k", "uint64", False),
        ("t_ns", "int64", False),          # k * Ts in integer ns
        ("wall_time_ns", "int64", False),  # time.time_ns() when published
        ("x", "double", True),             # (nx,) measured state
        ("deadline_miss", "bool", False),  # real-time mode: control k-1 came late, held
        ("held_control", "double", True),  # (nu,) the input applied over [t_{k-1}, t_k)
        ("status", "string", False),       # "ok" or the plant's error
        # Version 2: x above is the true state; y is what the controller receives (noisy,
        # partial, delayed); empty when the plant measures exactly its state.
        ("y", "double", True),             # (ny,) measurement delivered at sample k
        # Version 3: a system plant's component outputs behind no state (run metadata
        # ``signal_names``); empty for other plants.
        ("signals", "double", True),       # (nsignals,) at sample k
    ],
    # Controller -> plant, the answer to PlantState k.
    "Control": [
        ("run_id", "string", False),
        ("k", "uint64", False),
        ("t_ns", "int64", False),
        ("wall_time_ns", "int64", False),
        ("u", "double", True),             # (nu,) input to hold over [t_k, t_k + Ts)
        ("solve_time_ns", "int64", False),
        ("iterations", "uint32", False),
        ("status", "string", False),       # solver status name, e.g. "converged"
        ("message", "string", False),      # why, in words
        ("residual", "double", False),     # max-norm of the TPBVP residual; NaN when fallback (no root accepted)
        ("fallback", "bool", False),       # u comes from the shifted previous solution
        ("cost", "double", False),         # J~ of the predicted solution (eq. 19); NaN when fallback
        ("x_ref", "double", True),         # (nx,) x_ref(t_k)
        ("constraint", "double", True),    # (nc,) C_i(x_k); <= 0 is admissible
        ("candidate", "string", False),    # which root won (constraint-respecting mode)
        ("predicted_margin", "double", True),  # (1,) margin of the predicted path, finely evaluated; () if unknown
    ],
    # Controller -> log, the horizon solution behind Control k (time-major, flattened).
    "HorizonSolution": [
        ("run_id", "string", False),
        ("k", "uint64", False),
        ("t_ns", "int64", False),
        ("nx", "uint32", False),
        ("nu", "uint32", False),
        ("t", "double", True),             # (N+1,) grid [s]
        ("x", "double", True),             # (N+1)*nx predicted state
        ("lam", "double", True),           # (N+1)*nx co-state
        ("u", "double", True),             # (N+1)*nu predicted input at the grid points
    ],
    # Controller -> log (version 2): the state estimate the solve of sample k started from.
    "Estimate": [
        ("run_id", "string", False),
        ("k", "uint64", False),
        ("t_ns", "int64", False),
        ("x", "double", True),             # (nx,) estimate
        ("p_diag", "double", True),        # (nx,) diagonal of its covariance
        ("innovation", "double", True),    # (ny,) y_k - h(x_prior)
        ("time_ns", "int64", False),       # wall time of the estimator's step
    ],
    # Any node -> all, once: the run is over (normally or not).
    "EndOfRun": [
        ("run_id", "string", False),
        ("samples", "uint64", False),
        ("ok", "bool", False),
        ("reason", "string", False),       # why, in words
        ("node", "string", False),         # the node that ended the run
        ("code", "string", False),         # why, as a code of cosim.service.nodes.common.END_CODES
    ],
}

#: Messages that travel on zenoh but are no log channel (as :data:`SCHEMA`): a batch is
#: unpacked into the records it carries; the barrier's hellos are not part of the run.
WIRE_SCHEMA: dict[str, list[tuple[str, str, bool]]] = {
    # Wire only. Controller -> recorder, one or a few per chunk of simulated time: the log
    # records of those samples, each the bytes of one message above, unchanged.
    "LogBatch": [
        ("run_id", "string", False),
        ("node", "string", False),          # who sent it
        ("seq", "uint64", False),           # 0, 1, ...: this node's batches in order
        ("final", "bool", False),           # the sender's last batch: its log stream is over
        ("types", "string", True),          # (n,) message type of each record
        ("t_ns", "int64", True),            # (n,) log time of each record [ns]
        ("records", "bytes", True),         # (n,) serialized messages, written to MCAP as they are
        ("solve_time_ns", "int64", True),   # (controls,) for the recorder's progress line
        ("fallbacks", "uint32", False),     # controls in this batch that are fallbacks
        ("deadline_misses", "uint32", False),  # states in this batch flagged deadline_miss
        ("last_k", "int64", False),         # highest state k in this batch, -1 if none
        ("chunk_end", "bool", False),       # the last batch of its chunk (a chunk may take several)
        # Its Control records without predicted_margin leave the fine-grid check of their plan to
        # the batch's readers (cosim.service.plancheck), off the controller's CPU.
        ("plans_unchecked", "bool", False),
    ],
    # Wire only. Every node -> all, repeated during the start barrier until each peer answers.
    "Hello": [
        ("run_id", "string", False),
        ("node", "string", False),
        ("heard", "string", True),          # the nodes whose Hello this node has received
    ],
}
#: The log's channels (the messages of :data:`SCHEMA`) and the wire-only messages.
LOGGED = tuple(SCHEMA)
WIRE_ONLY = tuple(WIRE_SCHEMA)

#: Zenoh key suffix (after ``cosim/<run_id>/``) of each message type.
TOPICS: dict[str, str] = {
    "PlantState": "plant/state",
    "Control": "controller/control",
    "HorizonSolution": "controller/solution",
    "EndOfRun": "run/end",
    "LogBatch": "log/batch",
    "Hello": "run/hello",
    "Estimate": "controller/estimate",
}

_RUN_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}\Z")


def _file_descriptor(schema: dict[str, list[tuple[str, str, bool]]]) -> descriptor_pb2.FileDescriptorProto:
    proto = descriptor_pb2.FileDescriptorProto(name=_FILE, package=PACKAGE, syntax="proto3")
    for name, fields in schema.items():
        message = proto.message_type.add(name=name)
        for number, (field_name, type_, repeated) in enumerate(fields, start=1):
            message.field.add(
                name=field_name,
                number=number,
                type=_SCALAR[type_],
                label=_T.LABEL_REPEATED if repeated else _T.LABEL_OPTIONAL,
            )
    return proto


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_file_descriptor(SCHEMA | WIRE_SCHEMA))
#: Message name -> generated protobuf class (log and wire-only messages).
CLASSES: dict[str, type[Message]] = {
    name: message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))
    for name in SCHEMA | WIRE_SCHEMA
}
PlantState = CLASSES["PlantState"]
Control = CLASSES["Control"]
HorizonSolution = CLASSES["HorizonSolution"]
EndOfRun = CLASSES["EndOfRun"]
LogBatch = CLASSES["LogBatch"]
Hello = CLASSES["Hello"]
Estimate = CLASSES["Estimate"]


def full_name(message_type: str) -> str:
    """Fully qualified protobuf name, e.g. ``"cosim.Control"`` (the MCAP schema name)."""
    return f"{PACKAGE}.{message_type}"


def file_descriptor_set() -> bytes:
    """Serialized ``FileDescriptorSet`` of the log's messages (MCAP ``protobuf`` schema data)."""
    return descriptor_pb2.FileDescriptorSet(file=[_file_descriptor(SCHEMA)]).SerializeToString()


def check_run_id(run_id: str) -> str:
    """Return ``run_id`` if it is a valid key chunk (letters, digits, ``_``, ``-``; 1-64)."""
    if not isinstance(run_id, str) or not _RUN_ID.match(run_id):
        raise MessageError(f"run id must be 1-64 letters, digits, '_' or '-', got {run_id!r}")
    return run_id


def key(run_id: str, message_type: str) -> str:
    """Zenoh key (and MCAP topic) of ``message_type`` in run ``run_id``."""
    return f"cosim/{check_run_id(run_id)}/{TOPICS[message_type]}"


def decode(message_type: str, payload: bytes, *, run_id: str | None = None) -> Message:
    """Parse ``payload`` as ``message_type``; check its run id when one is given.

    Raises
    ------
    MessageError
        Unknown type, bytes that are not that message, or a message of another run.
    """
    if message_type not in CLASSES:
        raise MessageError(f"unknown message type {message_type!r}; known: {', '.join(CLASSES)}")
    message = CLASSES[message_type]()
    try:
        message.ParseFromString(bytes(payload))
    except (DecodeError, TypeError, ValueError) as exc:
        raise MessageError(f"payload is not a valid {message_type} message: {exc}") from exc
    if run_id is not None and message.run_id != run_id:
        raise MessageError(f"{message_type} belongs to run {message.run_id!r}, not {run_id!r}")
    return message


# --- encoders ----------------------------------------------------------------------------


def sample_time_ns(k: int, Ts: float) -> int:
    """``k Ts`` in integer nanoseconds."""
    return int(k) * round(Ts * 1e9)


def plant_state(run_id: str, k: int, Ts: float, x: np.ndarray, *, held_control: np.ndarray | None = None,
                deadline_miss: bool = False, status: str = "ok", y: np.ndarray | None = None,
                signals: np.ndarray | None = None):
    """The PlantState message of sample ``k``: true state ``x`` (nx,), measurement ``y`` (ny,) and a
    system plant's ``signals`` (nsignals,) if any."""
    return PlantState(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), wall_time_ns=time.time_ns(),
        x=np.asarray(x, dtype=float).tolist(), deadline_miss=deadline_miss,
        held_control=[] if held_control is None else np.asarray(held_control, dtype=float).tolist(),
        status=status, y=[] if y is None else np.asarray(y, dtype=float).tolist(),
        signals=[] if signals is None else np.asarray(signals, dtype=float).tolist(),
    )


def estimate(run_id: str, k: int, Ts: float, est):
    """The Estimate message of sample ``k`` (``est``: a ``controller.estimator.Estimate``)."""
    return Estimate(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), x=est.x.tolist(), p_diag=est.p_diag.tolist(),
        innovation=est.innovation.tolist(), time_ns=int(est.time_ns),
    )


def control(run_id: str, k: int, Ts: float, result: ControlResult, *, solve_time_ns: int | None = None):
    """The Control message answering sample ``k``.

    ``solve_time_ns`` is the logged solve time [ns]: by default the controller's own
    (``result.solve_time_ns``, in process); the controller node logs its own clock instead,
    from the state's receipt to the command's bytes (:mod:`cosim.service.nodes.controller`).
    """
    solve_ns = result.solve_time_ns if solve_time_ns is None else solve_time_ns
    return _control(run_id, k, sample_time_ns(k, Ts), time.time_ns(), result, solve_ns)


def _control(run_id: str, k: int, t_ns: int, wall_time_ns: int, result: ControlResult, solve_ns: int):
    return Control(
        run_id=run_id, k=k, t_ns=t_ns, wall_time_ns=wall_time_ns,
        u=result.u.tolist(), solve_time_ns=int(solve_ns), iterations=int(result.iterations),
        status=result.status, message=result.message, residual=float(result.residual),
        fallback=bool(result.fallback), cost=float(result.cost), x_ref=result.x_ref.tolist(),
        constraint=result.constraint.tolist(), candidate=result.candidate,
        predicted_margin=[] if np.isnan(result.predicted_margin) else [float(result.predicted_margin)],
    )


def command(run_id: str, k: int, Ts: float, u: np.ndarray) -> bytes:
    """The Control the plant needs for sample ``k``: ``run_id``, ``k``, ``t_ns`` and ``u`` (nu,) only.

    What travels on the critical path; the full :func:`control`, with the solver's counters,
    travels to the log in a :class:`LogBatch`.
    """
    return Control(run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), u=u.tolist()).SerializeToString()


def horizon(run_id: str, k: int, Ts: float, result: ControlResult):
    """The HorizonSolution message behind Control ``k`` (time-major arrays, flattened)."""
    return HorizonSolution(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), nx=result.x.shape[1], nu=result.u_hat.shape[1],
        t=result.t.tolist(), x=result.x.ravel().tolist(), lam=result.lam.ravel().tolist(),
        u=result.u_hat.ravel().tolist(),
    )


def horizon_bytes(run_id: str, k: int, Ts: float, result: ControlResult) -> bytes:
    """``horizon(...).SerializeToString()``, the same bytes, without a Python float per value.

    The four arrays are proto3 packed doubles (tag, length, little-endian IEEE 754 values),
    appended from numpy in field order after the scalar fields that protobuf encodes;
    ``tests/test_logbatch.py`` checks the bytes are identical. ~4x cheaper at N = 10.
    """
    return _horizon_bytes(run_id, k, sample_time_ns(k, Ts), result)


def _horizon_bytes(run_id: str, k: int, t_ns: int, result: ControlResult) -> bytes:
    head = HorizonSolution(run_id=run_id, k=k, t_ns=t_ns, nx=result.x.shape[1],
                           nu=result.u_hat.shape[1]).SerializeToString()
    return b"".join((head, _packed_doubles(6, result.t), _packed_doubles(7, result.x),
                     _packed_doubles(8, result.lam), _packed_doubles(9, result.u_hat)))


#: A LogBatch record type that is no message: one sample's Control and HorizonSolution as the
#: controller node packs them (:func:`control_sample`), numbers as bytes, without protobuf;
#: :func:`decode_batch` expands it into the two records :func:`control` and
#: :func:`horizon_bytes` make, bytes for bytes, on the reader's CPU.
CONTROL_SAMPLE = "ControlSample"
#: Its head: k, t_ns, wall_time_ns, solve_time_ns, iterations, residual, cost, predicted_margin,
#: fallback; the lengths of u, x_ref, constraint, the nodes, nx, and of the three strings.
_SAMPLE_HEAD = struct.Struct("<qqqqqdddBHHHHHHHH")


class _Packed(NamedTuple):
    """What :func:`control` and :func:`horizon_bytes` read of a ``ControlResult``, unpacked."""

    u: np.ndarray
    iterations: int
    status: str
    message: str
    residual: float
    fallback: bool
    cost: float
    x_ref: np.ndarray
    constraint: np.ndarray
    candidate: str
    predicted_margin: float
    t: np.ndarray
    x: np.ndarray
    lam: np.ndarray
    u_hat: np.ndarray


def control_sample(k: int, Ts: float, result: ControlResult, *, solve_time_ns: int,
                   wall_time_ns: int | None = None) -> bytes:
    """Sample ``k``'s Control (logged solve time ``solve_time_ns`` [ns], made at ``wall_time_ns``,
    now by default) and HorizonSolution in one :data:`CONTROL_SAMPLE` record: a struct head,
    three strings, then the arrays as little-endian doubles (u, x_ref, constraint, t, x, lam,
    u_hat). A third of the two encoders' time."""
    strings = (result.status.encode(), result.message.encode(), result.candidate.encode())
    head = _SAMPLE_HEAD.pack(
        k, sample_time_ns(k, Ts), time.time_ns() if wall_time_ns is None else wall_time_ns, solve_time_ns, result.iterations, result.residual, result.cost,
        result.predicted_margin, result.fallback, result.u.size, result.x_ref.size, result.constraint.size,
        result.t.size, result.x.shape[1], *map(len, strings))
    arrays = np.concatenate((result.u, result.x_ref, result.constraint, result.t, result.x.ravel(),
                             result.lam.ravel(), result.u_hat.ravel()))
    return b"".join((head, *strings, arrays.astype("<f8", copy=False).tobytes()))


def _expand(run_id: str, t_ns: int, payload: bytes) -> tuple[Record, Record]:
    """The Control and HorizonSolution records of a :data:`CONTROL_SAMPLE` record of run ``run_id``."""
    try:
        (k, t, wall_ns, solve_ns, iterations, residual, cost, margin, fallback, nu, nr, nc, nodes, nx,
         *lengths) = _SAMPLE_HEAD.unpack_from(payload)
        at, strings = _SAMPLE_HEAD.size, []
        for n in lengths:
            strings.append(bytes(payload[at:at + n]).decode())
            at += n
        status, message, candidate = strings
        values = np.frombuffer(payload, "<f8", offset=at)
        ends = np.cumsum([nu, nr, nc, nodes, nodes * nx, nodes * nx])
        if values.size != ends[-1] + nodes * nu:
            raise ValueError(f"{values.size} values for {ends[-1] + nodes * nu}")
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        raise MessageError(f"a {CONTROL_SAMPLE} record that cannot be unpacked: {exc}") from exc
    u, x_ref, constraint, times, x, lam, u_hat = np.split(values, ends)
    result = _Packed(u, iterations, status, message, residual, bool(fallback), cost, x_ref, constraint, candidate,
                     margin, times, x.reshape(nodes, nx), lam.reshape(nodes, nx), u_hat.reshape(nodes, nu))
    return (Record("Control", t_ns, _control(run_id, k, t, wall_ns, result, solve_ns).SerializeToString()),
            Record("HorizonSolution", t_ns, _horizon_bytes(run_id, k, t, result)))


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _packed_doubles(number: int, values: np.ndarray) -> bytes:
    """Field ``number`` as a packed repeated double (wire type 2); empty when there are no values."""
    data = np.ascontiguousarray(values, dtype="<f8").tobytes()
    return _varint(number << 3 | 2) + _varint(len(data)) + data if data else b""


def end_of_run(run_id: str, samples: int, ok: bool, code: str, reason: str, node: str):
    """The EndOfRun message: ``node`` ended the run after ``samples`` samples, ``code`` says why."""
    return EndOfRun(run_id=run_id, samples=samples, ok=ok, code=code, reason=reason, node=node)


class Record(NamedTuple):
    """One log record carried by a :class:`LogBatch`: an MCAP message of the run, as bytes."""

    message_type: str
    t_ns: int
    payload: bytes

    def decode(self) -> Message:
        """The record as its protobuf message."""
        return decode(self.message_type, self.payload)


def log_batch(run_id: str, node: str, seq: int, records: Sequence[Record], *, final: bool = False,
              chunk_end: bool = True, solve_time_ns: Iterable[int] = (), fallbacks: int = 0,
              deadline_misses: int = 0, last_k: int = -1, plans_unchecked: bool = False) -> bytes:
    """A serialized LogBatch of ``records`` (in log order), batch ``seq`` of ``node``."""
    return LogBatch(
        run_id=run_id, node=node, seq=seq, final=final, types=[r.message_type for r in records],
        t_ns=[r.t_ns for r in records], records=[r.payload for r in records], solve_time_ns=list(solve_time_ns),
        fallbacks=fallbacks, deadline_misses=deadline_misses, last_k=last_k, chunk_end=chunk_end,
        plans_unchecked=plans_unchecked,
    ).SerializeToString()


def decode_batch(payload: bytes, *, run_id: str | None = None) -> tuple[Message, list[Record]]:
    """A LogBatch and its records, checked: one call for the recorder and any live viewer. A
    :data:`CONTROL_SAMPLE` record comes back as its Control and HorizonSolution records.

    Raises
    ------
    MessageError
        Not a LogBatch (of this run), lists of unequal lengths, or a record type that is no
        log channel.
    """
    batch = decode("LogBatch", payload, run_id=run_id)
    types, times, payloads = batch.types, batch.t_ns, batch.records
    if not len(types) == len(times) == len(payloads):
        raise MessageError(f"LogBatch {batch.seq} of {batch.node!r} has {len(types)} types, {len(times)} times "
                           f"and {len(payloads)} records; they must be equal")
    unknown = set(types) - {*LOGGED, CONTROL_SAMPLE}
    if unknown:
        raise MessageError(f"LogBatch {batch.seq} carries unknown record types {sorted(unknown)}; known: {LOGGED}")
    records: list[Record] = []
    for t, n, p in zip(types, times, payloads):
        if t == CONTROL_SAMPLE:
            records.extend(_expand(batch.run_id, n, p))
        else:
            records.append(Record(t, n, p))
    return batch, records


def hello(run_id: str, node: str, heard: Iterable[str]) -> bytes:
    """A serialized Hello of ``node``, naming the nodes it has heard."""
    return Hello(run_id=run_id, node=node, heard=sorted(heard)).SerializeToString()


def end_precedence(end: Message) -> int:
    """Which of a run's EndOfRun messages names its end: the highest wins.

    Every node publishes one when its part ends; a failure's own cause (2) outranks the
    other nodes' relays of it (code ``"ended_by_peer"``, 1), which outrank a success (0).
    """
    return 0 if end.ok else 1 if end.code == "ended_by_peer" else 2
