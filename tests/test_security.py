"""Security of the zenoh links: loopback-only defaults, TLS, user/password and mutual-TLS authentication.

Certificates are generated for the suite with the ``cryptography`` package (the ``creds``
fixture, :mod:`credentials`: a CA, a node certificate for 127.0.0.1, and an impostor CA).
Real zenoh sessions and node processes on 127.0.0.1; a peer without credentials must never
see the run's liveliness or samples.
"""
from __future__ import annotations

import os
import secrets
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest
from credentials import secured_scenario, secured_transport
from helpers import hand_commands, in_process, reap, start

from cosim.log.reader import read_log
from cosim.scenario import TransportConfig, load_scenario
from cosim.service.transport import NodeSession, free_port

pytestmark = pytest.mark.process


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
    ports, plant, controller = _secured_pair(run_id, secured_transport(creds, mtls=server == "mtls"))
    with plant, controller:
        state = plant.publisher("PlantState")
        controller.publisher("Control")
        controller.announce()
        plant.start_barrier(10.0)
        # The intruder listens on plain tcp (it may have no certificate to listen with) and knocks
        # at both nodes (given one, zenoh's gossip was seen not to link the other on a loaded machine).
        peer = NodeSession(run_id, "recorder", secured_transport(creds, **settings), [f"tcp/127.0.0.1:{free_port()}"],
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


def test_a_run_over_tls_with_authentication_works_end_to_end(tmp_path, creds):
    scenario = load_scenario(secured_scenario(tmp_path / "secure.toml", creds, mtls=True), {"run.duration": 0.1})
    run_id = "sec" + os.urandom(3).hex()
    log = tmp_path / "secure.mcap"
    commands, _ = hand_commands(scenario, tmp_path, run_id, log)
    commands = {n: [a.replace("tcp/127.0.0.1", "tls/127.0.0.1") for a in c] for n, c in commands.items()}
    assert all(any(a.startswith("tls/") for a in c) for c in commands.values())
    procs = start(commands)
    try:
        outs = {n: p.communicate(timeout=90) for n, p in procs.items()}
    finally:
        reap(procs)
    assert all(p.returncode == 0 for p in procs.values()), {n: o[1][-500:] for n, o in outs.items()}
    ref = in_process(scenario)
    run = read_log(log)
    assert np.array_equal(run.x, ref.x) and np.array_equal(run.u[:100], ref.u)
