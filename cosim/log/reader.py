"""Reading a run's MCAP log back: :func:`read_log` into a :class:`~cosim.log.rows.RunLog` of time-major arrays.

Cosim channels are decoded by the mcap protobuf decoder factory (the schema each channel
carries), foreign channels are skipped. A file whose writer was killed is refused with
:class:`~cosim.errors.TruncatedLogError`, which names ``cosim recover``.
"""
from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Iterator
from typing import Any

from mcap.records import Channel, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from cosim import messages
from cosim.errors import LogError, TruncatedLogError
from cosim.log.rows import RunEnd, RunLog, Sample, assemble
from cosim.log.writer import MAGIC, RUN_RECORD

__all__ = ["RunEnd", "RunLog", "from_messages", "iter_decoded", "read_log"]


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
    try:
        yield from _decoded(_open_checked(name, salvage), {})
    # The bytes are untrusted: the mcap reader, zstd and protobuf raise a zoo of
    # exception types on damaged input (McapError, struct.error, ZstdError, DecodeError,
    # KeyError, ...); every one of them means "damaged log".
    except LogError:
        raise
    except Exception as exc:
        if not salvage:
            raise _damaged(name, exc) from exc


def _decoded(data: bytes, metadata: dict[str, dict[str, str]]) -> Iterator[tuple[Schema | None, Channel, McapMessage, Any]]:
    """One linear pass over the records of ``data``: the messages as :func:`iter_decoded` yields them,
    the metadata records put into ``metadata`` by name on the way."""
    factory = DecoderFactory()
    prefix = messages.PACKAGE + "."
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, Any]] = {}  # id -> (channel, decoder or None)
    for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if isinstance(record, McapMessage):
            channel, decoder = channels[record.channel_id]
            yield schemas.get(channel.schema_id), channel, record, decoder(record.data) if decoder is not None else None
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            schema = schemas.get(record.schema_id)
            ours = schema is not None and schema.name.startswith(prefix)
            channels[record.id] = (record, factory.decoder_for(record.message_encoding, schema) if ours else None)
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)


def _damaged(name: str, exc: Exception) -> LogError:
    return LogError(f"{name!r} is damaged or not a cosim log: {type(exc).__name__}: {exc}; "
                    f"`cosim recover {name} FIXED.mcap` keeps every intact chunk, before and after the damage")


def samples_of(by_type: dict[str, dict[int, Any]]) -> list[Sample]:
    """The rows of decoded messages by type (``PlantState``, ``Control``, ``HorizonSolution``,
    ``Estimate``), each keyed by ``k``, in sample order: one :class:`~cosim.log.rows.Sample` per
    ``k`` that has a state or a control."""
    states, controls = by_type.get("PlantState", {}), by_type.get("Control", {})
    horizons, estimates = by_type.get("HorizonSolution", {}), by_type.get("Estimate", {})
    rows = []
    for k in sorted(states.keys() | controls.keys()):
        state, control = states.get(k), controls.get(k)
        if state is None:
            rows.append(Sample(k, control.t_ns, control=control, horizon=horizons.get(k), estimate=estimates.get(k)))
        else:
            rows.append(Sample(k, state.t_ns, state.x, getattr(state, "y", ()), getattr(state, "signals", ()),
                               state.deadline_miss, state.wall_time_ns, control, horizons.get(k), estimates.get(k)))
    return rows


def from_messages(by_type: dict[str, dict[int, Any]], run_id: str, metadata: dict[str, dict[str, str]],
                  end: Any = None) -> RunLog:
    """A :class:`~cosim.log.rows.RunLog` of decoded messages by type (``PlantState``, ``Control``,
    ``HorizonSolution``, ``Estimate``), each keyed by ``k``, assembled as :func:`read_log`
    assembles a file (the live view's batches)."""
    return assemble(samples_of(by_type), run_id=run_id, metadata=metadata, end=end)


#: The message types a row is made of.
ROW_TYPES = ("PlantState", "Control", "HorizonSolution", "Estimate")


def read_log(path: str | os.PathLike[str], *, salvage: bool = False) -> RunLog:
    """Read a finished cosim MCAP log into a :class:`~cosim.log.rows.RunLog`, in one pass over the file.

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
    name = os.fspath(path)
    data = _open_checked(name, salvage)
    truncated = len(data) < 2 * len(MAGIC) or not data.endswith(MAGIC)
    metadata: dict[str, dict[str, str]] = {}
    by_type: dict[str, dict[int, Any]] = {t: {} for t in ROW_TYPES}
    counts: dict[str, int] = {}
    run_ids: set[str] = set()
    end = None
    prefix = len(messages.PACKAGE) + 1
    try:
        for schema, channel, _message, decoded in _decoded(data, metadata):
            if decoded is None:
                continue
            kind = schema.name[prefix:]
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            run_ids.add(decoded.run_id)
            target = by_type.get(kind)
            if target is not None:
                target[decoded.k] = decoded  # the last message of a k wins
            elif kind == "EndOfRun" and (end is None or messages.end_precedence(decoded) > messages.end_precedence(end)):
                end = decoded
    except Exception as exc:  # untrusted bytes, see iter_decoded
        if not salvage:
            raise _damaged(name, exc) from exc
        truncated = True
    if not counts:
        raise LogError(f"{name!r} holds no cosim messages (no channel with a cosim.* protobuf schema)")
    run_id = metadata.get(RUN_RECORD, {}).get("run_id") or (sorted(run_ids)[0] if run_ids else "")
    try:
        log = assemble(samples_of(by_type), run_id=run_id, metadata=metadata, counts=counts, end=end)
    except (ValueError, IndexError, OverflowError) as exc:
        raise LogError(f"{name!r}: messages are inconsistent: {exc}") from exc
    return dataclasses.replace(log, truncated=True) if truncated and salvage else log
