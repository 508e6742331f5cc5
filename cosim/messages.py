"""Wire and log messages: one protobuf schema per message type and one encoder each, defined here.

The bytes published on zenoh are the bytes written to MCAP, so Rerun and Foxglove
decode the log natively. The schema is built in code from descriptor protos (no
generated ``_pb2`` files, no ``protoc`` at install time); :func:`file_descriptor_set`
gives the serialized ``FileDescriptorSet`` that MCAP stores as each channel's schema.

Keys: every key of a run lives under ``cosim/<run_id>/``; :func:`key` builds them and
the MCAP topic of a message is its zenoh key. The encoders (:func:`plant_state`,
:func:`control`, :func:`horizon`, :func:`end_of_run`) are the only places a message is
built, by the nodes and by the in-process log alike; times are integer nanoseconds from
``k`` and ``Ts``, never accumulated floats.
"""
from __future__ import annotations

import re
import time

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
}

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

#: Zenoh key suffix (after ``cosim/<run_id>/``) of each message type.
TOPICS: dict[str, str] = {
    "PlantState": "plant/state",
    "Control": "controller/control",
    "HorizonSolution": "controller/solution",
    "EndOfRun": "run/end",
}

_RUN_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    proto = descriptor_pb2.FileDescriptorProto(name=_FILE, package=PACKAGE, syntax="proto3")
    for name, fields in SCHEMA.items():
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
_POOL.Add(_file_descriptor())
#: Message name -> generated protobuf class.
CLASSES: dict[str, type[Message]] = {
    name: message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))
    for name in SCHEMA
}
PlantState = CLASSES["PlantState"]
Control = CLASSES["Control"]
HorizonSolution = CLASSES["HorizonSolution"]
EndOfRun = CLASSES["EndOfRun"]


def full_name(message_type: str) -> str:
    """Fully qualified protobuf name, e.g. ``"cosim.Control"`` (the MCAP schema name)."""
    return f"{PACKAGE}.{message_type}"


def file_descriptor_set() -> bytes:
    """Serialized ``FileDescriptorSet`` of all messages (MCAP ``protobuf`` schema data)."""
    return descriptor_pb2.FileDescriptorSet(file=[_file_descriptor()]).SerializeToString()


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
                deadline_miss: bool = False, status: str = "ok"):
    """The PlantState message of sample ``k``: measured state ``x`` (nx,)."""
    return PlantState(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), wall_time_ns=time.time_ns(),
        x=np.asarray(x, dtype=float).tolist(), deadline_miss=deadline_miss,
        held_control=[] if held_control is None else np.asarray(held_control, dtype=float).tolist(),
        status=status,
    )


def control(run_id: str, k: int, Ts: float, result: ControlResult):
    """The Control message answering sample ``k``."""
    return Control(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), wall_time_ns=time.time_ns(),
        u=result.u.tolist(), solve_time_ns=int(result.solve_time_ns), iterations=int(result.iterations),
        status=result.status, message=result.message, residual=float(result.residual),
        fallback=bool(result.fallback), cost=float(result.cost), x_ref=result.x_ref.tolist(),
        constraint=result.constraint.tolist(), candidate=result.candidate,
        predicted_margin=[] if np.isnan(result.predicted_margin) else [float(result.predicted_margin)],
    )


def horizon(run_id: str, k: int, Ts: float, result: ControlResult):
    """The HorizonSolution message behind Control ``k`` (time-major arrays, flattened)."""
    return HorizonSolution(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), nx=result.x.shape[1], nu=result.u_hat.shape[1],
        t=result.t.tolist(), x=result.x.ravel().tolist(), lam=result.lam.ravel().tolist(),
        u=result.u_hat.ravel().tolist(),
    )


def end_of_run(run_id: str, samples: int, ok: bool, code: str, reason: str, node: str):
    """The EndOfRun message: ``node`` ended the run after ``samples`` samples, ``code`` says why."""
    return EndOfRun(run_id=run_id, samples=samples, ok=ok, code=code, reason=reason, node=node)


def end_precedence(end: Message) -> int:
    """Which of a run's EndOfRun messages names its end: the highest wins.

    Every node publishes one when its part ends; a failure's own cause (2) outranks the
    other nodes' relays of it (code ``"ended_by_peer"``, 1), which outrank a success (0).
    """
    return 0 if end.ok else 1 if end.code == "ended_by_peer" else 2
