"""Why an endpoint does not let this node in, in one line: probes of the socket, TLS and zenoh.

zenoh 1.10 reports a refused link (a wrong password, an untrusted certificate, plain TCP to a
TLS port) only as its connect retries timing out, in a message with Rust source paths, and a
peer session that links to an endpoint of another run just sees no node of its own. So a
node that stays alone asks, in order: does anything listen there (a TCP connect); for a
``tls/`` endpoint, does its certificate verify against the root CA (Python's ``ssl``, with
this node's client certificate under mutual TLS); for a ``tcp/`` one, does it speak TLS; does
a zenoh session with this node's settings link to it (``connect/exit_on_failure``, the
failure then being the zenoh handshake: user and password); and which runs' nodes it carries
(their liveliness tokens).
"""
from __future__ import annotations

import json
import socket
import ssl
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import zenoh

from cosim.scenario import TransportConfig
from cosim.service.transport.config import session_config

#: How long one probe's socket, TLS and zenoh steps each wait [s].
PROBE_TIMEOUT_S = 1.0


class Refusal:
    """Why ``endpoint`` does not let this node in.

    Attributes
    ----------
    endpoint : str
    reason : str
        One line, naming the endpoint and what to change.
    final : bool
        True when waiting cannot help (credentials, certificate, another run); False when
        nothing listens there yet (the peer may still start).
    """

    def __init__(self, endpoint: str, reason: str, final: bool) -> None:
        self.endpoint, self.reason, self.final = endpoint, reason, final

    def __repr__(self) -> str:
        return f"Refusal({self.endpoint!r}, {self.reason!r}, final={self.final})"


def probe(endpoint: str, transport: TransportConfig, run_id: str) -> Refusal | None:
    """Why ``endpoint`` refuses a session with ``transport``'s settings, or None if it links and
    carries run ``run_id`` (or no run yet: its nodes may still be announcing themselves).

    Endpoints other than ``tcp/`` and ``tls/`` are not probed (None).
    """
    proto, _, address = endpoint.partition("/")
    host, _, port_text = address.rpartition(":")
    host = host.strip("[]")
    if proto not in ("tcp", "tls") or not port_text.isdigit():
        return None
    try:
        sock = socket.create_connection((host, int(port_text)), timeout=PROBE_TIMEOUT_S)
    except ConnectionRefusedError:
        return Refusal(endpoint, f"nothing listens on {endpoint}", final=False)
    except OSError as exc:
        return Refusal(endpoint, f"{endpoint} is not reachable: {exc.strerror or 'timed out'}", final=False)
    with sock:
        refused = _tls_refusal(sock, host, endpoint, transport) if proto == "tls" else _speaks_tls(sock, host, endpoint)
    if refused is not None:
        return Refusal(endpoint, refused, final=True)
    return _zenoh_refusal(endpoint, transport, run_id)


def refusals(endpoints: Sequence[str], transport: TransportConfig, run_id: str) -> list[Refusal]:
    """:func:`probe` of each endpoint, at once; the endpoints that refuse, in the order given."""
    if not endpoints:
        return []
    with ThreadPoolExecutor(len(endpoints)) as pool:
        found = list(pool.map(lambda e: probe(e, transport, run_id), endpoints))
    return [r for r in found if r is not None]


def _tls_refusal(sock: socket.socket, host: str, endpoint: str, transport: TransportConfig) -> str | None:
    tls = transport.tls
    if tls is None:
        return (f"{endpoint} is a tls endpoint and no [transport.tls] root_ca was given to check it with "
                "(cosim view takes the run's scenario with --scenario)")
    context = ssl.create_default_context(cafile=str(tls.root_ca))
    if tls.mtls and tls.cert is not None and tls.key is not None:
        context.load_cert_chain(str(tls.cert), str(tls.key))
    try:
        with context.wrap_socket(sock, server_hostname=host) as wrapped:
            wrapped.settimeout(0.3)
            try:  # under TLS 1.3 a client certificate is refused after the handshake: an alert to read
                wrapped.recv(1)
            except (TimeoutError, socket.timeout):
                pass
    except ssl.SSLCertVerificationError as exc:
        return (f"the certificate of {endpoint} is not trusted: {exc.verify_message} against the root_ca "
                f"{tls.root_ca} ([transport.tls])")
    except ssl.SSLError as exc:
        text = str(exc).lower()
        if "certificate required" in text or "unknown ca" in text or "bad certificate" in text:
            given = "no client certificate was given" if tls.cert is None or not tls.mtls else \
                f"it does not trust the client certificate {tls.cert}"
            return (f"{endpoint} asks for a client certificate (mutual TLS) and {given} "
                    "([transport.tls] cert, key, mtls)")
        return f"the TLS handshake with {endpoint} failed: {exc.reason or text}"
    except (ConnectionError, TimeoutError, socket.timeout) as exc:
        return f"{endpoint} closed the TLS handshake ({type(exc).__name__}): is it a tls endpoint?"
    return None


def _speaks_tls(sock: socket.socket, host: str, endpoint: str) -> str | None:
    sock.settimeout(PROBE_TIMEOUT_S / 3)  # a plain zenoh listener does not answer a ClientHello
    context = ssl.create_default_context()
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    try:
        with context.wrap_socket(sock, server_hostname=host):
            pass
    except (ssl.SSLError, OSError):
        return None  # no TLS there: a plain zenoh listener
    return f"{endpoint} speaks TLS: connect to tls/{endpoint.partition('/')[2]} with the scenario's [transport.tls]"


def _zenoh_refusal(endpoint: str, transport: TransportConfig, run_id: str) -> Refusal | None:
    config = session_config(transport, connect=[endpoint])
    for key, value in (("connect/exit_on_failure", True), ("connect/timeout_ms", int(PROBE_TIMEOUT_S * 1000))):
        config.insert_json5(key, json.dumps(value))
    try:
        session = zenoh.open(config)
    except zenoh.ZError:
        if transport.auth is None:
            return Refusal(endpoint, f"{endpoint} refused the zenoh handshake: it needs a user and password "
                                     "([transport.auth] user, password_file)", final=True)
        return Refusal(endpoint, f"{endpoint} refused the zenoh handshake: wrong user or password "
                                 f"(user {transport.auth.user!r}, [transport.auth] password_file)", final=True)
    with session:
        runs = set()
        for reply in session.liveliness().get("cosim/*/node/*", timeout=PROBE_TIMEOUT_S):
            if reply.ok is not None:
                runs.add(str(reply.ok.key_expr).split("/")[1])
    if runs and run_id not in runs:
        return Refusal(endpoint, f"no run {run_id} on {endpoint}: it carries run {', '.join(sorted(runs))}; "
                                 "check the run id", final=True)
    return None
