"""A node's zenoh session: its declarations, liveliness, the run's description, timed waits.

A :class:`NodeSession` is one node of one run: reliable publishers whose congestion control
blocks rather than drops; a liveliness token ``cosim/<run>/node/<name>``; a liveliness
subscriber that notices a peer that vanishes; the start barrier (:mod:`.barrier`).

Received samples are handed to the node's thread through zenoh FIFO channels, filled by
zenoh's own threads without any Python callback (so nothing runs, let alone blocks, on a
zenoh thread, and those threads never wait for the GIL). :meth:`NodeSession.receive`
polls the channels: it spins (yielding the CPU) for a short while, which keeps the
lockstep round trip near the loopback latency, then sleeps in short steps; every wait has a
deadline. One channel per message type, so a sample is never handed over ahead of one that
reached an earlier-subscribed channel before it (a state before the end-of-run put after it).
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import NamedTuple

import zenoh

from cosim import messages
from cosim.errors import PeerLostError, TransportError
from cosim.scenario import TransportConfig
from cosim.service.transport.barrier import Hellos, start_barrier
from cosim.service.transport.config import plain_error, session_config

#: The node names of a run.
NODES = ("plant", "controller", "recorder")
#: A wait spins (with ``sched_yield``) this long before it sleeps in steps [s].
SPIN_S = 0.002
#: A waiting node looks at its peers' liveliness at most this often [s], counted across its waits.
PEER_CHECK_S = 0.001
#: After a peer's loss is noticed, how long its last messages still get to arrive before the
#: loss is reported [s]: zenoh can deliver the token's undeclaration ahead of the data sent
#: before it (a controller's end-of-run naming why it left was overtaken so, at load 5).
LOSS_GRACE_S = 0.25
#: Sleep step of a wait after the spin [s].
SLEEP_S = 100e-6
#: Capacity of each receive channel [samples]; full channels make zenoh push back.
CHANNEL_CAPACITY = 1 << 16


def node_key(run_id: str, name: str) -> str:
    """Liveliness key of node ``name`` of run ``run_id``."""
    return f"cosim/{messages.check_run_id(run_id)}/node/{name}"


class Received(NamedTuple):
    """One sample as received: its message type, the payload bytes, untouched, and when this
    node took it off its channel (``time.perf_counter_ns()``) [ns]."""

    message_type: str
    payload: bytes
    received_ns: int = 0


#: Key suffix of the run's description (scenario and metadata), answered by every node.
INFO_TOPIC = "run/info"


class InfoRequest:
    """A pending query for the run's description (see :meth:`NodeSession.ask_info`)."""

    def __init__(self, replies: zenoh.Handler, deadline: float) -> None:
        self._replies, self.deadline = replies, deadline

    def poll(self) -> bytes | None:
        """The first answer, if one came; never waits."""
        while True:
            try:
                reply = self._replies.try_recv()
            except zenoh.ZError:  # every reply in and the query over: the channel is closed
                self.deadline = 0.0
                return None
            if reply is None:
                return None
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()

    @property
    def expired(self) -> bool:
        """True once the query's timeout passed (no answer will come any more)."""
        return time.monotonic() >= self.deadline


class Publisher:
    """A reliable, blocking publisher of one message type of the run."""

    def __init__(self, publisher: zenoh.Publisher, message_type: str) -> None:
        self._publisher = publisher
        self.message_type = message_type

    @property
    def matched(self) -> bool:
        """True once some subscriber of this key is known."""
        return bool(self._publisher.matching_status.matching)

    def put(self, payload: bytes) -> None:
        """Publish ``payload`` (serialized protobuf)."""
        try:
            self._publisher.put(payload)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot publish {self.message_type}: {exc}") from exc


class NodeSession:
    """One node of one run on zenoh: a context manager, closed idempotently.

    Parameters
    ----------
    run_id : str
    name : str
        This node's name (one of :data:`NODES`, or another for tools).
    transport : TransportConfig
    listen, connect : sequence of str
        Endpoints overriding the scenario's (see :func:`session_config`).
    peers : sequence of str
        Nodes this one needs: the start barrier waits for them, and losing one ends the
        wait with :class:`PeerLostError` naming it.
    subscribe : sequence of str
        Message types to receive (keys of :data:`cosim.messages.TOPICS`), or ``["**"]``
        for every key of the run.
    await_also : sequence of str
        Nodes the start barrier also waits for, though losing them ends nothing (a live
        viewer that asked to see the run from its first sample).

    Notes
    -----
    Subscribers and publishers are declared before the liveliness token and the first
    ``Hello``, and all of a node's declarations and puts travel in order on each link, so a
    peer that hears this node also knows its subscribers: a put made after the barrier is
    not lost.
    """

    def __init__(
        self,
        run_id: str,
        name: str,
        transport: TransportConfig,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        peers: Sequence[str] = (),
        subscribe: Sequence[str] = (),
        await_also: Sequence[str] = (),
    ) -> None:
        self.run_id = messages.check_run_id(run_id)
        self.name = name
        self.peers = tuple(p for p in peers if p != name)
        self.await_also = tuple(p for p in await_also if p != name and p not in self.peers)
        self.timeout_s = float(transport.timeout_s)
        self.transport = transport
        self.connect = tuple(connect) or tuple(transport.connect)  # as in session_config
        self._prefix = f"cosim/{self.run_id}/"
        self._types = {topic: message_type for message_type, topic in messages.TOPICS.items()}
        config = session_config(transport, listen, connect)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(f"{name}: cannot open a zenoh session: {plain_error(exc)}") from None
        self._closed = False
        self._alive: set[str] = set()
        self._lost: list[str] = []
        self._lost_noticed: float | None = None
        self._next_peer_check = 0.0  # time.monotonic() of the next look at the peers, across waits
        self._publishers: list[Publisher] = []
        self._held: dict[int, zenoh.Sample] = {}  # channel index -> a sample taken, returned later
        try:
            self._channels = [self._declare_subscriber(t) for t in subscribe]
            # the message type each channel carries; None: read from the key (a "**" subscription)
            self._channel_types = [None if t == "**" else t for t in subscribe]
            self._liveliness = self._session.liveliness().declare_subscriber(
                f"{self._prefix}node/*", zenoh.handlers.FifoChannel(1024), history=True
            )
            self.hellos = Hellos(self._session, self.run_id, name)
        except zenoh.ZError as exc:
            self.close()
            raise TransportError(f"{name}: cannot subscribe: {exc}") from exc
        self._token: zenoh.LivelinessToken | None = None
        self._queryable: zenoh.Queryable | None = None

    def _declare_subscriber(self, message_type: str) -> zenoh.Subscriber:
        key = f"{self._prefix}**" if message_type == "**" else messages.key(self.run_id, message_type)
        return self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))

    def publisher(self, message_type: str, *, required: bool = True) -> Publisher:
        """A publisher of ``message_type`` (RELIABLE, congestion control BLOCK, express).

        The start barrier waits until a ``required`` publisher has a subscriber.
        """
        try:
            publisher = self._session.declare_publisher(
                messages.key(self.run_id, message_type),
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK,
                # Express skips the batching wait: one message per sample, sent now.
                express=True,
            )
        except zenoh.ZError as exc:
            raise TransportError(f"{self.name}: cannot declare a publisher of {message_type}: {exc}") from exc
        wrapped = Publisher(publisher, message_type)
        if required:
            self._publishers.append(wrapped)
        return wrapped

    @property
    def announced(self) -> bool:
        """True once :meth:`announce` declared the liveliness token."""
        return self._token is not None

    def announce(self) -> None:
        """Declare this node's liveliness token (after its subscribers and publishers)."""
        if self._token is None:
            self._token = self._session.liveliness().declare_token(node_key(self.run_id, self.name))

    # --- the run's description -------------------------------------------------------

    def serve_info(self, payload: bytes) -> None:
        """Answer queries on ``cosim/<run>/run/info`` with ``payload`` (the run's description).

        The reply is made on a zenoh thread; it only hands over bytes made in advance.
        """
        key = f"{self._prefix}{INFO_TOPIC}"
        try:
            self._queryable = self._session.declare_queryable(key, lambda query: query.reply(key, payload))
        except zenoh.ZError as exc:
            raise TransportError(f"{self.name}: cannot declare the run's description: {exc}") from exc

    def ask_info(self, timeout_s: float) -> InfoRequest:
        """Ask the run's nodes for its description; poll the answer with :meth:`InfoRequest.poll`."""
        try:
            replies = self._session.get(f"{self._prefix}{INFO_TOPIC}", zenoh.handlers.FifoChannel(8),
                                        timeout=float(timeout_s))
        except zenoh.ZError as exc:
            raise TransportError(f"{self.name}: cannot ask for the run's description: {exc}") from exc
        return InfoRequest(replies, time.monotonic() + timeout_s)

    # --- liveliness ---------------------------------------------------------------------

    def _poll_liveliness(self) -> None:
        while True:
            sample = self._liveliness.try_recv()
            if sample is None:
                return
            node = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(node)
            else:
                self._alive.discard(node)
                if node in self.peers and node not in self._lost:
                    self._lost.append(node)

    @property
    def lost(self) -> tuple[str, ...]:
        """Needed peers whose liveliness was lost, in the order noticed."""
        self._poll_liveliness()
        return tuple(self._lost)

    def alive(self) -> frozenset[str]:
        """Nodes of this run whose liveliness token is seen now."""
        self._poll_liveliness()
        return frozenset(self._alive)

    def check_peers(self) -> None:
        """Raise :class:`PeerLostError` if a needed peer vanished."""
        lost = self.lost
        if lost:
            raise PeerLostError(
                f"{self.name}: the {lost[0]} node of run {self.run_id} vanished (liveliness lost)"
            )

    def unmatched(self) -> list[str]:
        """The message types of the required publishers that have no subscriber yet."""
        return [p.message_type for p in self._publishers if not p.matched]

    def start_barrier(
        self, timeout_s: float | None = None, *, report: Callable[[list[str], float], None] | None = None,
        report_every_s: float = 2.0, poll: Callable[[], None] | None = None,
    ) -> float:
        """Announce this node and wait until every needed peer is up, has heard it, and is
        matched; seconds waited (:func:`cosim.service.transport.barrier.start_barrier`)."""
        return start_barrier(self, timeout_s, report=report, report_every_s=report_every_s, poll=poll)

    def query_liveliness(self) -> None:
        """Ask for the run's tokens (a token announced before a late peer connected may not reach it)."""
        try:
            replies = self._session.liveliness().get(f"{self._prefix}node/*", timeout=0.1)
            for reply in replies:
                if reply.ok is not None:
                    self._alive.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        except zenoh.ZError:
            pass  # asked again on the next round

    def wait_gone(self, nodes: Sequence[str], timeout_s: float) -> bool:
        """Wait until none of ``nodes`` is alive; True if they left within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.alive() & set(nodes):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    # --- receiving ----------------------------------------------------------------------

    def _try_receive(self) -> Received | None:
        """The next sample, the channels looked at in their order of subscription.

        A sample found in a later channel is returned only once every earlier channel is
        found empty after it was taken: what arrived before it there (a plant's last state,
        put just before its end-of-run, that reached its channel after that channel was
        looked at and before the end-of-run's was) is returned first.
        """
        held = self._held
        for i, channel in enumerate(self._channels):
            sample = held.pop(i, None) if held else None
            if sample is None:
                sample = channel.try_recv()
            if sample is None:
                continue
            for j, earlier in enumerate(self._channels[:i]):
                first = earlier.try_recv()
                if first is not None:
                    held[i] = sample
                    return self._received(first, j)
            return self._received(sample, i)
        return None

    def _received(self, sample: zenoh.Sample, channel: int) -> Received:
        message_type = self._channel_types[channel]
        if message_type is None:
            topic = str(sample.key_expr)
            message_type = self._types.get(topic[len(self._prefix):], "") if topic.startswith(self._prefix) else ""
        return Received(message_type, sample.payload.to_bytes(), time.perf_counter_ns())

    def receive(
        self, timeout_s: float, *, check_peers: bool = True, spin_s: float = SPIN_S, sleep_s: float = SLEEP_S
    ) -> Received | None:
        """The next sample of the subscribed keys, or None when ``timeout_s`` [s] passed.

        Samples already received, and those arriving within :data:`LOSS_GRACE_S` of the loss
        being noticed, are returned before a lost peer is reported, so a node handles everything
        its peer sent before it vanished.

        Parameters
        ----------
        timeout_s : float
            Longest wait [s]; 0 polls once.
        check_peers : bool
            Raise :class:`PeerLostError` when a needed peer vanished and nothing more came
            within :data:`LOSS_GRACE_S`.
        spin_s, sleep_s : float
            Spin this long [s] before sleeping in steps of ``sleep_s`` [s]. A node off the
            critical path (the recorder) spins 0 and sleeps longer, leaving the CPU to the
            plant and the controller.

        Returns
        -------
        Received or None
            ``message_type`` is ``""`` for a key that is no message of this run.
        """
        received = self._try_receive()
        if received is not None:
            return received
        now = time.monotonic()
        deadline = now + timeout_s
        spin_until = now + spin_s
        while True:
            if check_peers and now >= self._next_peer_check:
                # Liveliness changes are rare: a look at most every PEER_CHECK_S, counted across
                # waits (a lockstep node waits once a sample, for less), keeps the spin tight.
                if self.lost:
                    self._lost_noticed = self._lost_noticed if self._lost_noticed is not None else now
                    if now - self._lost_noticed >= LOSS_GRACE_S:
                        self.check_peers()
                self._next_peer_check = now + PEER_CHECK_S
            received = self._try_receive()
            if received is not None:
                return received
            now = time.monotonic()
            if now >= deadline:
                return None
            if now < spin_until:
                os.sched_yield()
            else:
                time.sleep(min(sleep_s, deadline - now))

    # --- closing ------------------------------------------------------------------------

    def close(self) -> None:
        """Withdraw the token and close the session; later calls do nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._token is not None:
                self._token.undeclare()
        except zenoh.ZError:
            pass  # the session is going away anyway
        finally:
            self._session.close()

    def __enter__(self) -> NodeSession:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
