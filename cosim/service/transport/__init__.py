"""zenoh sessions of the run's nodes: safe defaults, liveliness, a start barrier, timed waits.

The only package that imports zenoh, in four rooms:

- :mod:`.config` - the zenoh configuration of a node: endpoints, safe defaults, TLS and
  user/password files;
- :mod:`.barrier` - the start barrier (``Hello`` messages until every peer has heard this node);
- :mod:`.session` - :class:`NodeSession`: declarations, liveliness, the run's description,
  the receive path and its timed waits;
- :mod:`.refusal` - why an endpoint does not let a node in (credentials, certificate, another
  run), in one line.

In lockstep zenoh's receive path runs on one thread (:data:`ZENOH_RUNTIME`, unless the
environment sets ``ZENOH_RUNTIME`` otherwise): the receive and accept runtimes hand their tasks over to the
network runtime, whose one worker thread then both waits on the sockets and reads them. With a
receive runtime of its own, each message woke the network runtime's thread first, which woke
the receive thread through an event file: one more thread switch per message. Measured on the
2-core machine (scratch runs), an empty zenoh ping-pong of two processes on one CPU, alternated
in the same minutes: 76-96 us a round trip against 102-114 us; the transport table of
benchmarks/cosim_throughput.txt compares the two in each turn. Real time keeps the receive
runtime of its own (:data:`ZENOH_RUNTIME_REALTIME`, :func:`choose_runtime`): with the one
thread, ``benchmarks/realtime.py`` of 10 s (scratch runs), five pairs alternated at load 0.9-1.5, missed
1-15 deadlines after 0.1 s (median 10) against 4-9 (median 5).
"""
from __future__ import annotations

import os

#: zenoh's runtimes in lockstep: one worker thread for the network, receive and accept runtimes' tasks.
ZENOH_RUNTIME = "(rx: (handover: net), acc: (handover: net), net: (worker_threads: 1))"
#: ... and in real time: a receive runtime of its own, with one worker thread.
ZENOH_RUNTIME_REALTIME = "(rx: (worker_threads: 1))"
# Before zenoh starts its runtime (at the first session).
os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)


def choose_runtime(realtime: bool) -> None:
    """zenoh's runtimes for a node of a lockstep (``realtime`` False) or real-time run, unless the
    environment sets ``ZENOH_RUNTIME`` to something else than these two (a user's own); in effect
    only before the process's first session."""
    if os.environ.get("ZENOH_RUNTIME") in (None, ZENOH_RUNTIME, ZENOH_RUNTIME_REALTIME):
        os.environ["ZENOH_RUNTIME"] = ZENOH_RUNTIME_REALTIME if realtime else ZENOH_RUNTIME


from cosim.service.transport.barrier import HELLO_S  # noqa: E402  (after the runtime's environment)
from cosim.service.transport.config import DEFAULT_LISTEN, LEASE_MS, OPEN_TIMEOUT_MS, free_port, session_config  # noqa: E402
from cosim.service.transport.refusal import Refusal, refusals  # noqa: E402
from cosim.service.transport.session import (  # noqa: E402
    CHANNEL_CAPACITY,
    INFO_TOPIC,
    LOSS_GRACE_S,
    NODES,
    PEER_CHECK_S,
    SLEEP_S,
    SPIN_S,
    InfoRequest,
    NodeSession,
    Publisher,
    Received,
    node_key,
)

__all__ = [
    "CHANNEL_CAPACITY", "DEFAULT_LISTEN", "HELLO_S", "INFO_TOPIC", "LEASE_MS", "LOSS_GRACE_S", "NODES",
    "OPEN_TIMEOUT_MS", "PEER_CHECK_S", "SLEEP_S", "SPIN_S", "InfoRequest", "NodeSession", "Publisher", "Received",
    "Refusal", "ZENOH_RUNTIME", "ZENOH_RUNTIME_REALTIME", "choose_runtime", "free_port", "refusals", "node_key", "session_config",
]
