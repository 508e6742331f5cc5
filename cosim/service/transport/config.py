"""The zenoh configuration of a node: safe defaults, its endpoints, TLS and user/password files.

A node's session is a peer session that listens only on explicit endpoints (loopback by
default), with multicast scouting off and no scouting delay at open, zenoh's low-latency
transport, a link lease and handshake timeouts that notice a frozen peer; the scenario's
``[transport.tls]`` and ``[transport.auth]`` become zenoh's settings here.
"""
from __future__ import annotations

import json
import re
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh

from cosim.errors import ConfigError
from cosim.scenario import TransportConfig

#: Loopback endpoint with an OS-picked port: where a node listens if told nothing.
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
#: Link lease [ms]: a peer silent this long (cable pulled, host frozen) is declared gone.
#: A killed process closes its sockets, which is noticed at once. 1 s was too short: in a
#: soak on a 2-core machine at load 10 a starved but healthy recorder was declared gone.
LEASE_MS = 2000
#: Timeout of a link handshake (TCP, TLS and authentication included) [ms].
OPEN_TIMEOUT_MS = 1000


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
    _check_tls_files(transport, listen)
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


def _check_tls_files(transport: TransportConfig, listen: Sequence[str]) -> None:
    """A node that listens on TLS has its certificate and a PEM private key (zenoh's own error
    says so with Rust source paths)."""
    secure = [e for e in listen if e.split("/", 1)[0] in ("tls", "quic")]
    tls = transport.tls
    if not secure and not (tls is not None and tls.mtls):
        return
    if tls is None or tls.cert is None or tls.key is None:
        raise ConfigError(f"listening on {secure[0] if secure else 'mutual TLS'} needs this node's certificate and "
                          "private key: give [transport.tls] cert and key")
    for path, marker, what in ((tls.cert, "CERTIFICATE-----", "certificate"),
                               (tls.key, "PRIVATE KEY-----", "private key")):
        try:
            text = Path(path).read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            raise ConfigError(f"cannot read the TLS {what} file {str(path)!r}: {exc.strerror}") from exc
        if marker not in text:
            raise ConfigError(f"the TLS {what} file {str(path)!r} holds no PEM {what}")


def plain_error(exc: Exception) -> str:
    """zenoh's error text without the Rust source locations it carries (`` at /…/x.rs:42.``)."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip()


def _password(path: Path) -> str:
    try:
        password = Path(path).read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise ConfigError(f"cannot read the password file {str(path)!r}: {exc.strerror}") from exc
    if not password:
        raise ConfigError(f"the password file {str(path)!r} is empty")
    return password
