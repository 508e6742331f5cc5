"""zenoh sessions of the run's nodes: safe defaults, liveliness, a start barrier, timed waits.

The only package that imports zenoh, in four rooms:

- :mod:`.config` - the zenoh configuration of a node: endpoints, safe defaults, TLS and
  user/password files;
- :mod:`.barrier` - the start barrier (``Hello`` messages until every peer has heard this node);
- :mod:`.session` - :class:`NodeSession`: declarations, liveliness, the run's description,
  the receive path and its timed waits;
- :mod:`.refusal` - why an endpoint does not let a node in (credentials, certificate, another
  run), in one line.

zenoh's receive runtime gets one worker thread (``ZENOH_RUNTIME``, unless the environment
sets it): on two CPUs a second one only adds wake-ups across CPUs.
"""
from __future__ import annotations

import os

# Before zenoh starts its runtime (at the first session): one receive worker thread.
os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")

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
    "Refusal", "free_port", "refusals", "node_key", "session_config",
]
