"""A node's log records, sent to the recorder in one message per batch of simulated time.

The critical path (plant state -> control -> next state) carries only what the next step
needs; everything the log wants (the state as received, the full control with its solver
counters and the horizon solution, packed as numbers: :func:`cosim.messages.control_sample`)
is kept as records and published as
:class:`cosim.messages.LogBatch` messages, one per :data:`BATCH_NS` of simulated time (0.1 s,
100 samples at Ts = 1 ms), or a few when its records exceed :data:`MAX_BATCH_BYTES` (zenoh's
low-latency transport does not fragment: a message must fit in one 64 KiB transport batch,
and a larger one closes the link) or take longer than :data:`MAX_BATCH_AGE_S` of wall time
to collect. A batch that ends an MCAP chunk (``[log] chunk_duration``, 1 s of simulated
time by default: 10 batches) says so (``chunk_end``), and the recorder writes the chunk
through. The recorder writes each record's bytes unchanged (a packed sample as the two
messages' bytes its encoders make), so the log is the same as if every message had travelled
alone, and the batches of one chunk become exactly one MCAP chunk.

Batches are shorter than chunks for the recorder's memory and the live view's lag at once:
a chunk costs the MCAP writer an index entry it holds until the end (~700 B: 68 B per sample
with 10 samples a chunk, 8 B with 100, measured), while a live viewer sees a sample only
when its batch comes.

In real time the batches are published from a thread of their own (``background``): a put
blocks while the recorder's link is full (congestion control BLOCK), and a recorder that
fell behind must not hold the controller's next sample; zenoh releases the GIL while a put
waits. The batch is encoded in the node's thread, right after the sample's command.

Loss bound: a node killed with ``-9`` takes the batch it is filling with it, at most one
batch of simulated time (and in real time the batches still queued for the thread); a node
that ends any other way sends them all, the last marked ``final``.
"""
from __future__ import annotations

import queue
import threading
import time

from cosim import messages
from cosim.errors import TransportError
from cosim.messages import Record
from cosim.service.cpus import helper_scheduling
from cosim.service.transport import Publisher

#: Records of one LogBatch at most [bytes]: its framing and zenoh's headers fit in 64 KiB.
MAX_BATCH_BYTES = 48 * 1024
#: A batch is sent once its first record is this old [s] of wall time, chunk complete or not:
#: on a slow run the recorder (and a live viewer) still hear from the controller, so their
#: silence timeout keeps its meaning.
MAX_BATCH_AGE_S = 0.25
#: Simulated time of one batch at most [ns] (shorter when the log's chunks are).
BATCH_NS = 100_000_000


class _Sender:
    """Publishes payloads in order from a thread of its own, started at the first payload (after
    the node's scheduling is set) and below the node's thread in priority
    (:func:`cosim.service.cpus.helper_scheduling`); a failed put is raised by the next
    :meth:`put` or by :meth:`close`."""

    def __init__(self, publisher: Publisher) -> None:
        self._publisher = publisher
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._error: TransportError | None = None
        self._thread = threading.Thread(target=self._run, name="cosim-logbatch", daemon=True)

    def _run(self) -> None:
        helper_scheduling()
        while (payload := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._publisher.put(payload)
                except TransportError as exc:
                    self._error = exc

    def put(self, payload: bytes) -> None:
        if self._error is not None:
            raise self._error
        if self._thread.ident is None:
            self._thread.start()
        self._queue.put(payload)

    def close(self) -> None:
        """Wait until every payload queued is published."""
        if self._thread.ident is not None:
            self._queue.put(None)
            self._thread.join()
        if self._error is not None:
            raise self._error


class LogBatcher:
    """Collect one node's log records and publish them a chunk at a time.

    Parameters
    ----------
    publisher : Publisher or None
        Of ``LogBatch``; None when the run has no recorder (nothing is kept).
    run_id, node : str
    chunk_ns : int
        Simulated time of one MCAP chunk [ns] (the log's chunk duration): the batch whose
        records end one says ``chunk_end``. A batch covers ``min(BATCH_NS, chunk_ns)``.
    background : bool
        Publish from a thread of its own (real time); :meth:`flush` with ``final`` waits
        until every batch is out.
    plans_unchecked : bool
        Say in every batch that its Control records without a margin leave their plan's check
        to the batch's readers (:mod:`cosim.service.plancheck`).
    """

    def __init__(self, publisher: Publisher | None, run_id: str, node: str, chunk_ns: int, *,
                 background: bool = False, plans_unchecked: bool = False) -> None:
        if chunk_ns <= 0:
            raise ValueError(f"chunk_ns must be positive, got {chunk_ns}")
        self._publisher = publisher
        self._sender = _Sender(publisher) if background and publisher is not None else None
        self._run_id, self._node, self._chunk_ns = run_id, node, int(chunk_ns)
        self.batch_ns = min(BATCH_NS, self._chunk_ns)  # simulated time of one batch at most [ns]
        self._plans_unchecked = plans_unchecked
        self.seq = 0
        self._final_sent = False
        self._reset()

    def _reset(self) -> None:
        self._records: list[Record] = []
        self._bytes = 0
        self._mark = 0  # self._bytes at the last send_if_due: the last sample's size is the difference
        self._solve_ns: list[int] = []
        self._fallbacks = 0
        self._misses = 0
        self._last_k = -1
        self._batch: int | None = None  # the batch of simulated time of the records kept
        self._chunk: int | None = None  # and their chunk
        self._opened = 0.0  # time.monotonic() of the batch's first record

    def _add(self, *records: Record) -> None:
        """Keep one sample's records (of one time), all in one batch."""
        t_ns = records[0].t_ns
        size = sum(len(r.payload) for r in records) + 16 * len(records)  # with each record's type, time, framing
        if self._batch is not None and t_ns // self.batch_ns > self._batch:
            self._publish(final=False, chunk_end=t_ns // self._chunk_ns > self._chunk)
        elif self._records and self._bytes + size > MAX_BATCH_BYTES:  # samples larger than send_if_due expects
            self._publish(final=False, chunk_end=False)
        if not self._records:
            self._opened = time.monotonic()
            self._batch, self._chunk = t_ns // self.batch_ns, t_ns // self._chunk_ns
        self._records.extend(records)
        self._bytes += size

    def state(self, t_ns: int, payload: bytes, k: int, deadline_miss: bool) -> None:
        """Keep a PlantState record (the bytes as received)."""
        if self._publisher is None:
            return
        self._add(Record("PlantState", t_ns, payload))
        self._last_k = max(self._last_k, k)
        self._misses += bool(deadline_miss)

    def control(self, t_ns: int, sample: bytes, solve_time_ns: int, fallback: bool,
                estimate: bytes | None = None) -> None:
        """Keep one sample's Control and HorizonSolution, packed (``sample``:
        :func:`cosim.messages.control_sample`), and its Estimate when the controller estimates."""
        if self._publisher is None:
            return
        if estimate is None:
            self._add(Record(messages.CONTROL_SAMPLE, t_ns, sample))
        else:
            self._add(Record(messages.CONTROL_SAMPLE, t_ns, sample), Record("Estimate", t_ns, estimate))
        self._solve_ns.append(solve_time_ns)
        self._fallbacks += bool(fallback)

    def send_if_due(self, next_t_ns: int) -> None:
        """Publish now, after a sample's command and off the next one's path, if it is time.

        It is when the next sample (at ``next_t_ns`` [ns]) starts a new batch (``chunk_end``
        if it starts a new chunk too), when the next two samples' records might not fit in
        this batch, or when the batch is :data:`MAX_BATCH_AGE_S` old.
        """
        if self._batch is None:
            return
        if next_t_ns // self.batch_ns > self._batch:
            self._publish(final=False, chunk_end=next_t_ns // self._chunk_ns > self._chunk)
        elif (self._bytes + 2 * (self._bytes - self._mark) > MAX_BATCH_BYTES
              or time.monotonic() - self._opened >= MAX_BATCH_AGE_S):
            self._publish(final=False, chunk_end=False)
        self._mark = self._bytes

    def flush(self, *, final: bool = False) -> None:
        """Publish the records kept so far (``final``: and say this node's stream is over, once
        every batch is out)."""
        if self._publisher is None or self._final_sent or not (self._records or final):
            return
        self._publish(final=final, chunk_end=True)
        if final and self._sender is not None:
            self._sender.close()

    def _publish(self, *, final: bool, chunk_end: bool) -> None:
        payload = messages.log_batch(
            self._run_id, self._node, self.seq, self._records, final=final, chunk_end=chunk_end,
            solve_time_ns=self._solve_ns, fallbacks=self._fallbacks, deadline_misses=self._misses,
            last_k=self._last_k, plans_unchecked=self._plans_unchecked,
        )
        (self._publisher if self._sender is None else self._sender).put(payload)
        self.seq += 1
        self._final_sent = final
        self._reset()
