"""A node's log records, sent to the recorder in one message per chunk of simulated time.

The critical path (plant state -> control -> next state) carries only what the next step
needs; everything the log wants (the state as received, the full control with its solver
counters, the horizon solution) is kept as serialized records and published as
:class:`cosim.messages.LogBatch` messages, one per MCAP chunk (0.1 s of simulated time by
default, 100 samples at Ts = 1 ms), or a few when the chunk's records exceed
:data:`MAX_BATCH_BYTES` (zenoh's low-latency transport does not fragment: a message must fit
in one 64 KiB transport batch, and a larger one closes the link). The recorder writes each
record's bytes unchanged, so the log is the same as if every message had travelled alone,
and each chunk of batches becomes exactly one MCAP chunk.

Loss bound: a node killed with ``-9`` takes the batch it is filling with it, at most one
chunk of simulated time; a node that ends any other way sends it, marked ``final``.
"""
from __future__ import annotations

from cosim import messages
from cosim.messages import Record
from cosim.service.transport import Publisher

#: Records of one LogBatch at most [bytes]: its framing and zenoh's headers fit in 64 KiB.
MAX_BATCH_BYTES = 48 * 1024


class LogBatcher:
    """Collect one node's log records and publish them a chunk at a time.

    Parameters
    ----------
    publisher : Publisher or None
        Of ``LogBatch``; None when the run has no recorder (nothing is kept).
    run_id, node : str
    chunk_ns : int
        Simulated time covered by one batch [ns] (the log's chunk duration).
    """

    def __init__(self, publisher: Publisher | None, run_id: str, node: str, chunk_ns: int) -> None:
        if chunk_ns <= 0:
            raise ValueError(f"chunk_ns must be positive, got {chunk_ns}")
        self._publisher = publisher
        self._run_id, self._node, self._chunk_ns = run_id, node, int(chunk_ns)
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
        self._chunk: int | None = None

    def _add(self, message_type: str, t_ns: int, payload: bytes) -> None:
        chunk = t_ns // self._chunk_ns
        if self._chunk is None:
            self._chunk = chunk
        elif chunk > self._chunk:
            self.flush()
            self._chunk = chunk
        elif self._bytes + len(payload) > MAX_BATCH_BYTES:  # samples larger than send_if_due expects
            self._publish(final=False, chunk_end=False)
            self._chunk = chunk
        self._records.append(Record(message_type, t_ns, payload))
        self._bytes += len(payload) + 16  # the record's type, time and framing

    def state(self, t_ns: int, payload: bytes, k: int, deadline_miss: bool) -> None:
        """Keep a PlantState record (the bytes as received)."""
        if self._publisher is None:
            return
        self._add("PlantState", t_ns, payload)
        self._last_k = max(self._last_k, k)
        self._misses += bool(deadline_miss)

    def control(self, t_ns: int, control: bytes, horizon: bytes, solve_time_ns: int, fallback: bool) -> None:
        """Keep the Control and HorizonSolution records of one sample."""
        if self._publisher is None:
            return
        self._add("Control", t_ns, control)
        self._add("HorizonSolution", t_ns, horizon)
        self._solve_ns.append(solve_time_ns)
        self._fallbacks += bool(fallback)

    def record(self, message_type: str, t_ns: int, payload: bytes) -> None:
        """Keep one more record of a sample (e.g. an ``Estimate``), before its :meth:`control`."""
        if self._publisher is None:
            return
        self._add(message_type, t_ns, payload)

    def send_if_due(self, next_t_ns: int) -> None:
        """Publish now, after a sample's command and off the next one's path, if it is time.

        It is when the next sample (at ``next_t_ns`` [ns]) starts a new chunk, or when the
        next two samples' records might not fit in this batch.
        """
        if self._chunk is None:
            return
        if next_t_ns // self._chunk_ns > self._chunk:
            self.flush()
        elif self._bytes + 2 * (self._bytes - self._mark) > MAX_BATCH_BYTES:
            self._publish(final=False, chunk_end=False)
        self._mark = self._bytes

    def flush(self, *, final: bool = False) -> None:
        """Publish the records kept so far (``final``: and say this node's stream is over)."""
        if self._publisher is None or self._final_sent or not (self._records or final):
            return
        self._publish(final=final, chunk_end=True)

    def _publish(self, *, final: bool, chunk_end: bool) -> None:
        self._publisher.put(messages.log_batch(
            self._run_id, self._node, self.seq, self._records, final=final, chunk_end=chunk_end,
            solve_time_ns=self._solve_ns, fallbacks=self._fallbacks, deadline_misses=self._misses,
            last_k=self._last_k,
        ))
        self.seq += 1
        self._final_sent = final
        self._reset()
