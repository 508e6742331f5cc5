"""Salvage an MCAP log whose writer was killed (``cosim recover BROKEN.mcap FIXED.mcap``).

A writer killed with ``-9`` leaves a file without summary and footer, which the mcap
seeking reader refuses. A stream reader still reads every complete record from the
start; this module copies the schemas, channels, metadata and the messages of every
complete chunk into a new, finished file. The chunk in progress at the kill is lost
(<= 0.1 s of simulated samples with :class:`cosim.log.writer.LogWriter`'s defaults).
"""
from __future__ import annotations

import argparse
import io
import os
from dataclasses import dataclass

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from cosim.errors import LogError
from cosim.log.writer import MAGIC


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
    """

    counts: dict[str, int]
    metadata: tuple[str, ...]
    complete: bool
    stopped: str
    bytes_salvaged: int
    bytes_total: int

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

    stream = io.BytesIO(data)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    messages: list[Message] = []
    salvaged = len(MAGIC)
    stopped = "end of data"
    complete = False
    # Records inside a chunk are only yielded once the whole chunk was read and
    # decompressed, so a torn chunk at the end contributes nothing.
    reader = StreamReader(stream, validate_crcs=True)
    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            break
        except Exception as exc:  # any damage ends the salvage; everything before it is kept
            stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            break
        salvaged = stream.tell()
        if isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Metadata):
            metadata.append(record)
        elif isinstance(record, Message):
            messages.append(record)
        elif isinstance(record, Footer):
            complete, stopped, salvaged = True, "footer", len(data)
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
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim recover``."""
    parser.add_argument("broken", metavar="BROKEN.mcap", help="log whose writer was killed")
    parser.add_argument("fixed", metavar="FIXED.mcap", help="new, finished log to write")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim recover``."""
    report = recover(args.broken, args.fixed)
    if report.complete:
        print(f"{args.broken} was complete; copied it to {args.fixed}")
    else:
        lost = report.bytes_total - report.bytes_salvaged
        print(f"read {args.broken} up to byte {report.bytes_salvaged} of {report.bytes_total} "
              f"({lost} bytes lost; stopped at: {report.stopped})")
    for topic, count in report.counts.items():
        print(f"  {topic}: {count} messages")
    print(f"  metadata: {', '.join(report.metadata) or 'none'}")
    print(f"wrote {args.fixed}")
    return 0
