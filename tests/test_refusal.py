"""Why an endpoint refuses a node, in one line: the probes of ``cosim.service.transport.refusal``.

Real zenoh sessions on 127.0.0.1 with the suite's certificates and passwords (the ``creds``
fixture, :mod:`credentials`); each refused case must name its cause, never zenoh's Rust
source paths, and a node's start barrier must stop on it well before its timeout.
"""
from __future__ import annotations

import secrets
import shlex
import subprocess
import sys
import time

import pytest
from credentials import Credentials, secured_scenario, secured_transport

from cosim.errors import TransportError, WaitTimeout
from cosim.scenario import TLSConfig, TransportConfig
from cosim.service.transport import NodeSession, free_port, refusals
from cosim.service.transport.refusal import probe

pytestmark = pytest.mark.process

#: (the listener: mutual TLS?, the prober's settings, protocol, run id asked, words of the reason)
CASES = {
    "wrong password": (False, lambda c: secured_transport(c, wrong_password=True), "tls", None,
                       "refused the zenoh handshake: wrong user or password"),
    "no password": (False, lambda c: secured_transport(c, auth=False), "tls", None,
                    "refused the zenoh handshake: it needs a user and password"),
    "root CA that did not sign it": (False, lambda c: TransportConfig(tls=TLSConfig(c.impostor_cert)), "tls", None,
                                     "is not trusted"),
    "plain tcp to the tls port": (False, lambda c: secured_transport(c, tls=False, auth=False), "tcp", None,
                                  "speaks TLS: connect to tls/127.0.0.1:"),
    "mtls, no client certificate": (True, lambda c: secured_transport(c, mtls=True, client_cert=False), "tls", None,
                                    "asks for a client certificate (mutual TLS) and no client certificate was given"),
    "mtls, certificate of another CA": (True, lambda c: secured_transport(c, mtls=True, impostor=True), "tls", None,
                                        "asks for a client certificate (mutual TLS) and it does not trust"),
    "another run": (False, secured_transport, "tls", "other", "it carries run"),
}


def _listener(creds: Credentials, run_id: str, mtls: bool) -> tuple[NodeSession, str]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    node = NodeSession(run_id, "plant", secured_transport(creds, mtls=mtls), [endpoint], peers=["controller"])
    node.announce()
    return node, endpoint


@pytest.mark.parametrize("case", list(CASES))
def test_a_refused_endpoint_is_named_with_its_cause_in_one_line(creds, case):
    mtls, settings, proto, asked, words = CASES[case]
    run_id = "ref" + secrets.token_hex(3)
    node, endpoint = _listener(creds, run_id, mtls)
    with node:
        if case == "another run":  # the listener's liveliness token must be up to be seen
            assert probe(endpoint, secured_transport(creds), run_id) is None
        target = endpoint.replace("tls/", f"{proto}/")
        refusal = probe(target, settings(creds), asked or run_id)
    assert refusal is not None and refusal.final and refusal.endpoint == target
    assert words in refusal.reason and target in refusal.reason, refusal
    assert "\n" not in refusal.reason and ".rs:" not in refusal.reason


def test_a_right_peer_passes_and_an_empty_port_is_not_final(creds):
    run_id = "ref" + secrets.token_hex(3)
    node, endpoint = _listener(creds, run_id, mtls=True)
    empty = f"tcp/127.0.0.1:{free_port()}"
    with node:
        found = refusals([endpoint, empty], secured_transport(creds, mtls=True), run_id)
    assert [(r.endpoint, r.final) for r in found] == [(empty, False)]
    assert found[0].reason == f"nothing listens on {empty}"


def test_a_node_with_a_wrong_password_stops_its_barrier_on_the_refusal(creds):
    run_id = "ref" + secrets.token_hex(3)
    node, endpoint = _listener(creds, run_id, mtls=False)
    timeout_s = 60.0
    with node, NodeSession(run_id, "controller", secured_transport(creds, wrong_password=True),
                           [f"tcp/127.0.0.1:{free_port()}"], [endpoint], peers=["plant"]) as peer:
        with pytest.raises(TransportError) as raised:
            peer.start_barrier(timeout_s)
    assert not isinstance(raised.value, WaitTimeout), raised.value  # told why, not timed out
    assert str(raised.value) == (f"controller: {endpoint} refused the zenoh handshake: wrong user or password "
                                 "(user 'cosim', [transport.auth] password_file)")


@pytest.mark.parametrize("what", ["no cert and key", "no PEM key in the file"])
def test_a_tls_node_without_its_key_says_so_in_one_line(tmp_path, creds, what):
    path = secured_scenario(tmp_path / "secure.toml", creds)
    text = path.read_text()
    if what == "no cert and key":
        text = "\n".join(line for line in text.splitlines() if not line.startswith(("cert =", "key =")))
        expected = "needs this node's certificate and private key: give [transport.tls] cert and key"
    else:
        bad = tmp_path / "bad.key"
        bad.write_text("not a key\n")
        text = text.replace(f'key = "{creds.key}"', f'key = "{bad}"')
        expected = f"the TLS private key file '{bad}' holds no PEM private key"
    path.write_text(text)
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "plant", str(path), "--run-id", "nokey1",
                           "--listen", f"tls/127.0.0.1:{free_port()}", "--duration", "0.01"],
                          capture_output=True, text=True, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode != 0 and len(lines) == 1 and expected in lines[0], done.stderr
    assert ".rs:" not in done.stderr


def test_zenoh_errors_lose_their_rust_paths(tmp_path):
    # PEM markers around no key: past our own check, refused by zenoh, whose text names its .rs files.
    fake = tmp_path / "fake.pem"
    fake.write_text("-----BEGIN CERTIFICATE-----\n-----END CERTIFICATE-----\n"
                    "-----BEGIN PRIVATE KEY-----\n-----END PRIVATE KEY-----\n")
    config = TransportConfig(tls=TLSConfig(fake, fake, fake))
    with pytest.raises(TransportError) as raised:
        NodeSession("ref1", "plant", config, [f"tls/127.0.0.1:{free_port()}"], peers=())
    assert str(raised.value).startswith("plant: cannot open a zenoh session: ") and ".rs:" not in str(raised.value)


def test_probes_of_a_forked_run_over_tls_leave_its_nodes_running(tmp_path, creds):
    # A probe's TLS handshake closes at once; a node that then writes to it must not die (SIGPIPE).
    scenario = secured_scenario(tmp_path / "secure.toml", creds)
    run = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", str(scenario), "--duration", "0.1",
                            "--from-start", "--log", str(tmp_path / "run.mcap")],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        while not lines or "follow it live:" not in lines[-1]:
            line = run.stdout.readline()
            assert line, lines
            lines.append(line.rstrip())
        command = shlex.split(lines[-1].split("follow it live:", 1)[1])
        endpoints = command[command.index("--connect") + 1:-2:2]
        probes = 0
        deadline = time.monotonic() + 60  # the block is printed before the nodes listen
        while probes < len(endpoints) and time.monotonic() < deadline:
            for endpoint in endpoints:
                refusal = probe(endpoint, secured_transport(creds, auth=False), "nosuchrun")
                assert refusal is not None, endpoint
                probes += refusal.final
                assert not refusal.final or "refused the zenoh handshake" in refusal.reason, refusal
        assert probes >= len(endpoints)
        viewer = subprocess.run([sys.executable, "-m", "cosim.cli", *command[1:], "--save", str(tmp_path / "x.rrd"),
                                 "--timeout", "60"], capture_output=True, text=True, timeout=120)
        out, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0 and viewer.returncode == 0, "\n".join(lines) + out + viewer.stderr
