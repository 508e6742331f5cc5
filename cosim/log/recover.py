"""Salvage an MCAP log whose writer was killed, or that was damaged (``cosim recover BROKEN.mcap FIXED.mcap``).

A writer killed with ``-9`` leaves a file without summary and footer, which the mcap
seeking reader refuses. This module reads the file record by record from the start and
copies the schemas, channels, metadata and the messages of every intact chunk into a new,
finished file. The chunk in progress at the kill is lost (<= 1 s of simulated samples
and <= 1 MiB with the recorder's defaults); a damaged chunk (a flipped byte: its
CRC or its compression fails) is skipped and named, with the log-time range it held, and
every chunk after it is kept. A record whose length itself is damaged ends the salvage
unless a later intact chunk is found by its framing.
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass
from typing import Any

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from cosim.errors import LogError
from cosim.log.writer import MAGIC


@dataclass(frozen=True)
class LostChunk:
    """A damaged chunk :func:`recover` skipped.

    Attributes
    ----------
    start_byte, end_byte : int
        Where its record lies in the input.
    start_ns, end_ns : int
        The log times of its first and last message [ns], from its header (-1 if the header
        itself is not plausible).
    reason : str
        What failed (CRC, decompression, a record inside).
    """

    start_byte: int
    end_byte: int
    start_ns: int
    end_ns: int
    reason: str

    def in_words(self) -> str:
        times = (f"messages logged at t = {self.start_ns * 1e-9:.6g}-{self.end_ns * 1e-9:.6g} s" if self.start_ns >= 0
                 else "messages of unknown log times")
        return f"{times} (bytes {self.start_byte}-{self.end_byte}: {self.reason})"


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` salvaged.

    Attributes
    ----------
    counts : dict of str to int
        Messages copied per topic.
    metadata : tuple of str
        Names of the metadata records copied.
    complete : bool
        True if the input was already a finished file (nothing was lost).
    stopped : str
        Why reading stopped: ``"footer"`` or the damage met (e.g. a truncated record).
    bytes_salvaged, bytes_total : int
        Bytes of the input up to the last complete record, and its size.
    lost : tuple of LostChunk
        The damaged chunks skipped, in file order.
    """

    counts: dict[str, int]
    metadata: tuple[str, ...]
    complete: bool
    stopped: str
    bytes_salvaged: int
    bytes_total: int
    lost: tuple[LostChunk, ...] = ()

    @property
    def messages(self) -> int:
        """Messages copied in all."""
        return sum(self.counts.values())


def recover(broken: str | os.PathLike[str], fixed: str | os.PathLike[str]) -> RecoveryReport:
    """Copy every complete record of ``broken`` into a finished MCAP file ``fixed``.

    Raises
    ------
    LogError
        ``broken`` is missing or not an MCAP file, or ``fixed`` is the same file or
        cannot be written.
    """
    src, dst = os.fspath(broken), os.fspath(fixed)
    try:
        with open(src, "rb") as file:
            data = file.read()
    except OSError as exc:
        raise LogError(f"cannot read {src!r}: {exc.strerror}") from exc
    if not data.startswith(MAGIC):
        raise LogError(f"{src!r} is not an MCAP file (it does not start with the MCAP magic bytes)")
    if os.path.exists(dst) and os.path.samefile(src, dst):
        raise LogError("FIXED must be a new file, not the broken one")

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    messages: list[Message] = []
    lost: list[LostChunk] = []
    salvaged, stopped, complete = len(MAGIC), "end of data", False
    position = len(MAGIC)
    while position < len(data):
        end = _record_end(data, position)
        if end is None:  # cut short (the writer was killed mid-record) or a damaged length
            found = _next_chunk(data, position + 1)
            if found is None:
                stopped = f"a record cut short or damaged at byte {position}"
                break
            lost.append(LostChunk(position, found, -1, -1, "damaged record framing"))
            position = found
            continue
        try:
            # Records inside a chunk are only yielded once the whole chunk was read, its CRC
            # checked and decompressed, so a damaged chunk contributes nothing.
            records = _parse(data[position:end])
        except Exception as exc:  # untrusted bytes: any damage of this record
            reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            if data[position] != Opcode.CHUNK:  # a damaged record between chunks (an index): on to the next chunk
                found = _next_chunk(data, end)
                if found is None:
                    stopped = f"{reason} at byte {position}"
                    break
                position = found
                continue
            lost.append(LostChunk(position, end, *_chunk_times(data, position), reason))
            position = end
            continue
        for record in records:
            if isinstance(record, Schema):
                schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                channels.setdefault(record.id, record)
            elif isinstance(record, Metadata):
                metadata.append(record)
            elif isinstance(record, Message):
                messages.append(record)
            elif isinstance(record, Footer):
                complete, stopped = not lost, "footer"
        salvaged = position = end
        if stopped == "footer":
            salvaged = len(data)
            break

    counts: dict[str, int] = {}
    try:
        parent = os.path.dirname(dst)
        if parent:
            os.makedirs(parent, exist_ok=True)
        with open(dst, "wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start()
            schema_ids = {
                sid: writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                for sid, s in schemas.items()
            }
            channel_ids = {}
            for cid, c in channels.items():
                channel_ids[cid] = writer.register_channel(
                    topic=c.topic, message_encoding=c.message_encoding,
                    schema_id=schema_ids.get(c.schema_id, 0), metadata=dict(c.metadata),
                )
                counts[c.topic] = 0
            for record in metadata:
                writer.add_metadata(record.name, dict(record.metadata))
            for m in messages:
                if m.channel_id not in channel_ids:
                    continue  # its channel record was lost: the message cannot be decoded
                writer.add_message(channel_ids[m.channel_id], log_time=m.log_time, data=m.data,
                                   publish_time=m.publish_time, sequence=m.sequence)
                counts[channels[m.channel_id].topic] += 1
            writer.finish()
    except OSError as exc:
        raise LogError(f"cannot write {dst!r}: {exc.strerror}") from exc
    return RecoveryReport(
        counts=counts,
        metadata=tuple(r.name for r in metadata),
        complete=complete,
        stopped=stopped,
        bytes_salvaged=min(salvaged, len(data)),
        bytes_total=len(data),
        lost=tuple(lost),
    )


#: Record header: opcode (1 byte) and length (uint64, little endian).
_HEADER = 9


def _record_end(data: bytes, position: int) -> int | None:
    """The end of the record at ``position``, or None if its header or body runs past the data."""
    if position + _HEADER > len(data):
        return None
    end = position + _HEADER + int.from_bytes(data[position + 1:position + _HEADER], "little")
    return end if end <= len(data) else None


def _parse(record: bytes) -> list[Any]:
    """The records in one top-level record's bytes (a chunk's inner records); raises on any damage."""
    records: list[Any] = []
    try:
        for item in StreamReader(io.BytesIO(record), skip_magic=True, validate_crcs=True).records:
            records.append(item)
    except EndOfFile:  # the reader wants a footer after the last record; this record alone has none
        if not records:
            raise
    return records


def _chunk_times(data: bytes, position: int) -> tuple[int, int]:
    """A chunk's message start and end times [ns] from its header; (-1, -1) if not plausible."""
    start = int.from_bytes(data[position + 9:position + 17], "little")
    end = int.from_bytes(data[position + 17:position + 25], "little")
    return (start, end) if start <= end else (-1, -1)


def _next_chunk(data: bytes, position: int) -> int | None:
    """The offset of the next intact chunk record at or after ``position``, found by its framing and CRC."""
    while True:
        position = data.find(bytes([Opcode.CHUNK]), position)
        if position < 0:
            return None
        end = _record_end(data, position)
        if end is not None:
            try:
                _parse(data[position:end])
                return position
            except Exception:  # not a chunk that starts here
                pass
        position += 1
