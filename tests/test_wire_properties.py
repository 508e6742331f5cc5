"""Malformed wire messages: the decoder and the nodes reject them, count them, and never apply them.

Property-based (hypothesis) on :func:`cosim.messages.decode`, then real nodes (plant,
controller) in a thread against a stand-in peer on a real zenoh session over 127.0.0.1 that
mixes garbage, messages of another run, wrong sequence numbers, wrong shapes and NaN into
the protocol.
"""
from __future__ import annotations

import dataclasses
import secrets
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim import messages
from cosim.errors import MessageError
from cosim.scenario import load_scenario
from cosim.service.nodes import controller as controller_node
from cosim.service.nodes import plant as plant_node
from cosim.service.nodes.common import NodeConfig
from cosim.service.transport import NodeSession, free_port
from plants.spec import open_plant

pytestmark = pytest.mark.process

TYPES = list(messages.SCHEMA)


def _valid(message_type: str, run_id: str = "run-1") -> bytes:
    message = messages.CLASSES[message_type](run_id=run_id)
    for name, type_, repeated in messages.SCHEMA[message_type]:
        if repeated:
            getattr(message, name).extend([1.5, -2.0, float("nan")])
        elif type_ == "double":
            setattr(message, name, 3.25)
        elif type_ in ("uint64", "uint32", "int64"):
            setattr(message, name, 7)
        elif type_ == "bool":
            setattr(message, name, True)
        elif name != "run_id":
            setattr(message, name, "text")
    return message.SerializeToString()


@settings(max_examples=400, deadline=None)
@given(message_type=st.sampled_from(TYPES), payload=st.binary(max_size=300))
def test_arbitrary_bytes_decode_or_raise_message_error(message_type, payload):
    try:
        message = messages.decode(message_type, payload)
    except MessageError:
        return
    # Whatever parsed is a message of that type that serializes again.
    assert type(message).DESCRIPTOR.name == message_type
    messages.decode(message_type, message.SerializeToString())


@settings(max_examples=300, deadline=None)
@given(message_type=st.sampled_from(TYPES), data=st.data())
def test_damaged_valid_messages_decode_or_raise_message_error(message_type, data):
    payload = bytearray(_valid(message_type))
    cut = data.draw(st.integers(0, len(payload)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(payload) - 1), st.integers(1, 255)), max_size=4))
    for index, mask in flips:
        payload[index] ^= mask
    try:
        messages.decode(message_type, bytes(payload[:cut]), run_id="run-1")
    except MessageError:
        pass


@settings(max_examples=200, deadline=None)
@given(message_type=st.sampled_from(TYPES), other=st.text(max_size=70))
def test_a_message_of_another_run_is_refused(message_type, other):
    payload = _valid(message_type, "run-1")
    if other == "run-1":
        assert messages.decode(message_type, payload, run_id=other).run_id == "run-1"
    else:
        with pytest.raises(MessageError, match="belongs to run"):
            messages.decode(message_type, payload, run_id=other)


@given(name=st.text(max_size=20).filter(lambda s: s not in messages.SCHEMA))
def test_unknown_message_types_are_refused(name):
    with pytest.raises(MessageError, match="unknown message type"):
        messages.decode(name, b"")


# --- the nodes ------------------------------------------------------------------------------


def _scenario(duration: float):
    scenario = load_scenario(None).with_overrides({"run.duration": duration})
    return dataclasses.replace(scenario, transport=dataclasses.replace(scenario.transport, timeout_s=10.0))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage=st.lists(st.tuples(st.sampled_from(["Control", "EndOfRun"]), st.binary(max_size=80)), min_size=1, max_size=8))
def test_the_plant_node_rejects_and_counts_garbage_and_applies_only_good_controls(garbage):
    scenario = _scenario(0.004)
    run_id = "w" + secrets.token_hex(4)
    port = free_port()
    config = NodeConfig(scenario, run_id, (f"tcp/127.0.0.1:{port}",), (), ("plant", "controller"))
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("result", plant_node.run(config)), daemon=True)
    thread.start()
    u = [0.25, -0.5]
    states = []
    with NodeSession(run_id, "controller", scenario.transport, [f"tcp/127.0.0.1:{free_port()}"],
                     [f"tcp/127.0.0.1:{port}"], peers=("plant",), subscribe=["PlantState", "EndOfRun"]) as standin:
        pubs = {t: standin.publisher(t, required=t == "Control") for t in ("Control", "EndOfRun")}
        standin.start_barrier(30.0)
        while True:
            received = standin.receive(10.0, check_peers=False)
            assert received is not None
            if received.message_type == "EndOfRun":
                try:  # the stand-in also hears its own garbage on that key
                    if messages.decode("EndOfRun", received.payload, run_id=run_id).node == "plant":
                        break
                except MessageError:
                    pass
                continue
            state = messages.decode("PlantState", received.payload, run_id=run_id)
            states.append(list(state.x))
            if state.k < config.samples:
                # Garbage before the good control of every sample but the last.
                for message_type, payload in garbage if state.k < config.samples - 1 else ():
                    pubs[message_type].put(payload)
                pubs["Control"].put(messages.Control(run_id=run_id, k=state.k, u=u).SerializeToString())
    thread.join(10.0)
    result = box["result"]
    assert result.ok and result.samples == config.samples == 4
    # Garbage on the control key is read before the good control (one FIFO): each is counted.
    # On the end-of-run key it is read while the plant waits, so some of the last batch may
    # still be pending when the run ends; none of it ends the run or is applied.
    on_control = sum(t == "Control" for t, _ in garbage) * (config.samples - 1)
    assert on_control <= result.rejected <= len(garbage) * (config.samples - 1)
    reference = open_plant(scenario.plant, scenario.base_dir)
    x = [reference.reset(scenario.x0, 0.0).tolist()]
    for _ in range(config.samples):
        x.append(reference.step(np.array(u), scenario.Ts).tolist())
    assert states == x


def test_the_controller_node_rejects_wrong_runs_sequence_numbers_and_shapes_and_survives_nan():
    from controller import make_controller

    scenario = _scenario(0.005)
    run_id = "w" + secrets.token_hex(4)
    port = free_port()
    config = NodeConfig(scenario, run_id, (f"tcp/127.0.0.1:{port}",), (), ("plant", "controller", "recorder"))
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("result", controller_node.run(config)), daemon=True)
    thread.start()

    def state(k, x, run=run_id):
        return messages.PlantState(run_id=run, k=k, t_ns=messages.sample_time_ns(k, config.scenario.Ts), x=list(x)).SerializeToString()

    xs = [[40.0, 40.0], [40.5, 39.8], [41.0, 39.5], [float("nan"), 39.0], [42.0, 39.0]]
    bad = [
        lambda k: b"\x08\xff\xff",                        # not a message
        lambda k: state(k, xs[k], run="another-run"),     # another run
        lambda k: state(k + 2, xs[k]),                    # a sequence number from the future
        lambda k: state(max(k - 1, 0) if k else 7, xs[k]),  # a stale or wrong one
        lambda k: state(k, [1.0, 2.0, 3.0]),              # the wrong shape
    ]
    controls, logged = [], []
    # The plant and the recorder as stand-ins: the plant gets the commands (k, u), the
    # recorder the full controls in the controller's log batches.
    recorder = NodeSession(run_id, "recorder", scenario.transport, [f"tcp/127.0.0.1:{free_port()}"],
                           [f"tcp/127.0.0.1:{port}"], peers=("controller",), subscribe=["LogBatch"])
    with recorder, NodeSession(run_id, "plant", scenario.transport, [f"tcp/127.0.0.1:{free_port()}"],
                               [f"tcp/127.0.0.1:{port}"], peers=("controller",), subscribe=["Control"]) as standin:
        recorder.announce()
        pub = standin.publisher("PlantState")
        end = standin.publisher("EndOfRun", required=False)
        standin.start_barrier(60.0)
        for k, x in enumerate(xs):
            for make in bad:
                pub.put(make(k))
            pub.put(state(k, x))
            received = standin.receive(10.0, check_peers=False)
            assert received is not None and received.message_type == "Control"
            controls.append(messages.decode("Control", received.payload, run_id=run_id))
        end.put(messages.EndOfRun(run_id=run_id, samples=len(xs), ok=True, reason="done", node="plant").SerializeToString())
        final = False
        while not final:
            received = recorder.receive(10.0, check_peers=False)
            assert received is not None, "the controller's final log batch never came"
            batch, records = messages.decode_batch(received.payload, run_id=run_id)
            logged += [r.decode() for r in records if r.message_type == "Control"]
            final = batch.final
    thread.join(10.0)
    result = box["result"]
    assert result.ok and result.samples == len(xs)
    assert result.rejected == len(bad) * len(xs)
    assert [c.k for c in controls] == [c.k for c in logged] == list(range(len(xs)))
    # Only the good states were applied: the same controller stepped in process on them agrees.
    reference = make_controller(scenario.problem, scenario.solver)
    for k, (x, control, full) in enumerate(zip(xs, controls, logged)):
        expected = reference.step(k * scenario.Ts, np.array(x))
        assert list(control.u) == list(full.u) == expected.u.tolist() and full.status == expected.status
    # The NaN state: still a finite control, flagged as a fallback with the solver's status.
    nan_control = logged[3]
    assert np.isfinite(nan_control.u).all() and nan_control.fallback and nan_control.status != "converged"
