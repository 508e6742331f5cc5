"""The start barrier of a node: ``Hello`` messages until every needed peer has heard it.

The barrier does not rely on liveliness alone (a token declared before a late peer
connected was seen to never reach it): every node repeats a ``Hello`` naming the peers it
has heard until each of its peers has answered with a ``Hello`` that names it; a session
answers a peer's ``Hello`` at any time, from its open to its close (a zenoh callback: the
one Python code that runs on a zenoh thread, only while hellos flow at the start). A node
that hears a peer has that peer's subscribers (declared before its first ``Hello``, and
zenoh keeps each link in order), so once both sides have heard each other no later put is
lost.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import zenoh

from cosim import messages
from cosim.errors import MessageError, TransportError, WaitTimeout
from cosim.service.transport.refusal import refusals

if TYPE_CHECKING:
    from cosim.service.transport.session import NodeSession

#: The start barrier repeats this node's Hello this often [s].
HELLO_S = 0.02
#: A node still waiting for peers this long asks its connect endpoints why (a wrong password,
#: an untrusted certificate, another run: :mod:`.refusal`), then again this often [s].
REFUSAL_CHECK_S, REFUSAL_RECHECK_S = 1.0, 5.0


class Hellos:
    """This node's side of the ``Hello`` exchange: whom it has heard, who has heard it.

    Parameters
    ----------
    session : zenoh.Session
    run_id, name : str
        The run and this node.
    """

    def __init__(self, session: zenoh.Session, run_id: str, name: str) -> None:
        self.run_id, self.name = run_id, name
        self.heard: set[str] = set()  # peers whose Hello reached this node
        self.answered: set[str] = set()  # peers whose Hello names this node
        self.lock = threading.Lock()
        self._pub = session.declare_publisher(
            messages.key(run_id, "Hello"), reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.DROP, express=True,  # repeated anyway
        )
        self._sub = session.declare_subscriber(messages.key(run_id, "Hello"), self._on_hello)

    def missing(self, awaited: tuple[str, ...]) -> list[str]:
        """The nodes of ``awaited`` whose ``Hello`` has not named this node yet."""
        with self.lock:
            return [p for p in awaited if p not in self.answered]

    def say(self) -> None:
        """Publish this node's ``Hello``, naming the peers it has heard."""
        with self.lock:
            payload = messages.hello(self.run_id, self.name, self.heard)
        try:
            self._pub.put(payload)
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
        with self.lock:
            first = hello.node not in self.heard
            self.heard.add(hello.node)
            if self.name in hello.heard:
                self.answered.add(hello.node)
        if first or self.name not in hello.heard:
            self.say()


def start_barrier(
    session: NodeSession, timeout_s: float | None = None, *, report: Callable[[list[str], float], None] | None = None,
    report_every_s: float = 2.0, poll: Callable[[], None] | None = None,
) -> float:
    """Announce ``session``'s node and wait until every needed peer is up, has heard it, and is matched.

    The node repeats its ``Hello`` (every :data:`HELLO_S`) until each peer's ``Hello``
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
    TransportError
        A connect endpoint refuses this node (wrong user or password, untrusted certificate,
        another run on it), said in one line about :data:`REFUSAL_CHECK_S` plus a probe after
        the start.
    """
    session.announce()
    hellos = session.hellos
    timeout_s = session.timeout_s if timeout_s is None else float(timeout_s)
    start = time.monotonic()
    deadline = start + timeout_s
    next_hello = next_query = start
    next_report = start + report_every_s
    next_probe = start + REFUSAL_CHECK_S
    while True:
        if poll is not None:
            poll()
        session.check_peers()
        awaited = (*session.peers, *session.await_also)
        missing = hellos.missing(awaited)
        unmatched = session.unmatched()
        alive = session.alive()
        unseen = [p for p in awaited if p not in alive]
        now = time.monotonic()
        if not missing and not unmatched and not unseen:
            hellos.say()
            return now - start
        if now >= next_hello:
            hellos.say()
            next_hello = now + HELLO_S
        if unseen and not missing and now >= next_query:
            session.query_liveliness()
            next_query = now + 5 * HELLO_S
        absent = [p for p in awaited if p in missing or p in unseen]
        if session.connect and now >= next_probe and any(p in session.peers for p in absent):
            _refused(session)
            next_probe = time.monotonic() + REFUSAL_RECHECK_S
        if report is not None and now >= next_report and absent:
            report(absent, now - start)
            next_report = now + report_every_s
        if now >= deadline:
            if absent:
                raise WaitTimeout(
                    f"{session.name}: no {', '.join(absent)} node of run {session.run_id} appeared within "
                    f"{timeout_s:g} s; start it with the same --run-id and check --listen/--connect"
                )
            raise WaitTimeout(
                f"{session.name}: nobody subscribes to {', '.join(unmatched)} of run {session.run_id} "
                f"after {timeout_s:g} s"
            )
        time.sleep(0.002)


def _refused(session: NodeSession) -> None:
    """Raise :class:`TransportError` with the reason if a connect endpoint of ``session`` refuses
    it for good (an endpoint where nothing listens yet may still start)."""
    for refusal in refusals(session.connect, session.transport, session.run_id):
        if refusal.final:
            raise TransportError(f"{session.name}: {refusal.reason}")
