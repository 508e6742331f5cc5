"""Security of the zenoh links: loopback-only defaults, TLS, user/password and mutual-TLS authentication.

Certificates are generated for the test with the ``cryptography`` package (a CA, a node
certificate for 127.0.0.1, and an impostor CA). Real zenoh sessions and node processes on
127.0.0.1; a peer without credentials must never see the run's liveliness or samples.
"""
from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil
import pytest

from cosim.log.reader import read_log
from cosim.scenario import AuthConfig, TLSConfig, TransportConfig, load_scenario
from cosim.service.launch import node_commands
from cosim.service.transport import NodeSession, free_port

x509 = pytest.importorskip("cryptography.x509", reason="the cryptography package generates the test certificates")
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import NameOID  # noqa: E402

PASSWORD = "correct horse battery staple"


@dataclass(frozen=True)
class Credentials:
    ca: Path
    cert: Path
    key: Path
    impostor_cert: Path
    impostor_key: Path
    password: Path
    wrong_password: Path
    dictionary: Path


def _name(cn: str):
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _issue(subject: str, issuer_key, issuer_name, key, *, ca: bool):
    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (
        x509.CertificateBuilder().subject_name(_name(subject)).issuer_name(issuer_name or _name(subject))
        .public_key(key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if not ca:
        builder = builder.add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
    return builder.sign(issuer_key, hashes.SHA256())


def _pem(cert) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _key_pem(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


@pytest.fixture(scope="module")
def creds(tmp_path_factory) -> Credentials:
    d = tmp_path_factory.mktemp("creds")
    ca_key, node_key, rogue_ca_key, rogue_key = (ec.generate_private_key(ec.SECP256R1()) for _ in range(4))
    ca = _issue("cosim test CA", ca_key, None, ca_key, ca=True)
    rogue_ca = _issue("impostor CA", rogue_ca_key, None, rogue_ca_key, ca=True)
    files = {
        "ca": _pem(ca), "cert": _pem(_issue("cosim node", ca_key, ca.subject, node_key, ca=False)),
        "key": _key_pem(node_key),
        "impostor_cert": _pem(_issue("cosim node", rogue_ca_key, rogue_ca.subject, rogue_key, ca=False)),
        "impostor_key": _key_pem(rogue_key),
        "password": f"{PASSWORD}\n".encode(), "wrong_password": b"guess\n",
        "dictionary": f"cosim:{PASSWORD}\n".encode(),
    }
    paths = {}
    for name, data in files.items():
        paths[name] = d / f"{name}.pem"
        paths[name].write_bytes(data)
    return Credentials(**paths)


def _listening(pid: int) -> list[tuple[str, str, int]]:
    """(kind, address, port) of every listening TCP or bound UDP socket of process ``pid``."""
    sockets = []
    for conn in psutil.Process(pid).net_connections(kind="inet"):
        if conn.type == 1 and conn.status == psutil.CONN_LISTEN:  # SOCK_STREAM
            sockets.append(("tcp", conn.laddr.ip, conn.laddr.port))
        elif conn.type == 2 and not conn.raddr:  # SOCK_DGRAM, not connected
            sockets.append(("udp", conn.laddr.ip, conn.laddr.port))
    return sockets


def test_a_default_node_listens_on_loopback_only_and_does_not_scout(tmp_path):
    # A node started by hand with no --listen, as a user would on a shared host.
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "plant", "--run-id", "sec" + secrets.token_hex(3), "--duration", "0.01"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 30
        sockets = []
        while not sockets and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            sockets = _listening(proc.pid)
    finally:
        proc.kill()
        proc.wait()
    assert sockets, "the node never listened"
    assert all(address == "127.0.0.1" for _, address, _ in sockets), sockets
    # No multicast scouting socket (zenoh's is UDP port 7446 on all interfaces).
    assert not [s for s in sockets if s[0] == "udp"], sockets


def _transport(creds: Credentials, *, tls: bool = True, auth: bool = True, mtls: bool = False,
               impostor: bool = False, wrong_password: bool = False, client_cert: bool = True) -> TransportConfig:
    cert, key = (creds.impostor_cert, creds.impostor_key) if impostor else (creds.cert, creds.key)
    if not client_cert:
        cert = key = None
    return TransportConfig(
        timeout_s=5.0,
        tls=TLSConfig(creds.ca, cert, key, mtls=mtls and client_cert) if tls else None,
        auth=AuthConfig("cosim", creds.wrong_password if wrong_password else creds.password, creds.dictionary)
        if auth else None,
    )


def _secured_pair(run_id: str, transport: TransportConfig, proto: str = "tls"):
    """The plant and controller sessions and their two ports."""
    ports = (free_port(), free_port())
    plant = NodeSession(run_id, "plant", transport, [f"{proto}/127.0.0.1:{ports[0]}"], peers=["controller"],
                        subscribe=["Control"])
    controller = NodeSession(run_id, "controller", transport, [f"{proto}/127.0.0.1:{ports[1]}"],
                             [f"{proto}/127.0.0.1:{ports[0]}"], peers=["plant"], subscribe=["PlantState"])
    return ports, plant, controller


#: (server side, intruder's settings, protocol the intruder connects with)
CASES = {
    "plain tcp to the tls port": ("usrpwd", dict(tls=False, auth=False), "tcp"),
    "tls without user/password": ("usrpwd", dict(auth=False), "tls"),
    "tls with a wrong password": ("usrpwd", dict(wrong_password=True), "tls"),
    "right user/password (control)": ("usrpwd", dict(), "tls"),
    "mtls, certificate of another CA": ("mtls", dict(mtls=True, impostor=True), "tls"),
    "mtls, no client certificate": ("mtls", dict(mtls=True, client_cert=False), "tls"),
    "mtls, right certificate (control)": ("mtls", dict(mtls=True), "tls"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_peer_without_credentials_never_sees_the_run(creds, case):
    server, settings, proto = CASES[case]
    run_id = "sec" + secrets.token_hex(3)
    # mTLS alone authenticates in the mtls cases: the intruders there know the password.
    ports, plant, controller = _secured_pair(run_id, _transport(creds, mtls=server == "mtls"))
    with plant, controller:
        state = plant.publisher("PlantState")
        controller.publisher("Control")
        controller.announce()
        plant.start_barrier(10.0)
        # The intruder listens on plain tcp (it may have no certificate to listen with) and knocks
        # at both nodes (given one, zenoh's gossip was seen not to link the other on a loaded machine).
        peer = NodeSession(run_id, "recorder", _transport(creds, **settings), [f"tcp/127.0.0.1:{free_port()}"],
                           [f"{proto}/127.0.0.1:{port}" for port in ports], subscribe=["PlantState"])
        with peer:
            if case.endswith("(control)"):
                # A legitimate peer gets in: wait for it (a generous cap), then for a sample.
                seen = _alive_within(peer, {"plant", "controller"}, 30.0)
                got = _receive_while_publishing(peer, state, 30.0)
                assert got is not None and got.payload == b"sample" and {"plant", "controller"} <= seen
            else:
                time.sleep(1.0)  # several connect retries, each refused
                state.put(b"sample")
                got, seen = peer.receive(1.0, check_peers=False), peer.alive()
                assert got is None and not seen & {"plant", "controller"}
            # The authenticated peer always gets it.
            assert controller.receive(10.0).payload == b"sample"


def _receive_while_publishing(session: NodeSession, publisher, timeout_s: float):
    """The first sample ``session`` receives while ``publisher`` repeats one every 0.1 s (a put
    made before the subscriber is known is lost, so one put alone would race the link)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        publisher.put(b"sample")
        got = session.receive(0.1, check_peers=False)
        if got is not None:
            return got
    return None


def _alive_within(session: NodeSession, nodes: set[str], timeout_s: float) -> frozenset[str]:
    """The nodes ``session`` sees alive, waiting up to ``timeout_s`` for all of ``nodes``
    (liveliness of a node it is not connected to directly arrives through the others)."""
    deadline = time.monotonic() + timeout_s
    seen = session.alive()
    while not nodes <= seen and time.monotonic() < deadline:
        time.sleep(0.05)
        seen = session.alive()
    return seen


def _scenario(tmp_path: Path, creds: Credentials, mtls: bool) -> Path:
    from importlib import resources

    text = resources.files("cosim.scenario").joinpath("shipped", "paper.toml").read_text()
    head, tail = text.split("[transport]\n", 1)
    transport = f'''[transport]
timeout_s = 10.0

[transport.tls]
root_ca = "{creds.ca}"
cert = "{creds.cert}"
key = "{creds.key}"
mtls = {"true" if mtls else "false"}

[transport.auth]
user = "cosim"
password_file = "{creds.password}"
dictionary_file = "{creds.dictionary}"

[log]{tail.split("[log]", 1)[1]}'''
    path = tmp_path / "secure.toml"
    path.write_text(head + transport)
    return path


def test_a_run_over_tls_with_authentication_works_end_to_end(tmp_path, creds):
    from controller import make_controller
    from cosim.inprocess import closed_loop
    from plants.spec import open_plant

    scenario = _scenario(tmp_path, creds, mtls=True)
    ports: dict[str, int] = {}
    while len(set(ports.values())) < 3:
        ports = {node: free_port() for node in ("plant", "controller", "recorder")}
    run_id = "sec" + os.urandom(3).hex()
    log = tmp_path / "secure.mcap"
    commands = node_commands(load_scenario(scenario, {"run.duration": 0.1}), run_id, log, ports)
    commands = {n: [a.replace("tcp/127.0.0.1", "tls/127.0.0.1") for a in c] for n, c in commands.items()}
    assert all(any(a.startswith("tls/") for a in c) for c in commands.values())
    procs = {n: subprocess.Popen(c, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for n, c in commands.items()}
    try:
        outs = {n: p.communicate(timeout=90) for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    assert all(p.returncode == 0 for p in procs.values()), {n: o[1][-500:] for n, o in outs.items()}
    loaded = load_scenario(scenario).with_overrides({"run.duration": 0.1})
    ref = closed_loop(make_controller(loaded.problem, loaded.solver), open_plant(loaded.plant, loaded.base_dir),
                   loaded.x0, loaded.duration, loaded.Ts)
    run = read_log(log)
    assert np.array_equal(run.x, ref.x) and np.array_equal(run.u[:100], ref.u)
