"""The live viewer node (``cosim view``): follows a run on the bus and streams it to Rerun.

One more subscriber on ``cosim/<run>/**``: it publishes nothing, is no peer of the run's
nodes (they never wait for it, and its loss - ``kill -9`` included - ends nothing) and
joins or leaves at any time. Only when the run's nodes are started with
``--wait-for-viewer`` (``cosim run --view --from-start``) does their start barrier also wait
for its liveliness token, so it sees sample 0; the viewer declares it once it has the run's
description (the scenario, whose constraint disks it draws). It runs off the run's loop
(:func:`cosim.view.sinks.off_the_loop`: nice +10, the recorder's CPU).

Each loop drains what zenoh received (decoded by :mod:`cosim.messages` in :func:`take`),
and every :data:`FLUSH_S` of wall time releases the samples whose messages are all in and
sends them as one batch of columns (:class:`cosim.view.series.RunSeries`, the code
``cosim replay`` uses). The controller leaves its plans' fine-grid check to its log's
readers (:mod:`cosim.service.plancheck`): once the run's description is in, the viewer builds
the same controller and gives each released Control its margin, as the recorder does. When Rerun cannot keep up - a batch takes more than half the
interval, even at the longest interval - the viewer shows only every 2nd, 4th, ... sample
and says so in the viewer; it never makes the
run wait (it holds the messages, not the publishers).
"""
from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from controller.errors import ControllerError
from cosim import messages
from cosim.errors import CosimError, MessageError, TransportError
from cosim.log.reader import RunLog, from_messages
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD
from cosim.scenario import TransportConfig
from cosim.scenario.load import scenario_from_mapping
from cosim.service.plancheck import PlanChecker
from cosim.service.transport import NodeSession, Received, refusals
from cosim.view.blueprint import VIEWER_NOTES, blueprint
from cosim.view.components import component_states
from cosim.view.series import PALETTE, TIMELINE, RunSeries, new_recording, rows
from cosim.view.sinks import Sinks, interrupt_flag

NAME = "viewer"
#: What the viewer subscribes to under ``cosim/<run>/`` (message types of
#: :data:`cosim.messages.TOPICS`): the log's records - the controller's batches of them and
#: the end-of-run where the run batches them (then the lockstep pair sends the viewer
#: nothing per sample), else every key of the run.
SUBSCRIBE = ("LogBatch", "EndOfRun") if "LogBatch" in messages.TOPICS else ("**",)
#: The per-sample message types a row is made of (a row is released once each is in) ...
ROW_TYPES = ("PlantState", "Control", "HorizonSolution")
#: ... and those it has when the controller estimates the state (they come with its Control).
OPTIONAL_TYPES = ("Estimate",)
#: Wall time between two batches sent to Rerun [s] ...
FLUSH_S = 0.04
#: ... and the longest it grows to when Rerun is slow, before the viewer thins out [s].
MAX_FLUSH_S = 0.16
#: The coarsest thinning: every this many samples.
MAX_EVERY = 64
#: The statics that grow with the run (histogram, reference path) are re-sent this often [s].
SUMMARY_S = 1.0
#: The run's description is asked for again this often until a node answers [s] ...
ASK_EVERY_S = 0.2
#: ... and the rows wait for it at most this long after the first sample, the viewer's
#: liveliness token (which nodes started with ``--wait-for-viewer`` await) this long after
#: the first node is seen [s].
INFO_WAIT_S = 3.0
#: A viewer that sees nodes of the run but not the controller (whose batches it shows) says so
#: after this long [s]: zenoh's gossip was seen not to link a late peer on a loaded machine.
UNLINKED_HINT_S = 10.0
#: A viewer that sees no node of the run this long asks its endpoints why (wrong password,
#: untrusted certificate, another run: :mod:`cosim.service.transport.refusal`), then again this
#: often while nothing listens there yet [s].
REFUSAL_CHECK_S, REFUSAL_RECHECK_S = 0.5, 5.0


@dataclass
class ViewerResult:
    """What the viewer showed.

    Attributes
    ----------
    run_id : str
    samples : int
        Rows sent to Rerun.
    first_k, last_k : int
        The first and last sample sent (-1: none).
    every : int
        The thinning at the end (1: every sample).
    thinned : int
        Samples left out because Rerun could not keep up.
    lag_median_s, lag_max_s : float
        Wall time from the plant publishing a sample to its batch going to Rerun [s]
        (clocks of two hosts differ by their offset).
    ended : str
        Why the viewer stopped: ``"run_ended"``, ``"nodes_gone"``, ``"detached"`` (Ctrl-C).
    urls : dict of str to str
    """

    run_id: str
    samples: int = 0
    first_k: int = -1
    last_k: int = -1
    every: int = 1
    thinned: int = 0
    lag_median_s: float = float("nan")
    lag_max_s: float = float("nan")
    ended: str = ""
    rejected: int = 0
    urls: dict[str, str] = field(default_factory=dict)


class _Pending:
    """Decoded messages of the run by type and sample k, released in sample order."""

    def __init__(self) -> None:
        self.by_type: dict[str, dict[int, Any]] = {t: {} for t in (*ROW_TYPES, *OPTIONAL_TYPES)}
        self.first: dict[str, int] = {}  # the first k seen of each type
        self.top: dict[str, int] = {}  # the newest k seen of each type (each stream is in order)
        self.ends: list[Any] = []
        self.rejected = 0
        self.next_k: int | None = None

    @property
    def end(self) -> Any:
        """The end-of-run that names the run's end, if one came."""
        return max(self.ends, key=messages.end_precedence) if self.ends else None

    def release(self, final: bool) -> dict[str, dict[int, Any]]:
        """The rows whose messages are all in (``final``: every row held) by type, removed from here."""
        if len([t for t in ROW_TYPES if t in self.first]) < len(ROW_TYPES) and not final:
            return {}
        if self.next_k is None:
            # Attached mid-run: rows start where every stream is seen.
            self.next_k = max((self.first[t] for t in ROW_TYPES if t in self.first), default=0)
        tops = [self.top[t] for t in ROW_TYPES if t in self.top]
        last = max(self.top.values(), default=-1) if final else min(tops)
        out = {}
        for t, held in self.by_type.items():
            out[t] = {k: held.pop(k) for k in sorted(held) if self.next_k <= k <= last}
            for k in [k for k in held if k < self.next_k]:
                del held[k]
        self.next_k = max(self.next_k, last + 1)
        return out


def take(pending: _Pending, received: Received, run_id: str) -> None:
    """The adapter from the bus: one received sample into ``pending``, decoded by :mod:`cosim.messages`.

    A ``LogBatch`` (where the run batches its log records, as for the recorder) gives every
    record it carries, a row message or end-of-run itself; row messages are kept by ``k``,
    end-of-run messages in a list; anything else (or undecodable) is counted as rejected.
    """
    kind = received.message_type
    try:
        if kind == "LogBatch":
            found = [(r.message_type, r.decode()) for r in messages.decode_batch(received.payload, run_id=run_id)[1]]
        elif kind in (*ROW_TYPES, *OPTIONAL_TYPES, "EndOfRun"):
            found = [(kind, messages.decode(kind, received.payload, run_id=run_id))]
        else:
            found = []
    except MessageError:
        found = []
    if not found:
        pending.rejected += 1
    for kind, message in found:
        if kind == "EndOfRun":
            pending.ends.append(message)
        elif kind in pending.by_type:
            k = int(message.k)
            pending.by_type[kind][k] = message
            pending.first.setdefault(kind, k)
            pending.top[kind] = max(pending.top.get(kind, -1), k)


class _Stream:
    """The recording and the thinning: batches of rows to Rerun, every k-th when it lags."""

    def __init__(self, rec: rr.RecordingStream, run_id: str, result: ViewerResult, thin: bool) -> None:
        self.rec, self.run_id, self.result, self.thin = rec, run_id, result, thin
        self.series = RunSeries(rec, run_id, PALETTE[0])
        self.every = 1
        self.interval = FLUSH_S
        self.calm_since = time.monotonic()
        self.slow_before = False  # whether the last batch took over half the interval
        self.lags: list[np.ndarray] = []
        self.next_summary = time.monotonic() + SUMMARY_S
        self.components: list[str] = []  # of a system plant, once laid out

    def send(self, run: RunLog, final: bool) -> None:
        if run.samples == 0:
            return
        self._lay_out_components(run)
        run = run.by_row()  # thinned by k below: every array one row per sample
        keep = run.k % self.every == 0
        if final:
            keep[-1] = True  # the last state of the run is always shown
        shown = rows(run, keep) if not keep.all() else run
        self.result.thinned += int(run.samples - shown.samples)
        start = time.monotonic()
        self.series.send(shown)
        now_ns = time.time_ns()
        published = shown.wall_time_ns[shown.wall_time_ns > 0]
        lag = (now_ns - published) * 1e-9
        self.lags.append(lag)
        self.result.samples += shown.samples
        if self.result.first_k < 0:
            self.result.first_k = int(shown.k[0])
        self.result.last_k = int(shown.k[-1])
        # The rows' cost alone decides the pace: the statics below grow with the run (4-21 ms
        # a second into a 20 s run, measured) and would double the interval, and the lag, for one batch.
        self._adapt(time.monotonic() - start, run)
        if time.monotonic() >= self.next_summary:
            self.series.send_summary()
            self.next_summary = time.monotonic() + SUMMARY_S

    def _lay_out_components(self, run: RunLog) -> None:
        """The layout again with a view per component, once the rows show a system plant (the layout
        is attached before the run's scenario is known)."""
        if self.components:
            return
        self.components = list(component_states(run))
        if self.components:
            self.rec.send_blueprint(blueprint([self.run_id], components=self.components))

    def _adapt(self, took_s: float, run: RunLog) -> None:
        """Keep Rerun's share of the viewer's time under a half.

        A batch costs mostly per entity, not per row (``send_columns`` per entity), so two
        batches in a row that take more than half the interval first double the interval (up
        to :data:`MAX_FLUSH_S`), then halve the rows shown (every 2nd, 4th, ... sample, up to
        :data:`MAX_EVERY`) - unless only a file is written, which gets every sample; after 2 s
        of batches under a quarter of the interval it steps back. One slow batch alone changes
        nothing: a doubled interval doubles the lag (measured, 20 s runs: one 23 ms batch held
        the interval at 80 ms for the rest of the run, lag max 268 ms; 98-154 ms without).
        """
        now = time.monotonic()
        slow = took_s > self.interval / 2
        twice, self.slow_before = slow and self.slow_before, slow
        if slow:
            self.calm_since = now
        if twice:
            if self.interval < MAX_FLUSH_S:
                self.interval = min(MAX_FLUSH_S, 2 * self.interval)
            elif self.thin and self.every < MAX_EVERY:
                self.every *= 2
                self.note(run, f"Rerun cannot keep up (a batch took {took_s * 1e3:.0f} ms): "
                               f"showing every {self.every}th sample", "WARN")
        elif took_s < self.interval / 4 and now - self.calm_since > 2.0:
            self.calm_since = now
            if self.every > 1:
                self.every //= 2
                self.note(run, "keeping up again: showing every sample" if self.every == 1 else
                          f"showing every {self.every}th sample", "INFO")
            elif self.interval > FLUSH_S:
                self.interval = max(FLUSH_S, self.interval / 2)
        self.result.every = self.every

    def note(self, run: RunLog, text: str, level: str) -> None:
        """A line in the viewer's notes (the status panel), at the newest sample of ``run``."""
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(run.t_ns[-1]), "ns"))
        self.rec.set_time("sample", sequence=int(run.k[-1]))
        self.rec.log(VIEWER_NOTES, rr.TextLog(text, level=level))

    def finish(self) -> None:
        self.series.send_summary()
        self.series.send_Ts()
        lags = np.concatenate(self.lags) if self.lags else np.empty(0)
        if lags.size:
            self.result.lag_median_s, self.result.lag_max_s = float(np.median(lags)), float(lags.max())
        self.rec.flush()


def follow(run_id: str, *, connect: tuple[str, ...] = (), listen: tuple[str, ...] = (),
           transport: TransportConfig | None = None, sinks: Sinks, from_start: bool = False,
           timeout_s: float = 30.0, progress=None) -> ViewerResult:
    """Follow run ``run_id`` on the bus into ``sinks`` until the run ends, its nodes go, or Ctrl-C.

    Parameters
    ----------
    run_id : str
    connect, listen : tuple of str
        zenoh endpoints: the controller's (it publishes the log batches shown), best every
        node's. With one node's, zenoh's gossip finds the others, but was seen not to link
        a late peer on a loaded machine; the viewer then says so after
        :data:`UNLINKED_HINT_S`.
    transport : TransportConfig, optional
        Timeouts, TLS and user/password of the run's ``[transport]`` (default: plain TCP).
    sinks : Sinks
        Where the recording goes.
    from_start : bool
        Say so if the first sample seen is not 0 (the nodes must be started with
        ``--wait-for-viewer`` for that to be guaranteed).
    timeout_s : float
        How long to wait for the run's first message [s]; also how long a viewer that got
        messages but sees no node of the run alive waits in silence before it stops.
    progress : callable, optional
        Called with each line the viewer has to say (default: print to stderr).

    Raises
    ------
    TransportError
        No message of the run came within ``timeout_s``, or an endpoint refuses the viewer
        (wrong user or password, untrusted certificate, another run on it: said within about
        :data:`REFUSAL_CHECK_S` plus a probe).
    """
    say = progress or (lambda line: print(line, file=sys.stderr, flush=True))
    result = ViewerResult(run_id, urls=dict(sinks.urls))
    rec = new_recording(f"live-{run_id}-{time.time_ns()}")
    sinks.attach(rec, blueprint([run_id]))
    rec.send_recording_name(f"{run_id} (live)")
    pending = _Pending()
    stream = _Stream(rec, run_id, result, thin=sinks.watched)
    metadata: dict[str, dict[str, str]] | None = None
    checker: PlanChecker | None = None
    transport = transport or TransportConfig()
    with NodeSession(run_id, NAME, transport, listen, connect, peers=(), subscribe=SUBSCRIBE) as session:
        request = session.ask_info(1.0)
        next_ask = time.monotonic() + ASK_EVERY_S
        started = time.monotonic()
        first_sample_at: float | None = None
        first_node_at: float | None = None
        seen_nodes: set[str] = set()
        next_flush = time.monotonic() + FLUSH_S
        interrupted = interrupt_flag()
        hinted = False
        next_probe = started + REFUSAL_CHECK_S
        done = ""
        last_heard = started
        while not done:
            drain_until = time.monotonic() + stream.interval / 2
            received = session.receive(0.001, check_peers=False, spin_s=0.0, sleep_s=0.001)
            if received is not None:
                last_heard = time.monotonic()
            while received is not None:
                take(pending, received, run_id)
                if time.monotonic() >= drain_until:
                    break
                received = session.receive(0.0, check_peers=False)
            if pending.top and first_sample_at is None:
                first_sample_at = time.monotonic()
            if metadata is None:
                answer = request.poll()
                if answer is not None:
                    metadata = _records(answer)
                    _describe(rec, run_id, metadata)
                    checker = _plan_checker(metadata, say)
                elif request.expired and time.monotonic() >= next_ask:
                    request = session.ask_info(1.0)
                    next_ask = time.monotonic() + ASK_EVERY_S
            alive = session.alive() & {"plant", "controller", "recorder"}
            seen_nodes |= alive
            if seen_nodes and first_node_at is None:
                first_node_at = time.monotonic()
            if not session.announced and (metadata is not None or (
                    first_node_at is not None and time.monotonic() - first_node_at >= INFO_WAIT_S)):
                # Nodes started with --wait-for-viewer start on this token: holding it until the
                # description is in keeps a run shorter than a round of asking from ending unstyled.
                session.announce()
            done = _over(pending, alive, seen_nodes, interrupted)
            if not done and pending.top and not alive and time.monotonic() - last_heard > timeout_s:
                # Messages came but no node's token ever did (or it went unseen): silence ends it.
                done = "run_ended" if pending.end is not None else "nodes_gone"
            if not done and not pending.top and not seen_nodes and time.monotonic() - started > timeout_s:
                raise TransportError(f"viewer: no node of run {run_id} seen within {timeout_s:g} s; check the run "
                                     "id and --connect (an endpoint of one of the run's nodes)")
            if not done and not pending.top and not seen_nodes and time.monotonic() >= next_probe:
                absent = _refused(run_id, connect or transport.connect, transport)
                if absent and next_probe == started + REFUSAL_CHECK_S:
                    say(f"viewer: {absent}; waiting up to {timeout_s:g} s for run {run_id}")
                next_probe = time.monotonic() + REFUSAL_RECHECK_S
            if (not done and not hinted and seen_nodes and "controller" not in seen_nodes and not pending.top
                    and time.monotonic() - started > UNLINKED_HINT_S):
                hinted = True
                nodes = " and ".join(sorted(seen_nodes)) + (" nodes" if len(seen_nodes) > 1 else " node")
                say(f"viewer: linked to the {nodes} of run {run_id} but not to its controller, whose log "
                    "batches it shows; give the controller's endpoint with --connect")
            waiting_info = metadata is None and (first_sample_at is None
                                                 or time.monotonic() - first_sample_at < INFO_WAIT_S)
            if (done or time.monotonic() >= next_flush) and not (waiting_info and not done):
                final = bool(done)
                while final and done != "detached" and (received := session.receive(0.0, check_peers=False)):
                    take(pending, received, run_id)
                if done == "nodes_gone" and pending.end is not None:
                    done = "run_ended"  # its end-of-run was still queued when the nodes left
                batch = from_messages(_checked(pending.release(final), checker), run_id, metadata or {})
                if from_start and result.first_k < 0 and batch.samples and batch.k[0] != 0:
                    say(f"viewer: the run was already at sample {batch.k[0]} when the viewer joined; start the "
                        "nodes with --wait-for-viewer to see it from sample 0")
                stream.send(batch, final)
                if batch.samples and result.samples == batch.samples:
                    say(f"viewer: showing run {run_id} from sample {batch.k[0]}")
                next_flush = time.monotonic() + stream.interval
        stream.finish()
    result.ended, result.rejected = done, pending.rejected
    return result


def _refused(run_id: str, connect: tuple[str, ...], transport: TransportConfig) -> str:
    """Raise :class:`TransportError` with the reason, in one line, if an endpoint of ``connect``
    refuses the viewer for good (credentials, certificate, another run); else why none links
    yet ("" if one may)."""
    found = refusals(connect, transport, run_id)
    for refusal in found:
        if refusal.final:
            raise TransportError(f"viewer: {refusal.reason}")
    return "; ".join(r.reason for r in found) if found and len(found) == len(connect) else ""


def _over(pending: _Pending, alive: set[str], seen: set[str], interrupted: list[bool]) -> str:
    """Why the viewer stops now ("" to go on)."""
    if interrupted[0]:
        return "detached"
    end = pending.end
    if end is not None and end.ok:
        top = pending.top
        if top.get("PlantState", -1) >= end.samples and min(top.get("Control", -1), top.get("HorizonSolution", -1)) \
                >= end.samples - 1:
            return "run_ended"
    # the streams are over once their publishers are gone (zenoh keeps each link in order)
    if seen & {"plant", "controller"} and not alive & {"plant", "controller"}:
        return "run_ended" if end is not None else "nodes_gone"
    # linked to none of the publishers (the recorder alone): over when what it saw is gone
    if seen and not alive:
        return "run_ended" if end is not None else "nodes_gone"
    return ""


def _records(answer: bytes) -> dict[str, dict[str, str]] | None:
    try:
        records = json.loads(answer)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    ok = isinstance(records, dict) and all(isinstance(v, dict) for v in records.values())
    return records if ok else None


def _plan_checker(metadata: dict[str, dict[str, str]] | None, say: Callable[[str], None]) -> PlanChecker | None:
    """The checker of the run's plans, from its resolved scenario; None, said once, if this host
    cannot build its controller (the margins are then not shown)."""
    try:
        resolved = json.loads((metadata or {}).get(SCENARIO_RECORD, {}).get("resolved", ""))
        scenario = scenario_from_mapping(resolved, base_dir=Path.cwd(), name=str(resolved.get("name", "live")))
        return PlanChecker.of(scenario)
    except (json.JSONDecodeError, AttributeError, CosimError, ControllerError, OSError) as exc:
        say(f"viewer: the plans' predicted margins are not shown: the run's controller cannot be built here ({exc})")
        return None


def _checked(rows: dict[str, dict[int, Any]], checker: PlanChecker | None) -> dict[str, dict[int, Any]]:
    """``rows`` (messages by type and k), each Control without a margin given its plan's."""
    if checker is not None:
        horizons = rows.get("HorizonSolution", {})
        for k, control in rows.get("Control", {}).items():
            if not len(control.predicted_margin) and k in horizons:
                checker.give_margin(control, horizons[k])
    return rows


def _describe(rec: rr.RecordingStream, run_id: str, metadata: dict[str, dict[str, str]] | None) -> None:
    """The run's description as recording properties."""
    if metadata and metadata.get(RUN_RECORD):
        rec.send_property(run_id, rr.AnyValues(**{k: str(v) for k, v in metadata[RUN_RECORD].items()}))
