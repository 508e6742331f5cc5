"""The zenoh transport: safe defaults, exact payloads, the start barrier, a vanished peer.

Real zenoh sessions on 127.0.0.1 (no mocks).
"""
from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim import messages
from cosim.errors import PeerLostError, TransportError
from cosim.scenario import AuthConfig, TLSConfig, TransportConfig
from cosim.service.transport import NodeSession, free_port, session_config

pytestmark = pytest.mark.process


def _get(config, key):
    return json.loads(config.get_json(key))


def test_defaults_listen_on_loopback_only_without_multicast():
    config = session_config(TransportConfig())
    assert _get(config, "mode") == "peer"
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(config, "scouting/multicast/enabled") is False
    # Never exit_on_failure without a finite connect timeout (it can hang forever).
    assert _get(config, "connect/exit_on_failure") is False
    assert 0 < _get(config, "connect/timeout_ms") <= 10_000


def test_command_line_endpoints_replace_the_scenarios():
    transport = TransportConfig(listen=("tcp/10.0.0.1:7447",), connect=("tcp/10.0.0.2:7447",))
    assert _get(session_config(transport), "connect/endpoints") == ["tcp/10.0.0.2:7447"]
    config = session_config(transport, listen=["tcp/127.0.0.1:9000"], connect=["tcp/127.0.0.1:9001"])
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:9000"]
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:9001"]


def test_tls_and_user_password_reach_the_zenoh_config(tmp_path: Path):
    files = {name: tmp_path / name for name in ("ca.pem", "cert.pem", "key.pem", "pw", "dict")}
    for path in files.values():
        path.write_text("secret\n")
    # Shaped as PEM (session_config checks a listening node's certificate and key are), not real ones.
    files["cert.pem"].write_text("-----BEGIN CERTIFICATE-----\n-----END CERTIFICATE-----\n")
    files["key.pem"].write_text("-----BEGIN PRIVATE KEY-----\n-----END PRIVATE KEY-----\n")
    transport = TransportConfig(
        tls=TLSConfig(files["ca.pem"], files["cert.pem"], files["key.pem"], mtls=True),
        auth=AuthConfig("alice", files["pw"], files["dict"]),
    )
    config = session_config(transport)
    tls = _get(config, "transport/link/tls")
    assert tls["root_ca_certificate"] == str(files["ca.pem"])
    assert tls["listen_certificate"] == str(files["cert.pem"]) == tls["connect_certificate"]
    assert tls["enable_mtls"] is True
    usrpwd = _get(config, "transport/auth/usrpwd")
    assert (usrpwd["user"], usrpwd["password"], usrpwd["dictionary_file"]) == ("alice", "secret", str(files["dict"]))


def _pair(run_id: str, transport: TransportConfig = TransportConfig()):
    port = free_port()
    a = NodeSession(run_id, "plant", transport, [f"tcp/127.0.0.1:{port}"], [], peers=["controller"],
                    subscribe=["Control"])
    b = NodeSession(run_id, "controller", transport, [f"tcp/127.0.0.1:{free_port()}"], [f"tcp/127.0.0.1:{port}"],
                    peers=["plant"], subscribe=["PlantState"])
    return a, b


def test_payload_bytes_arrive_exactly_and_in_order():
    run_id = "t" + secrets.token_hex(4)
    a, b = _pair(run_id)
    with a, b:
        pub_a, pub_b = a.publisher("PlantState"), b.publisher("Control")
        b.announce()
        a.start_barrier(10.0)
        b.start_barrier(10.0)
        payloads = [bytes([i % 256]) * (1 + 37 * i) for i in range(50)]
        for p in payloads:
            pub_a.put(p)
        got = [b.receive(5.0) for _ in payloads]
        assert [g.message_type for g in got] == ["PlantState"] * len(payloads)
        assert [g.payload for g in got] == payloads
        pub_b.put(b"answer")
        reply = a.receive(5.0)
        assert (reply.message_type, reply.payload) == ("Control", b"answer")
        # Nothing else pending: a wait ends empty at its deadline.
        assert a.receive(0.05) is None


_THREADS_AFTER_AN_EXCHANGE = """
import json, os, secrets, sys
from cosim.scenario import TransportConfig
from cosim.service.transport import NodeSession, choose_runtime, free_port
choose_runtime(sys.argv[1] == "realtime")
run_id, port = "t" + secrets.token_hex(4), free_port()
a = NodeSession(run_id, "plant", TransportConfig(), [f"tcp/127.0.0.1:{port}"], [], peers=["controller"],
                subscribe=["Control"])
b = NodeSession(run_id, "controller", TransportConfig(), [f"tcp/127.0.0.1:{free_port()}"],
                [f"tcp/127.0.0.1:{port}"], peers=["plant"], subscribe=["PlantState"])
with a, b:
    pub = a.publisher("PlantState")
    b.publisher("Control")
    b.announce()
    a.start_barrier(10.0)
    b.start_barrier(10.0)
    pub.put(b"state")
    assert b.receive(5.0).payload == b"state"
    names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
print(json.dumps(names))
"""


def _threads_after_an_exchange(mode: str, runtime: str | None = None) -> set[str]:
    """The kinds of thread (``net``, ``rx``, ...) of a fresh process whose node of a ``mode`` run
    received a sample; ``runtime``: the environment's ZENOH_RUNTIME, else none."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    env.update({} if runtime is None else {"ZENOH_RUNTIME": runtime})
    out = subprocess.run([sys.executable, "-c", _THREADS_AFTER_AN_EXCHANGE, mode], capture_output=True, text=True,
                         env=env, timeout=120, check=True).stdout
    return {name.split("-")[0] for name in json.loads(out.strip().splitlines()[-1])}


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="thread names are read from /proc")
def test_the_receive_path_runs_on_the_network_runtime_alone_in_lockstep_only():
    """In lockstep a process that has received samples has network-runtime threads and none of a
    receive or accept runtime of its own (one thread switch less per message); in real time,
    or where the environment names its own runtimes, the receive runtime has its own."""
    lockstep = _threads_after_an_exchange("lockstep")
    assert "net" in lockstep and not {"rx", "acc"} & lockstep, lockstep
    assert "rx" in _threads_after_an_exchange("realtime")
    assert "rx" in _threads_after_an_exchange("lockstep", "(rx: (worker_threads: 2))")


def test_barrier_names_the_missing_node():
    session = NodeSession("t" + secrets.token_hex(4), "plant", TransportConfig(), peers=["controller"])
    with session, pytest.raises(TransportError, match="no controller node"):
        session.start_barrier(0.3)


def test_vanished_peer_is_reported_by_name_after_pending_samples():
    run_id = "t" + secrets.token_hex(4)
    a, b = _pair(run_id)
    with a:
        with b:
            pub = b.publisher("Control")
            b.announce()
            a.start_barrier(10.0)
            pub.put(b"last words")
            time.sleep(0.2)
        # b is closed: what it sent first is still delivered (the link keeps its order), then its
        # loss is reported. Generous caps: the order is what is checked, not the time.
        first = a.receive(10.0)
        assert first is not None and first.payload == b"last words"
        with pytest.raises(PeerLostError, match="controller node of run " + run_id):
            a.receive(10.0)
        assert a.lost == ("controller",)


def test_other_runs_are_invisible():
    run_a, run_b = "t" + secrets.token_hex(4), "t" + secrets.token_hex(4)
    port = free_port()
    listener = NodeSession(run_a, "controller", TransportConfig(), [f"tcp/127.0.0.1:{port}"], subscribe=["PlantState"])
    other = NodeSession(run_b, "plant", TransportConfig(), connect=[f"tcp/127.0.0.1:{port}"])
    with listener, other:
        pub = other.publisher("PlantState", required=False)
        # Linked first, so that nothing arriving means the run kept it out, not a missing link.
        other_zid, deadline = str(other._session.info.zid()), time.monotonic() + 30
        while other_zid not in {str(z) for z in listener._session.info.peers_zid()}:
            assert time.monotonic() < deadline, "the two sessions never linked"
            time.sleep(0.02)
        pub.put(messages.PlantState(run_id=run_b, k=0).SerializeToString())
        assert listener.receive(0.5) is None


class _LookedAt:
    """One of a session's receive channels, passed through; ``when_empty`` runs the first time it
    is found empty (to make samples arrive at that exact point of a receive)."""

    def __init__(self, channel, when_empty=None) -> None:
        self.channel, self.when_empty, self.taken = channel, when_empty, []

    def try_recv(self):
        if self.taken:
            return self.taken.pop(0)
        sample = self.channel.try_recv()
        if sample is None and self.when_empty is not None:
            when_empty, self.when_empty = self.when_empty, None
            when_empty()
        return sample


def test_a_state_put_before_the_end_of_run_is_received_before_it():
    # The race that once lost a real-time run's last state (the recorder then reported samples
    # missing): the controller looks at its PlantState channel (empty), the plant's last state
    # and its end-of-run both arrive, then it looks at its EndOfRun channel. Forced here: both
    # are put when the state channel is found empty, and the end-of-run is taken off its real
    # channel (so both are in, zenoh keeping the link's order) before receive looks there.
    run_id = "t" + secrets.token_hex(4)
    port = free_port()
    plant = NodeSession(run_id, "plant", TransportConfig(), [f"tcp/127.0.0.1:{port}"], [], peers=["controller"],
                        subscribe=["Control"])
    controller = NodeSession(run_id, "controller", TransportConfig(), [f"tcp/127.0.0.1:{free_port()}"],
                             [f"tcp/127.0.0.1:{port}"], peers=["plant"], subscribe=["PlantState", "EndOfRun"])
    with plant, controller:
        state_pub, end_pub = plant.publisher("PlantState"), plant.publisher("EndOfRun")
        controller.publisher("Control")
        controller.announce()
        plant.start_barrier(10.0)
        controller.start_barrier(10.0)
        state = messages.PlantState(run_id=run_id, k=7).SerializeToString()
        end = messages.end_of_run(run_id, 7, True, "completed", "completed 7 samples", "plant").SerializeToString()
        states, ends = controller._channels
        ends = _LookedAt(ends)

        def both_arrive() -> None:
            state_pub.put(state)
            end_pub.put(end)
            deadline = time.monotonic() + 10.0
            while (sample := ends.channel.try_recv()) is None:
                assert time.monotonic() < deadline, "the end-of-run never arrived"
                time.sleep(0.001)
            ends.taken.append(sample)

        controller._channels = [_LookedAt(states, both_arrive), ends]
        got = [controller.receive(5.0), controller.receive(5.0)]
        assert [(g.message_type, g.payload) for g in got] == [("PlantState", state), ("EndOfRun", end)]
