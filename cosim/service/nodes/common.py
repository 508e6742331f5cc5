"""What the three nodes share: their configuration, their result, their life around the loop, signals."""
from __future__ import annotations

import gc
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType

from cosim import jsonable
from cosim.errors import CosimError, PeerLostError, TransportError, WaitTimeout
from cosim.scenario import Scenario
from cosim.service.cpus import pin_node, realtime_scheduling
from cosim.service.transport import NODES, SLEEP_S, SPIN_S, NodeSession

#: Prefix of the one line of JSON a node started by hand prints on stdout when it ends (``cosim
#: run`` reads its nodes' results on a pipe of their own instead: :mod:`cosim.service.reports`).
RESULT_PREFIX = "cosim-node-result "
#: How long a node that has finished waits for the others to leave [s].
LINGER_S = 2.0
#: The start barrier waits at least this long for the peers [s].
MIN_START_S = 30.0
#: A node waiting at the start barrier says whom it awaits after this long, then as often [s].
AWAIT_REPORT_S = 2.0


@dataclass(frozen=True)
class NodeConfig:
    """Everything a node needs to join a run.

    Parameters
    ----------
    scenario : Scenario
        Validated, with any command-line overrides applied (every node of a run must get
        the same one).
    run_id : str
        The run's id; every key lives under ``cosim/<run_id>/``.
    listen, connect : tuple of str
        zenoh endpoints replacing the scenario's ``[transport]`` ones.
    peers : tuple of str
        The nodes this one waits for at the start and whose loss ends it.
    watchers : tuple of str
        Nodes the start barrier also waits for, whose loss ends nothing (``("viewer",)``:
        a live view from the first sample).
    pin : bool
        Pin the node to its CPUs at the start barrier (:mod:`cosim.service.cpus`).
    """

    scenario: Scenario
    run_id: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    peers: tuple[str, ...] = NODES
    watchers: tuple[str, ...] = ()
    pin: bool = False

    @property
    def samples(self) -> int:
        """K, the number of controls of the run (states 0..K)."""
        return int(round(self.scenario.duration / self.scenario.Ts))

    @property
    def start_timeout_s(self) -> float:
        """The start barrier's timeout [s]: three times ``timeout_s`` and at least :data:`MIN_START_S`.

        Peers import and compile first, and on a loaded machine nodes started together reach
        the barrier seconds apart: a short wire timeout must not make the start fail.
        """
        return max(3.0 * self.scenario.transport.timeout_s, MIN_START_S)


#: Why a node's part of a run ended: code -> meaning. Codes travel in ``EndOfRun.code`` and
#: :attr:`NodeResult.code`, so ``cosim run`` reports each cause once without reading prose.
END_CODES: dict[str, str] = {
    "completed": "every sample of the run was handled",
    "interrupted": "stopped by Ctrl-C or SIGTERM",
    "peer_lost": "a node of the run vanished (its liveliness was lost)",
    "ended_by_peer": "another node ended the run first; its end-of-run names the cause",
    "plant_failed": "the plant could not step (integrator, FMU call, non-finite state)",
    "timeout": "a wait on the wire gave up",
    "transport_failed": "a zenoh session or publication failed",
    "log_incomplete": "the run ended but samples are missing from the log",
    "log_failed": "the log could not be written or finished",
}


def transport_code(exc: TransportError) -> str:
    """The end code of a transport failure."""
    if isinstance(exc, PeerLostError):
        return "peer_lost"
    return "timeout" if isinstance(exc, WaitTimeout) else "transport_failed"


@dataclass(frozen=True)
class NodeResult:
    """How a node's part of the run ended.

    Attributes
    ----------
    node : str
    ok : bool
        True if the run completed.
    code : str
        Why it ended: a key of :data:`END_CODES`.
    message : str
        Why it ended, in words.
    samples : int
        Samples this node handled (states published, controls sent, samples logged).
    origin : str
        With code ``"ended_by_peer"``: the node whose end-of-run ended this one.
    log : str
        The recorder's MCAP file ("" for the other nodes).
    rejected : int
        Messages rejected: another run, an unexpected k, or undecodable.
    late : int
        Real-time mode: controls that arrived after their deadline (applied at the next tick
        if no newer one came in time).
    skipped : int
        Real-time mode: plant states the controller logged but did not solve, a newer one
        having arrived meanwhile.
    deadline_misses : int
        Real-time mode: samples over which the previous control was held.
    wall_s : float
        Wall time from the start barrier to the end [s].
    extra : dict of str to float
        Node-specific counters (e.g. the recorder's messages per type).
    """

    node: str
    ok: bool
    code: str
    message: str
    samples: int
    origin: str = ""
    log: str = ""
    rejected: int = 0
    late: int = 0
    skipped: int = 0
    deadline_misses: int = 0
    wall_s: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.code not in END_CODES:
            raise ValueError(f"unknown end code {self.code!r}; known: {', '.join(END_CODES)}")

    def to_json(self) -> str:
        """One line of JSON."""
        return jsonable.dumps(self, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> NodeResult:
        """Inverse of :meth:`to_json`."""
        return cls(**json.loads(text))


def chunk_ns(scenario: Scenario) -> int:
    """Simulated time of one log chunk [ns] (1 s for a log chunked by size: the recorder then ignores it)."""
    duration = scenario.log.chunk_duration
    return max(1, int(round((1.0 if duration is None else duration) * 1e9)))


#: Garbage-collection thresholds inside a node's loop. Per sample a node allocates a handful
#: of short-lived objects (messages, small arrays) freed by reference counting; with the
#: start-up heap frozen a young collection is cheap and an old one finds nothing new.
LOOP_GC_THRESHOLDS = (20_000, 50, 1000)
#: A real-time wait sleeps in steps this long [s] instead of spinning: a thread that spins at
#: real-time priority starves its CPU's other tasks (the recorder, zenoh's threads, the
#: kernel's), and the kernel's fair server then takes the CPU from it for milliseconds.
REALTIME_POLL_S = 20e-6


def settle(realtime: bool = False) -> bool:
    """After start-up, before the first sample: keep the collector off the critical path.

    Everything allocated so far (modules, the compiled solver, the plant) is collected once
    and frozen (:func:`gc.freeze`), so later collections never walk it, and collections
    become rarer (:data:`LOOP_GC_THRESHOLDS`). In real-time mode the collector is off in the
    loop, which collects at its safe points instead (:func:`collect_if_due`), and every thread
    of the node goes in the real-time scheduling class where that is allowed
    (:func:`cosim.service.cpus.realtime_scheduling`), else asks for ``nice -5``.

    Returns
    -------
    bool
        True if the node is in the real-time class (see :func:`wait_steps`).
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(*LOOP_GC_THRESHOLDS)
    if not realtime:
        return False
    gc.disable()
    if realtime_scheduling():
        return True
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -5)
    except (OSError, AttributeError):
        pass  # not allowed here: the run goes on at the normal priority
    return False


def wait_steps(realtime_class: bool) -> tuple[float, float]:
    """``(spin_s, sleep_s)`` of a node's waits (:meth:`NodeSession.receive`): in the real-time
    class no spin and sleeps of :data:`REALTIME_POLL_S`; in the normal class the transport's
    spin, then its sleeps (a normal thread's sleep overshoots by 0.1 ms, at load by ms)."""
    return (0.0, REALTIME_POLL_S) if realtime_class else (SPIN_S, SLEEP_S)


def collect_if_due() -> None:
    """At a safe point of a real-time loop (the sample's work done, the next not yet due): the
    young collection the disabled collector would have made by now, if it is due."""
    young, middle, _ = gc.get_count()
    if young >= LOOP_GC_THRESHOLDS[0]:
        gc.collect(1 if middle >= LOOP_GC_THRESHOLDS[1] else 0)


def unsettle(realtime: bool = False) -> None:
    """After the loop: the collector's defaults and, after a real-time loop, the normal
    scheduling class again (the shutdown work is off the clock)."""
    if realtime:
        gc.enable()
        realtime_scheduling(False)
    gc.set_threshold(700, 10, 10)
    gc.unfreeze()


def open_session(config: NodeConfig, name: str, subscribe: Sequence[str]) -> NodeSession:
    """The node's zenoh session, with the run's peers and the given subscriptions; it answers
    queries for the run's description (:func:`run_info`), which a live viewer asks for."""
    session = NodeSession(
        config.run_id, name, config.scenario.transport, config.listen, config.connect,
        peers=config.peers, subscribe=subscribe, await_also=config.watchers,
    )
    try:
        session.serve_info(run_info(config))
    except BaseException:
        session.close()
        raise
    return session


def run_info(config: NodeConfig) -> bytes:
    """The run's description as JSON: the MCAP metadata records a log of it carries (those the
    scenario fixes), ``{record name: {key: str}}``."""
    from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD, run_metadata

    scenario = config.scenario
    records = {
        RUN_RECORD: {"run_id": config.run_id, **run_metadata(scenario, scenario.mode)},
        SCENARIO_RECORD: {"toml": scenario.source_text, "resolved": jsonable.dumps(scenario.resolved(), sort_keys=True)},
    }
    return jsonable.dumps(records).encode()


def start_barrier(session: NodeSession, config: NodeConfig) -> float:
    """The start barrier of a node, saying on stderr whom it awaits while it waits, and left at
    once on a stop request (:func:`check_stop`); seconds waited.

    Started and loaded, the node first moves to its CPUs if asked (``config.pin``).
    """
    if config.pin:
        pin_node(session.name, config.scenario.mode == "realtime")

    def awaiting(absent: Sequence[str], waited_s: float) -> None:
        print(f"cosim {session.name}: waiting for the {', '.join(absent)} node{'s' if len(absent) > 1 else ''} "
              f"of run {config.run_id} ({waited_s:.0f} s of {config.start_timeout_s:.0f} s)", file=sys.stderr, flush=True)

    return session.start_barrier(config.start_timeout_s, report=awaiting, report_every_s=AWAIT_REPORT_S,
                                 poll=check_stop)


def report(result: NodeResult) -> int:
    """Print the result line on stdout (and the reason on stderr if it failed); the exit status."""
    print(RESULT_PREFIX + result.to_json(), flush=True)
    return report_failure(result)


def report_failure(result: NodeResult) -> int:
    """Print the reason on stderr if the node failed; the exit status (0 if the run completed)."""
    if not result.ok:
        print(f"cosim {result.node}: {result.message}", file=sys.stderr, flush=True)
    return 0 if result.ok else 1



@dataclass(frozen=True)
class Ending:
    """How a node's loop ended: an end code (a key of :data:`END_CODES`), the reason in words
    and, with ``"ended_by_peer"``, the node whose end-of-run ended it."""

    code: str
    reason: str
    origin: str = ""

    @property
    def ok(self) -> bool:
        """True if the run completed."""
        return self.code == "completed"


class NodeLoop:
    """A node's part of a run inside its life (:func:`node_life`); each node fills in the hooks.

    Attributes
    ----------
    name : str
        The node's name (:data:`cosim.service.transport.NODES`).
    subscribe : tuple of str
        The message types it receives.
    settles : bool
        Whether the collector is frozen around its loop (and, in real time, the node is in
        the real-time class): :func:`settle`.
    linger_for : tuple of str
        The peers it waits for to leave after its end (:data:`LINGER_S`, 1 s after a failure).
    """

    name: str = ""
    subscribe: tuple[str, ...] = ()
    settles: bool = True
    linger_for: tuple[str, ...] = ()

    def __init__(self, config: NodeConfig) -> None:
        self.config = config

    def open(self, session: NodeSession) -> None:
        """With the session open, before the start barrier: declare the publishers."""

    def loop(self, session: NodeSession, realtime_class: bool) -> Ending:
        """The run, from the start barrier to its end (``realtime_class``: :func:`settle`'s answer)."""
        raise NotImplementedError

    def failed(self, exc: Exception) -> Ending | None:
        """The ending for an exception of the loop that is this node's own (None: not one, it propagates).

        Transport failures and a stop request (KeyboardInterrupt) are every node's: :func:`node_life`.
        """
        return None

    def end(self, session: NodeSession, ending: Ending) -> Ending:
        """After the loop, the session still open: tell the peers (end-of-run, the last log batch);
        the ending as it stands now. A :class:`~cosim.errors.CosimError` here means the peers are gone."""
        return ending

    def result(self, ending: Ending, wall_s: float) -> NodeResult:
        """The node's result (``wall_s``: from the start barrier to the end [s])."""
        raise NotImplementedError


def node_life(node: NodeLoop) -> NodeResult:
    """The life of a node around its loop, the same for every node: open the session, declare
    the publishers, settle, the start barrier, the loop, unsettle, the end (end-of-run,
    linger), the result. Never raises for a failure of the run once the loop has started.

    Raises
    ------
    TransportError, KeyboardInterrupt
        Before the loop: the session cannot be opened, the peers did not come, a stop request.
    """
    config = node.config
    realtime = config.scenario.mode == "realtime"
    with open_session(config, node.name, node.subscribe) as session:
        node.open(session)
        realtime_class = settle(realtime) if node.settles else False  # before the barrier: peers may start at once
        start_barrier(session, config)
        start = time.monotonic()
        try:
            ending = node.loop(session, realtime_class)
        except TransportError as exc:
            ending = Ending(transport_code(exc), str(exc).removeprefix(f"{node.name}: "))
        except KeyboardInterrupt:
            ending = Ending("interrupted", "interrupted")
        except Exception as exc:
            own = node.failed(exc)
            if own is None:
                raise
            ending = own
        if node.settles:
            unsettle(realtime)
        try:
            ending = node.end(session, ending)
            if node.linger_for:  # until the recorder has the end-of-run (its token goes when the file is done)
                session.wait_gone(node.linger_for, LINGER_S if ending.ok else 1.0)
        except CosimError:
            pass  # the peers are gone already; nothing left to tell them
        return node.result(ending, time.monotonic() - start)

#: Set by SIGINT/SIGTERM in a node that stops at safe points (:func:`stop_at_safe_points`).
STOP_REQUESTED = threading.Event()


def stop_at_safe_points() -> None:
    """Make SIGINT/SIGTERM a request that :func:`check_stop` turns into KeyboardInterrupt.

    A KeyboardInterrupt raised asynchronously inside a zenoh call can leave the session
    unable to send the end-of-run; the plant, whose end-of-run ends the run, stops only
    between messages.
    """

    def handler(signum: int, frame: FrameType | None) -> None:
        STOP_REQUESTED.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, handler)


def check_stop() -> None:
    """Raise KeyboardInterrupt if a stop was requested (a safe point of the node's loop)."""
    if STOP_REQUESTED.is_set():
        raise KeyboardInterrupt("stop requested")


def stop_on_sigterm() -> None:
    """Turn SIGTERM into KeyboardInterrupt, so a node ends as on Ctrl-C (cleanly, end-of-run sent)."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)
