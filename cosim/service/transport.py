"""zenoh sessions of the run's nodes: safe defaults, liveliness, a start barrier, timed waits.

The only module that imports zenoh. A :class:`NodeSession` is one node of one run: a peer
session that listens only on explicit endpoints (loopback by default), with multicast
scouting off and no scouting delay at open; reliable publishers whose congestion control
blocks rather than drops; a liveliness token ``cosim/<run>/node/<name>``; and a liveliness
subscriber that notices a peer that vanishes. zenoh's receive runtime gets one worker
thread (``ZENOH_RUNTIME``, unless the environment sets it): on two CPUs a second one only
adds wake-ups across CPUs.

The start barrier does not rely on liveliness alone (a token declared before a late peer
connected was seen to never reach it): every node repeats a ``Hello`` naming the peers it
has heard until each of its peers has answered with a ``Hello`` that names it; a session
answers a peer's ``Hello`` at any time, from its open to its close (a zenoh callback: the
one Python code that runs on a zenoh thread, only while hellos flow at the start). A node
that hears a peer has that peer's subscribers (declared before its first ``Hello``, and
zenoh keeps each link in order), so once both sides have heard each other no later put is
lost.

Received samples are handed to the node's thread through zenoh FIFO channels, filled by
zenoh's own threads without any Python callback (so nothing runs, let alone blocks, on a
zenoh thread, and those threads never wait for the GIL). :meth:`NodeSession.receive`
polls the channels: it spins (yielding the CPU) for a short while, which keeps the
lockstep round trip near the loopback latency, then sleeps in short steps; every wait has a
deadline. One channel per message type, so a sample is never handed over ahead of one that
reached an earlier-subscribed channel before it (a state before the end-of-run put after it).

One concept, kept whole (a little over 400 lines): the session's configuration, its
declarations, the barrier and the waits depend on each other's ordering guarantees.
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

# Before zenoh starts its runtime (at the first session): one receive worker thread.
os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")

import zenoh  # noqa: E402  (after the runtime's environment)

from cosim import messages
from cosim.errors import ConfigError, MessageError, PeerLostError, TransportError, WaitTimeout
from cosim.scenario import TransportConfig

#: Loopback endpoint with an OS-picked port: where a node listens if told nothing.
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
#: The node names of a run.
NODES = ("plant", "controller", "recorder")
#: A wait spins (with ``sched_yield``) this long before it sleeps in steps [s].
SPIN_S = 0.002
#: The start barrier repeats this node's Hello this often [s].
HELLO_S = 0.02
#: A waiting node looks at its peers' liveliness this often [s].
PEER_CHECK_S = 0.001
#: After a peer's loss is noticed, how long its last messages still get to arrive before the
#: loss is reported [s]: zenoh can deliver the token's undeclaration ahead of the data sent
#: before it (a controller's end-of-run naming why it left was overtaken so, at load 5).
LOSS_GRACE_S = 0.25
#: Sleep step of a wait after the spin [s].
SLEEP_S = 100e-6
#: Capacity of each receive channel [samples]; full channels make zenoh push back.
CHANNEL_CAPACITY = 1 << 16
#: Link lease [ms]: a peer silent this long (cable pulled, host frozen) is declared gone.
#: A killed process closes its sockets, which is noticed at once. 1 s was too short: in a
#: soak on a 2-core machine at load 10 a starved but healthy recorder was declared gone.
LEASE_MS = 2000
#: Timeout of a link handshake (TCP, TLS and authentication included) [ms].
OPEN_TIMEOUT_MS = 1000


def node_key(run_id: str, name: str) -> str:
    """Liveliness key of node ``name`` of run ``run_id``."""
    return f"cosim/{messages.check_run_id(run_id)}/node/{name}"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def session_config(
    transport: TransportConfig, listen: Sequence[str] = (), connect: Sequence[str] = ()
) -> zenoh.Config:
    """The zenoh configuration of a node.

    Parameters
    ----------
    transport : TransportConfig
        The scenario's ``[transport]``: its endpoints are used where ``listen`` /
        ``connect`` are empty, its ``timeout_s`` bounds the connect attempts, and its TLS
        and user/password settings are applied.
    listen, connect : sequence of str
        Endpoints like ``"tcp/127.0.0.1:7447"`` (command line); they replace the scenario's.

    Notes
    -----
    Peer mode, multicast scouting off (gossip over established links stays on, so nodes
    that know one peer find the others). Nothing listens unless named: the default is
    :data:`DEFAULT_LISTEN`. ``connect/exit_on_failure`` is off with a finite
    ``connect/timeout_ms``, so a peer that is not up yet is retried in the background and
    the start barrier's timeout reports it by name.
    """
    listen = list(listen) or list(transport.listen) or [DEFAULT_LISTEN]
    connect = list(connect) or list(transport.connect)
    config = zenoh.Config()
    timeout_ms = int(transport.timeout_s * 1000)
    items: dict[str, object] = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        # zenoh waits this long in open() for scouting answers (500 ms by default); the
        # endpoints are explicit, so there is nothing to wait for.
        "scouting/delay": 0,
        "listen/endpoints": listen,
        "connect/endpoints": connect,
        "connect/timeout_ms": min(timeout_ms, 1000),
        "connect/exit_on_failure": False,
        "connect/retry": {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2},
        "transport/link/tx/lease": LEASE_MS,
        # A link handshake with a frozen peer (SIGSTOP, hung host) hangs until this timeout,
        # and closing the session waits for it: zenoh's 10 s default held a finished node.
        "transport/unicast/open_timeout": OPEN_TIMEOUT_MS,
        "transport/unicast/accept_timeout": OPEN_TIMEOUT_MS,
        # zenoh's low-latency transport (no batching, no QoS lanes): about 30 % less round-trip
        # time on loopback. Every peer of a run must use it; a message must fit in one 64 KiB
        # batch (a horizon solution of nx = 16, N = 100 is ~30 KiB).
        "transport/unicast/lowlatency": True,
        "transport/unicast/qos/enabled": False,
    }
    items.update(_security_items(transport))
    for key, value in items.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh rejected {key} = {value!r}: {exc}") from exc
    return config


def _security_items(transport: TransportConfig) -> dict[str, object]:
    """zenoh settings of the scenario's TLS and user/password authentication."""
    items: dict[str, object] = {}
    tls = transport.tls
    if tls is not None:
        items["transport/link/tls/root_ca_certificate"] = str(tls.root_ca)
        if tls.cert is not None and tls.key is not None:
            items["transport/link/tls/listen_certificate"] = str(tls.cert)
            items["transport/link/tls/listen_private_key"] = str(tls.key)
            if tls.mtls:
                items["transport/link/tls/connect_certificate"] = str(tls.cert)
                items["transport/link/tls/connect_private_key"] = str(tls.key)
        items["transport/link/tls/enable_mtls"] = bool(tls.mtls)
    auth = transport.auth
    if auth is not None:
        if auth.user is not None and auth.password_file is not None:
            items["transport/auth/usrpwd/user"] = auth.user
            items["transport/auth/usrpwd/password"] = _password(auth.password_file)
        if auth.dictionary_file is not None:
            items["transport/auth/usrpwd/dictionary_file"] = str(auth.dictionary_file)
    return items


def _password(path: Path) -> str:
    try:
        password = Path(path).read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise ConfigError(f"cannot read the password file {str(path)!r}: {exc.strerror}") from exc
    if not password:
        raise ConfigError(f"the password file {str(path)!r} is empty")
    return password


@dataclass(frozen=True)
class Received:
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
        self._prefix = f"cosim/{self.run_id}/"
        self._types = {topic: message_type for message_type, topic in messages.TOPICS.items()}
        config = session_config(transport, listen, connect)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(f"{name}: cannot open a zenoh session: {exc}") from exc
        self._closed = False
        self._alive: set[str] = set()
        self._lost: list[str] = []
        self._lost_noticed: float | None = None
        self._publishers: list[Publisher] = []
        self._heard: set[str] = set()  # peers whose Hello reached this node
        self._answered: set[str] = set()  # peers whose Hello names this node
        self._held: dict[int, zenoh.Sample] = {}  # channel index -> a sample taken, returned later
        try:
            self._channels = [self._declare_subscriber(t) for t in subscribe]
            self._liveliness = self._session.liveliness().declare_subscriber(
                f"{self._prefix}node/*", zenoh.handlers.FifoChannel(1024), history=True
            )
            self._hello_lock = threading.Lock()
            self._hello_pub = self._session.declare_publisher(
                messages.key(self.run_id, "Hello"), reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.DROP, express=True,  # repeated anyway
            )
            self._hellos = self._session.declare_subscriber(messages.key(self.run_id, "Hello"), self._on_hello)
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

    def start_barrier(
        self, timeout_s: float | None = None, *, report: Callable[[list[str], float], None] | None = None,
        report_every_s: float = 2.0, poll: Callable[[], None] | None = None,
    ) -> float:
        """Announce this node and wait until every needed peer is up, has heard it, and is matched.

        This node repeats its ``Hello`` (every :data:`HELLO_S`) until each peer's ``Hello``
        names it, each required publisher has a subscriber and each peer's liveliness token
        is seen (asked for directly when its announcement has not arrived), then sends one
        more so that peers still waiting hear that it has heard them. Nodes may start in any
        order and at any delay within the timeout. ``report(absent, waited_s)`` is called
        every ``report_every_s`` [s] while peers are awaited; ``poll()`` on every round of the
        wait (it may raise to abandon it, e.g. on Ctrl-C).

        Returns
        -------
        float
            Seconds waited.

        Raises
        ------
        TransportError
            A peer did not appear (or a publisher found no subscriber) within the timeout.
        PeerLostError
            A peer appeared and vanished again.
        """
        self.announce()
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        start = time.monotonic()
        deadline = start + timeout_s
        next_hello = next_query = start
        next_report = start + report_every_s
        while True:
            if poll is not None:
                poll()
            self.check_peers()
            awaited = (*self.peers, *self.await_also)
            with self._hello_lock:
                missing = [p for p in awaited if p not in self._answered]
            unmatched = [p.message_type for p in self._publishers if not p.matched]
            unseen = [p for p in awaited if p not in self._alive]
            now = time.monotonic()
            if not missing and not unmatched and not unseen:
                self._say_hello()
                return now - start
            if now >= next_hello:
                self._say_hello()
                next_hello = now + HELLO_S
            if unseen and not missing and now >= next_query:
                self._query_liveliness()
                next_query = now + 5 * HELLO_S
            absent = [p for p in awaited if p in missing or p in unseen]
            if report is not None and now >= next_report and absent:
                report(absent, now - start)
                next_report = now + report_every_s
            if now >= deadline:
                if absent:
                    raise WaitTimeout(
                        f"{self.name}: no {', '.join(absent)} node of run {self.run_id} appeared within "
                        f"{timeout_s:g} s; start it with the same --run-id and check --listen/--connect"
                    )
                raise WaitTimeout(
                    f"{self.name}: nobody subscribes to {', '.join(unmatched)} of run {self.run_id} "
                    f"after {timeout_s:g} s"
                )
            time.sleep(0.002)

    def _say_hello(self) -> None:
        with self._hello_lock:
            payload = messages.hello(self.run_id, self.name, self._heard)
        try:
            self._hello_pub.put(payload)
        except zenoh.ZError:
            pass  # the session is closing; a barrier repeats its hello anyway

    def _on_hello(self, sample: zenoh.Sample) -> None:
        """A peer's Hello (on a zenoh thread): note it, and answer a peer that has not heard this node."""
        try:
            hello = messages.decode("Hello", sample.payload.to_bytes(), run_id=self.run_id)
        except MessageError:
            return
        if hello.node == self.name:
            return
        with self._hello_lock:
            first = hello.node not in self._heard
            self._heard.add(hello.node)
            if self.name in hello.heard:
                self._answered.add(hello.node)
        if first or self.name not in hello.heard:
            self._say_hello()

    def _query_liveliness(self) -> None:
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
        for i, channel in enumerate(self._channels):
            sample = self._held.pop(i, None)
            if sample is None:
                sample = channel.try_recv()
            if sample is None:
                continue
            for earlier in self._channels[:i]:
                first = earlier.try_recv()
                if first is not None:
                    self._held[i] = sample
                    return self._received(first)
            return self._received(sample)
        return None

    def _received(self, sample: zenoh.Sample) -> Received:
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
        next_check = now
        while True:
            if check_peers and now >= next_check:
                # Liveliness changes are rare: a look every PEER_CHECK_S keeps the spin tight.
                if self.lost:
                    self._lost_noticed = self._lost_noticed if self._lost_noticed is not None else now
                    if now - self._lost_noticed >= LOSS_GRACE_S:
                        self.check_peers()
                next_check = now + PEER_CHECK_S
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
