"""The recorder node: writes the run's log records to the MCAP log, bytes as received.

It subscribes to the run's log batches (:mod:`cosim.service.logbatch`) and end-of-run
messages only, so it is on no critical path: the plant and the controller do not send it
their per-sample messages. The batches of one chunk of simulated time (``[log]
chunk_duration``, 1 s by default) become one MCAP chunk, closed and pushed to the OS with
the chunk's last batch, so chunks never overlap in time and a recorder killed with ``-9``
loses only the chunk it was writing. After the run's end (an
end-of-run, or a node that vanished) it logs until every other node's stream is over (its
final batch or end-of-run, or its liveliness gone) and then drains what is pending, so no
record sent before the end is lost; the end-of-run messages are written last. Optional
progress reports feed ``cosim run``'s progress bar.

The controller leaves the fine-grid check of its plans to the recorder (``plans_unchecked``
batches, :mod:`cosim.service.plancheck`): the recorder builds the same controller before the
start barrier and gives each such Control its margin before writing it, so the log holds the
bytes the controller would have sent.
"""
from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cosim import messages
from cosim.errors import CosimError, MessageError, PeerLostError, TransportError
from cosim.log.writer import LogWriter, run_metadata
from cosim.service.nodes import common
from cosim.service.nodes.common import NodeConfig, NodeResult
from cosim.service.plancheck import PlanChecker

NAME = "recorder"
#: The recorder is off the critical path: it sleeps this long when nothing is pending [s],
#: then drains everything that came meanwhile. A batch comes every 0.1 s of simulated time
#: at most (or 0.25 s of wall time), so a longer sleep costs no latency that matters, only wake-ups.
POLL_S = 0.01
#: What the recorder subscribes to.
SUBSCRIBE = ("LogBatch", "EndOfRun")


def log_path(config: NodeConfig) -> Path:
    """The MCAP file of the run: ``[log] path`` (``--log``), else ``<dir>/<run_id>.mcap``."""
    log = config.scenario.log
    return Path(log.path) if log.path is not None else Path(log.dir) / f"{config.run_id}.mcap"


class _Stats:
    """What the recorder has seen, for the progress line and the end check."""

    def __init__(self) -> None:
        self.counts = dict.fromkeys(messages.LOGGED, 0)
        self.batches = 0
        self.rejected = 0
        self.last_k = -1
        self.solve_ns: deque[int] = deque(maxlen=5000)  # recent samples: memory stays flat
        self.solve_max_ns = 0
        self.misses = 0
        self.fallbacks = 0
        self.cpu = (0.0, 0.0)

    def add_batch(self, batch, records) -> None:
        """Count a batch's records and take its solver and deadline counters."""
        self.batches += 1
        for message_type, n in Counter(r.message_type for r in records).items():
            self.counts[message_type] += n
        self.last_k = max(self.last_k, batch.last_k)
        self.solve_ns.extend(batch.solve_time_ns)
        self.solve_max_ns = max(self.solve_max_ns, max(batch.solve_time_ns, default=0))
        self.fallbacks += batch.fallbacks
        self.misses += batch.deadline_misses

    def progress(self, Ts: float, wall_s: float) -> dict[str, float]:
        solve = np.asarray(self.solve_ns, dtype=float) * 1e-3
        return {
            "k": self.last_k,
            "t": max(self.last_k, 0) * Ts,
            "samples_per_s": self.counts["Control"] / wall_s if wall_s > 0 else 0.0,
            "solve_p50_us": float(np.median(solve)) if solve.size else 0.0,
            "solve_max_us": self.solve_max_ns * 1e-3,
            "deadline_misses": self.misses,
            "fallbacks": self.fallbacks,
        }


def run(config: NodeConfig, progress: Callable[[dict[str, float]], None] | None = None) -> NodeResult:
    """Record the run until its end; never raises for run failures.

    Parameters
    ----------
    config : NodeConfig
    progress : callable, optional
        Called every 0.25 s and at the end with the progress so far (:meth:`_Stats.progress`:
        ``k``, ``t``, ``samples_per_s``, solve times, deadline misses, fallbacks).

    Returns
    -------
    NodeResult
        ``samples`` is the number of ``PlantState`` messages logged, ``log`` the file;
        ``extra`` holds the count per message type and the recorder's CPU time.
    """
    scenario = config.scenario
    checker = PlanChecker.of(scenario)  # the controller's compile may still run: built before the file opens
    path = log_path(config)
    writer = LogWriter(
        path, config.run_id,
        metadata=run_metadata(scenario, scenario.mode),
        scenario_toml=scenario.source_text, scenario_resolved=scenario.resolved(),
        **_chunking(config),
    )
    node = _Recorder(config, writer, progress, checker)
    try:
        return common.node_life(node)
    except KeyboardInterrupt:  # before the loop: at the start barrier
        ending = common.Ending("interrupted", "interrupted")
    except TransportError as exc:
        ending = common.Ending(common.transport_code(exc), str(exc).removeprefix(f"{NAME}: "))
    except (CosimError, OSError) as exc:
        ending = common.Ending("log_failed", str(exc))
    return node.result(node.end(None, ending), time.monotonic() - node.start)


class _Recorder(common.NodeLoop):
    """The recorder node in its life (:func:`common.node_life`): the writer, what it has seen, and
    the file finished at the end. It is on no critical path: it does not settle."""

    name = NAME
    subscribe = SUBSCRIBE
    settles = False

    def __init__(self, config: NodeConfig, writer: LogWriter,
                 progress: Callable[[dict[str, float]], None] | None, checker: PlanChecker | None) -> None:
        super().__init__(config)
        self.writer = writer
        self.checker = checker
        self.stats = _Stats()
        self.progress = progress
        self.start = time.monotonic()
        self.recorded = False  # the loop came to its end (not an exception)

    def loop(self, session, realtime_class: bool) -> common.Ending:
        self.start = time.monotonic()
        cpu0, main0 = time.process_time(), time.thread_time()
        code, reason, origin = _record(self.config, session, self.writer, self.stats, self.progress, self.start,
                                       self.checker)
        self.stats.cpu = (time.process_time() - cpu0, time.thread_time() - main0)
        self.recorded = True
        return common.Ending(code, reason, origin)

    def failed(self, exc: Exception) -> common.Ending | None:
        return common.Ending("log_failed", str(exc)) if isinstance(exc, (CosimError, OSError)) else None

    def end(self, session, ending: common.Ending) -> common.Ending:
        # The file is complete before the token goes: the others wait for that.
        try:
            self.writer.finish()
        except (CosimError, OSError) as exc:
            if self.recorded:
                return common.Ending("log_failed", str(exc))
            return common.Ending("log_failed", f"{ending.reason}; the log could not be finished: {exc}")
        return ending

    def result(self, ending: common.Ending, wall_s: float) -> NodeResult:
        stats = self.stats
        if self.progress:
            self.progress(stats.progress(self.config.scenario.Ts, wall_s))
        extra = {f"messages_{name}": float(n) for name, n in stats.counts.items()} | {"batches": float(stats.batches)}
        extra |= {"cpu_s": stats.cpu[0], "main_thread_cpu_s": stats.cpu[1]}
        return NodeResult(
            NAME, ending.ok, ending.code, ending.reason, stats.counts["PlantState"], origin=ending.origin,
            log=str(self.writer.path), rejected=stats.rejected, deadline_misses=stats.misses, wall_s=wall_s,
            extra=extra,
        )

def _chunking(config: NodeConfig) -> dict[str, int]:
    log = config.scenario.log
    if log.chunk_size is not None:
        # Chunks by size only: a bucket of simulated time longer than any run.
        return {"chunk_bytes": int(log.chunk_size), "chunk_duration_ns": 1 << 62}
    return {"chunk_duration_ns": max(1, int(round(log.chunk_duration * 1e9)))}


def _record(config: NodeConfig, session, writer: LogWriter, stats: _Stats,
            progress: Callable[[dict[str, float]], None] | None, start: float,
            checker: PlanChecker | None) -> tuple[str, str, str]:
    """Log records until the end; (end code, reason, origin node).

    The Controls of a ``plans_unchecked`` batch get their margins from ``checker`` first.

    After an end-of-run or a lost peer the recorder keeps logging until every other node's
    stream is over - it sent its final batch or an end-of-run, or its liveliness is gone -
    or, on a completed run, until every announced sample is in. zenoh keeps each link in
    order and fills the receive queues before it reports an end or a loss, so what is
    pending then is drained before the file is finished: nothing sent is still in flight.
    """
    # Twice the nodes' own wait: a node that gives up after timeout_s still gets its end-of-run logged.
    run_id, Ts, timeout = config.run_id, config.scenario.Ts, 2.0 * config.scenario.transport.timeout_s
    by_chunk = config.scenario.log.chunk_size is None
    others = {p for p in config.peers if p != NAME}
    ended: set[str] = set()  # nodes whose stream is over (final batch or end-of-run)
    ends: list = []  # the end-of-run messages, logged after every record
    state = {"last_t_ns": 0}
    next_progress = start
    end = None
    lost = ""
    give_up = None  # once the run is over: the latest moment to stop waiting for stragglers

    def over() -> bool:
        if end is not None and end.ok and _complete(stats, end, config.scenario.mode == "realtime"):
            return True
        return not (others - ended) & session.alive()

    def handle(received) -> None:
        nonlocal end, give_up
        try:
            if received.message_type == "LogBatch":
                batch, records = messages.decode_batch(received.payload, run_id=run_id)
            elif received.message_type == "EndOfRun":
                message = messages.decode("EndOfRun", received.payload, run_id=run_id)
            else:
                raise MessageError("a key of this run that is no message the recorder takes")
        except MessageError:
            stats.rejected += 1
            return
        if received.message_type == "LogBatch" and batch.plans_unchecked and checker is not None:
            records = checker.complete(records)
        if received.message_type == "EndOfRun":
            ends.append(received.payload)
            ended.add(message.node)
            if end is None or messages.end_precedence(message) > messages.end_precedence(end):
                end = message
            give_up = give_up or time.monotonic() + timeout
            return
        for record in records:
            writer.write(record.message_type, record.t_ns, record.payload)
        if by_chunk and batch.chunk_end and not batch.final:
            writer.end_chunk()  # the chunk's last batch: written through now
        if records:
            state["last_t_ns"] = max(state["last_t_ns"], records[-1].t_ns)
        stats.add_batch(batch, records)
        if batch.final:
            ended.add(batch.node)

    while True:
        if give_up is not None and (over() or time.monotonic() >= give_up):
            while (pending := session.receive(0.0, check_peers=False)) is not None:
                handle(pending)
            break
        try:
            received = session.receive(
                POLL_S if give_up is not None else timeout, check_peers=not lost, spin_s=0.0, sleep_s=POLL_S
            )
        except PeerLostError as exc:
            lost = str(exc).removeprefix(f"{NAME}: ")
            give_up = give_up or time.monotonic() + timeout
            continue
        if progress and time.monotonic() >= next_progress:
            progress(stats.progress(Ts, time.monotonic() - start))
            next_progress = time.monotonic() + 0.25
        if received is None:
            if give_up is None:
                return "timeout", f"no message of run {run_id} for {timeout:g} s", ""
            continue
        handle(received)
    for payload in ends:
        writer.write("EndOfRun", state["last_t_ns"], payload)
        stats.counts["EndOfRun"] += 1
    if end is not None and end.ok and end.node == "plant":
        if not _complete(stats, end, config.scenario.mode == "realtime"):
            return "log_incomplete", f"the run ended but samples are missing from the log: {stats.counts}", ""
        return "completed", f"completed {end.samples} samples", ""
    if end is not None:
        return "ended_by_peer", end.reason, end.node or "unknown"
    return "peer_lost", lost, ""


def _complete(stats: _Stats, end, realtime: bool) -> bool:
    """True once every sample the plant's end-of-run announces is logged.

    In real time the controller may skip a state (a newer one had come): every state is then
    logged, and every control with its horizon, but not a control for every state.
    """
    n = stats.counts
    if realtime:
        return n["PlantState"] >= end.samples + 1 and n["HorizonSolution"] >= n["Control"]
    return n["PlantState"] >= end.samples + 1 and n["Control"] >= end.samples and n["HorizonSolution"] >= end.samples


def enter_process() -> None:
    """Make this process the recorder node's (``cosim record``, or forked by ``cosim run``):
    SIGTERM ends it as Ctrl-C does, with the file finished."""
    common.stop_on_sigterm()
