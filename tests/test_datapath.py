"""The data path: log batches off the critical path, the start barrier, the run's end, the chunks.

Real zenoh sessions and node processes on loopback, real MCAP files.
"""
from __future__ import annotations

import itertools
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import hand_commands, in_process, reap, start
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from controller.result import ControlResult
from cosim import messages
from cosim.errors import MessageError
from cosim.inprocess import simulate
from cosim.log.reader import read_log
from cosim.scenario import load_scenario
from cosim.service.cpus import node_cpus
from cosim.service.logbatch import MAX_BATCH_BYTES, LogBatcher
from cosim.service.nodes import recorder as recorder_node
from cosim.service.nodes.common import RESULT_PREFIX, NodeConfig, NodeResult
from cosim.service.transport import NODES, NodeSession, free_port

pytestmark = pytest.mark.process

Ts_NS = 1_000_000
BATCH_NS = 100_000_000  # the log batches' simulated time
CHUNK_NS = 1_000_000_000  # the MCAP chunks' ([log] chunk_duration)


@pytest.fixture(scope="module")
def loop():
    """The paper's scenario in process over 0.25 s (250 samples)."""
    scenario = load_scenario(None).with_overrides({"run.duration": 0.25})
    return scenario, in_process(scenario)


def _records(run_id: str, scenario, result) -> list[messages.Record]:
    """The log records of an in-process run, in the order the controller node keeps them."""
    out = []
    K = len(result.results)
    for k in range(K + 1):
        t_ns = messages.sample_time_ns(k, scenario.Ts)
        held = None if k == 0 else result.u[k - 1]
        out.append(messages.Record("PlantState", t_ns, messages.plant_state(
            run_id, k, scenario.Ts, result.x[k], held_control=held).SerializeToString()))
        if k < K:
            step = result.results[k]
            out.append(messages.Record("Control", t_ns, messages.control(run_id, k, scenario.Ts, step).SerializeToString()))
            out.append(messages.Record("HorizonSolution", t_ns, messages.horizon_bytes(run_id, k, scenario.Ts, step)))
    return out


# --- messages -----------------------------------------------------------------------------


def test_horizon_bytes_are_protobufs_own_encoding(loop):
    scenario, result = loop
    for k in (0, 1, 17, 120, len(result.results) - 1):
        step = result.results[k]
        assert messages.horizon_bytes("r1", k, scenario.Ts, step) == \
            messages.horizon("r1", k, scenario.Ts, step).SerializeToString()


def _long_horizon(nx: int, N: int) -> ControlResult:
    """A control result of a long horizon (nx states and inputs, N intervals), its numbers random."""
    rng = np.random.default_rng(7)
    return ControlResult(
        u=rng.normal(size=nx), status="converged", message="warm start converged", iterations=3, residual=1e-11,
        solve_time_ns=5, fallback=False, cost=2.5, candidate="warm", t=1e-3 * np.arange(N + 1),
        x=rng.normal(size=(N + 1, nx)), lam=rng.normal(size=(N + 1, nx)), u_hat=rng.normal(size=(N + 1, nx)),
        x_ref=rng.normal(size=nx), constraint=rng.normal(size=3), predicted_margin=0.25)


@pytest.mark.parametrize("name", ["paper_keepout", "paper_keepout_noise_ekf", "unicycle_obstacle"])
def test_a_packed_sample_expands_to_the_bytes_of_the_control_and_horizon_encoders(name):
    """The controller node packs each sample's Control and HorizonSolution as numbers; the
    reader's expansion must give the bytes :func:`messages.control` and
    :func:`messages.horizon_bytes` make (the wall time is the packer's, stamped when it packs)."""
    scenario = load_scenario(name).with_overrides({"run.duration": 0.2})
    steps = [*in_process(scenario).results, _long_horizon(nx=16, N=35)]
    steps[1].predicted_margin = float("nan")  # a margin left to the reader: none in the Control
    statuses = set()
    for k, step in enumerate(steps):
        sample = messages.control_sample(k, scenario.Ts, step, solve_time_ns=4321 + k)
        payload = messages.log_batch("r1", "controller", 0, [messages.Record(messages.CONTROL_SAMPLE, 7, sample)])
        _, (control, horizon) = messages.decode_batch(payload, run_id="r1")
        expected = messages.control("r1", k, scenario.Ts, step, solve_time_ns=4321 + k)
        expected.wall_time_ns = control.decode().wall_time_ns
        assert control == messages.Record("Control", 7, expected.SerializeToString())
        assert horizon == messages.Record("HorizonSolution", 7, messages.horizon_bytes("r1", k, scenario.Ts, step))
        statuses.add((step.status, step.candidate, np.isnan(step.predicted_margin)))
    assert len(statuses) >= 2
    broken = messages.log_batch("r1", "controller", 0, [messages.Record(messages.CONTROL_SAMPLE, 7, sample[:-8])])
    with pytest.raises(MessageError, match="cannot be unpacked"):
        messages.decode_batch(broken)


def test_the_command_carries_k_and_u_and_decodes_as_a_control(loop):
    scenario, result = loop
    step = result.results[5]
    control = messages.decode("Control", messages.command("r1", 5, scenario.Ts, step.u), run_id="r1")
    assert (control.k, control.t_ns, list(control.u)) == (5, 5 * Ts_NS, step.u.tolist())


def test_a_batch_gives_back_its_records_byte_for_byte_and_refuses_inconsistent_ones(loop):
    scenario, result = loop
    records = _records("r1", scenario, result)[:30]
    payload = messages.log_batch("r1", "controller", 3, records, final=True, solve_time_ns=[5, 7], fallbacks=1)
    batch, back = messages.decode_batch(payload, run_id="r1")
    assert back == records and (batch.seq, batch.final, list(batch.solve_time_ns), batch.fallbacks) == (3, True, [5, 7], 1)
    assert [r.decode().k for r in back[:3]] == [0, 0, 0]
    with pytest.raises(MessageError, match="belongs to run"):
        messages.decode_batch(payload, run_id="other")
    broken = messages.LogBatch(run_id="r1", types=["Control"], t_ns=[0, 1], records=[b""]).SerializeToString()
    with pytest.raises(MessageError, match="must be equal"):
        messages.decode_batch(broken)
    alien = messages.LogBatch(run_id="r1", types=["Hello"], t_ns=[0], records=[b""]).SerializeToString()
    with pytest.raises(MessageError, match="unknown record types"):
        messages.decode_batch(alien)


def test_a_log_written_before_batches_existed_still_reads(tmp_path, loop):
    """A log as the recorder wrote it before batches: one MCAP message per zenoh message, in
    arrival order (the controller's lagging), chunked by size, so chunks overlap in time."""
    scenario, result = loop
    K = len(result.results)
    records = _records("old", scenario, result)
    states = [r for r in records if r.message_type == "PlantState"]
    answers = [r for r in records if r.message_type != "PlantState"]
    arrival = []
    for i, state in enumerate(states):  # the controller's messages arrive ~30 samples late
        arrival.append(state)
        arrival += answers[2 * (i - 30): 2 * (i - 29)] if i >= 30 else []
    arrival += answers[2 * (K - 29):]
    arrival.append(messages.Record("EndOfRun", K * Ts_NS, messages.end_of_run(
        "old", K, True, "completed", "completed", "plant").SerializeToString()))
    assert sorted(arrival) == sorted(records + arrival[-1:])
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, chunk_size=20_000)
        writer.start()
        channels = {}
        for name in messages.SCHEMA:
            schema_id = writer.register_schema(name=messages.full_name(name), encoding="protobuf",
                                               data=messages.file_descriptor_set())
            channels[name] = writer.register_channel(topic=messages.key("old", name), message_encoding="protobuf",
                                                     schema_id=schema_id)
        for i, r in enumerate(arrival):
            writer.add_message(channels[r.message_type], log_time=r.t_ns, data=r.payload, publish_time=r.t_ns, sequence=i)
        writer.finish()
    log = read_log(path)
    np.testing.assert_array_equal(log.x, result.x)
    np.testing.assert_array_equal(log.u[:K], result.u)
    np.testing.assert_array_equal(log.x_hat[:K], np.array([r.x for r in result.results]))
    assert log.end is not None and log.end.ok and log.end.samples == K


# --- the batcher and the recorder over real zenoh -----------------------------------------


def _recorder_in_thread(scenario, run_id: str, log: Path, port: int):
    config = NodeConfig(dataclass_replace_log(scenario, log), run_id, (f"tcp/127.0.0.1:{port}",), (), NODES)
    box: dict[str, NodeResult] = {}
    thread = threading.Thread(target=lambda: box.setdefault("result", recorder_node.run(config)), daemon=True)
    thread.start()
    return thread, box


def dataclass_replace_log(scenario, log: Path):
    import dataclasses

    return dataclasses.replace(scenario, log=dataclasses.replace(scenario.log, path=log))


def _standin(run_id: str, name: str, scenario, port: int, publishes: str) -> NodeSession:
    session = NodeSession(run_id, name, scenario.transport, [f"tcp/127.0.0.1:{free_port()}"],
                          [f"tcp/127.0.0.1:{port}"], peers=("recorder",))
    session.publisher(publishes)
    return session


def test_the_recorder_logs_a_stream_that_ends_after_the_plant_ended(tmp_path, loop):
    """The plant's end-of-run first, the controller's batches afterwards: nothing is lost at the end."""
    scenario, result = loop
    run_id, port, log = "t" + secrets.token_hex(4), free_port(), tmp_path / "run.mcap"
    thread, box = _recorder_in_thread(scenario, run_id, log, port)
    K = len(result.results)
    plant = _standin(run_id, "plant", scenario, port, "EndOfRun")
    controller = _standin(run_id, "controller", scenario, port, "LogBatch")
    with plant, controller:
        end_pub, batch_pub = plant.publisher("EndOfRun"), controller.publisher("LogBatch")
        plant.start_barrier(60.0)
        controller.start_barrier(60.0)
        end_pub.put(messages.end_of_run(run_id, K, True, "completed", "completed", "plant").SerializeToString())
        time.sleep(0.3)  # the controller's stream is still under way when the plant's end arrives
        batcher = LogBatcher(batch_pub, run_id, "controller", CHUNK_NS)
        for r in _records(run_id, scenario, result):
            if r.message_type == "PlantState":
                batcher.state(r.t_ns, r.payload, r.t_ns // Ts_NS, False)
            elif r.message_type == "Control":
                k = r.t_ns // Ts_NS
                batcher.control(r.t_ns, messages.control_sample(k, scenario.Ts, result.results[k], solve_time_ns=1000),
                                1000, False)
                batcher.send_if_due(r.t_ns + Ts_NS)
        batcher.flush(final=True)
        thread.join(60.0)
    assert box["result"].ok, box["result"].message
    run = read_log(log)
    np.testing.assert_array_equal(run.x, result.x)
    np.testing.assert_array_equal(run.u[:K], result.u)
    assert run.end is not None and run.end.ok and run.end.samples == K


@pytest.mark.parametrize("background, due", [(False, True), (True, True), (False, False)])
def test_a_batch_stays_within_one_zenoh_message_and_a_chunk(loop, background, due):
    """Long horizons make large samples: the batcher splits a chunk rather than exceed what the
    low-latency transport carries in one message (a larger one would close the link). Published
    from a thread of its own (real time), the batches come in the same order, the last one
    sent before the final flush returns. Split before a sample (``due``) or while it is kept
    (not: no sample told it was coming)."""
    run_id, port = "t" + secrets.token_hex(4), free_port()
    scenario = loop[0]
    sender = NodeSession(run_id, "controller", scenario.transport, [f"tcp/127.0.0.1:{port}"], [], peers=("recorder",))
    receiver = NodeSession(run_id, "recorder", scenario.transport, [f"tcp/127.0.0.1:{free_port()}"],
                           [f"tcp/127.0.0.1:{port}"], peers=("controller",), subscribe=["LogBatch"])
    with sender, receiver:
        batcher = LogBatcher(sender.publisher("LogBatch"), run_id, "controller", 2 * BATCH_NS, background=background)
        receiver.announce()
        sender.start_barrier(60.0)
        receiver.start_barrier(60.0)
        big = _long_horizon(nx=16, N=35)  # ~10 kB a sample
        for k in range(250):
            batcher.state(k * Ts_NS, b"s" * 60, k, False)
            batcher.control(k * Ts_NS, messages.control_sample(k, 1e-3, big, solve_time_ns=1), 1, False)
            if due:
                batcher.send_if_due((k + 1) * Ts_NS)
        batcher.flush(final=True)
        sent = []
        while not (sent and messages.decode_batch(sent[-1])[0].final):
            received = receiver.receive(60.0)
            assert received is not None and received.message_type == "LogBatch", "a batch was lost"
            sent.append(received.payload)
    batches = [messages.decode_batch(p)[0] for p in sent]
    assert max(len(p) for p in sent) <= MAX_BATCH_BYTES + 1024 and len(batches) > 3 * 2
    assert all(set(b.types) <= {"PlantState", messages.CONTROL_SAMPLE} for b in batches)
    assert [b.seq for b in batches] == list(range(len(batches)))
    # Every record once, in order; a batch holds records of one batch of simulated time, a chunk's last says chunk_end.
    times = [t for b in batches for t in b.t_ns]
    assert times == sorted(times) and len(times) == 500
    assert all(len({t // BATCH_NS for t in b.t_ns}) <= 1 for b in batches)
    # Chunks of two batches: the last batch of each says so, the one of 0.1 s before it does not.
    # (The final batch may come empty when the one before it was full: the end of the last chunk.)
    ends = [b.t_ns[-1] if b.t_ns else batches[i - 1].t_ns[-1] for i, b in enumerate(batches) if b.chunk_end]
    assert [t // (2 * BATCH_NS) for t in ends] == [0, 1]
    assert {t // BATCH_NS for t in ends} == {1, 2}


# --- whole runs ---------------------------------------------------------------------------


def test_chunks_of_a_run_hold_one_chunk_of_simulated_time_each_and_never_overlap(tmp_path, loop):
    """Bug 8: the README promises 1 s chunks, made of the 0.1 s batches of that second."""
    scenario, result = loop
    log = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--duration", "0.25", "--log", str(log), "--json",
                           "--set", "log.chunk_duration=0.1"],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    with open(log, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.message_start_time)
    spans = [(c.message_start_time, c.message_end_time) for c in chunks]
    assert len(spans) == 3 and all(start // BATCH_NS == end // BATCH_NS for start, end in spans), spans
    assert all(a[1] <= b[0] for a, b in itertools.pairwise(spans)), spans  # no overlap
    run = read_log(log)
    np.testing.assert_array_equal(run.x, result.x)  # bit for bit, the final state included


def test_the_recorder_logs_the_margins_the_controller_checks_in_process(tmp_path):
    """The controller node leaves its plans' fine-grid check to the recorder
    (:mod:`cosim.service.plancheck`): the log's predicted margins are those of the in-process
    loop, where the controller checks each plan itself, bit for bit."""
    scenario = load_scenario("paper_keepout").with_overrides({"run.duration": 0.3})
    log = tmp_path / "keepout.mcap"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "paper_keepout", "--duration", "0.3",
                           "--log", str(log), "--json"], capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    run, expected, unchecked = read_log(log), simulate(scenario), in_process(scenario)
    assert np.isfinite(expected.predicted_margin).all() and expected.predicted_margin.size == 300
    assert not np.array_equal(unchecked.predicted_margin, expected.predicted_margin)  # the check counts
    np.testing.assert_array_equal(run.predicted_margin, expected.predicted_margin)
    np.testing.assert_array_equal(run.x, expected.x)


def test_node_processes_import_neither_rerun_nor_matplotlib(tmp_path):
    """What a node imports at start-up: everything up to its start barrier, where it waits alone
    and says so; then it is stopped. Nor fmpy, for the default scenario's Python plant."""
    for verb in ("plant", "controller", "record"):
        proc = subprocess.Popen(
            [sys.executable, "-X", "importtime", "-m", "cosim.cli", verb, "--run-id", "alone" + secrets.token_hex(3),
             *(["--log", str(tmp_path / "alone.mcap")] if verb == "record" else [])],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        imported, waiting = set(), ""
        try:
            for line in proc.stderr:
                if line.startswith("import time:"):
                    imported.add(line.rsplit("|", 1)[-1].strip().split(".")[0])
                elif "waiting for the" in line:
                    waiting = line
                    break
        finally:
            proc.kill()
            proc.wait()
        assert "node" in waiting and "numpy" in imported, (verb, waiting)  # at the barrier, the listing is there
        unwanted = {"rerun", "rerun_bindings", "matplotlib", "fmpy"}
        assert not imported & unwanted, (verb, imported & unwanted)


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler") or os.geteuid() != 0,
                    reason="real-time scheduling needs root (CI runs as root)")
def test_a_real_time_node_computes_in_the_real_time_class_on_its_real_time_cpus(tmp_path):
    """In real time the plant and the controller put every thread in SCHED_FIFO before their
    barrier and pin the real-time layout at it (:func:`node_cpus` with ``realtime``)."""
    given = os.sched_getaffinity(0)
    for verb, node in (("plant", "plant"), ("controller", "controller")):
        proc = subprocess.Popen(
            [sys.executable, "-m", "cosim.cli", verb, "--run-id", "rt" + secrets.token_hex(3), "--pin",
             "--set", "run.mode=realtime"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        try:
            waiting = next((line for line in proc.stderr if "waiting for the" in line), "")
            tids = [int(tid) for tid in os.listdir(f"/proc/{proc.pid}/task")]
            policies = {os.sched_getscheduler(tid) for tid in tids}
            cpus = [os.sched_getaffinity(tid) for tid in tids]
        finally:
            proc.kill()
            proc.wait()
        assert "node" in waiting, (verb, waiting)
        assert policies == {os.SCHED_FIFO}, (verb, policies)
        assert all(c == (node_cpus(node, given, realtime=True) or given) for c in cpus), (verb, cpus)


def test_a_node_pins_its_cpus_at_its_barrier_only_when_asked(tmp_path):
    """``--pin`` (what ``cosim run`` passes): at the barrier every thread of the node computes
    where :func:`node_cpus` says; without it, on every CPU it was given."""
    given = os.sched_getaffinity(0)
    for verb, node, pin in (("plant", "plant", True), ("record", "recorder", True), ("controller", "controller", False)):
        proc = subprocess.Popen(
            [sys.executable, "-m", "cosim.cli", verb, "--run-id", "pin" + secrets.token_hex(3),
             *(["--log", str(tmp_path / "alone.mcap")] if verb == "record" else []), *(["--pin"] if pin else [])],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        try:
            waiting = next((line for line in proc.stderr if "waiting for the" in line), "")
            # Every thread, zenoh's and the BLAS pool's too: an affinity is per thread.
            cpus = [os.sched_getaffinity(int(tid)) for tid in os.listdir(f"/proc/{proc.pid}/task")]
        finally:
            proc.kill()
            proc.wait()
        assert "node" in waiting, (verb, waiting)
        assert len(cpus) > 1 and all(c == ((node_cpus(node, given) or given) if pin else given) for c in cpus), (verb, cpus)


_BARRIER_NODE = """
import sys, time
from controller.result import ControlResult
from cosim import messages
from cosim.scenario import TransportConfig
from cosim.service.transport import NodeSession
run_id, name, listen, *connect = sys.argv[1:]
peers = [p for p in ("plant", "controller", "recorder") if p != name]
with NodeSession(run_id, name, TransportConfig(), [listen], connect, peers=peers, subscribe=["EndOfRun"]) as s:
    pub = s.publisher("EndOfRun")
    s.start_barrier(120.0)
    pub.put(messages.end_of_run(run_id, 0, True, "completed", "hello", name).SerializeToString())
    heard, done = set(), set()  # peers whose hello came; peers that heard every hello (their "bye")
    while not set(peers) <= heard:
        received = s.receive(60.0, check_peers=False)
        assert received is not None, f"{name} heard only {heard}"
        end = messages.decode("EndOfRun", received.payload)
        (done if end.reason == "bye" else heard).add(end.node)  # its own puts too
    pub.put(messages.end_of_run(run_id, 0, True, "completed", "bye", name).SerializeToString())
    # Leave once each peer heard every hello (said bye) or left: closing earlier could drop
    # this node's hello still on its way to a peer.
    deadline = time.monotonic() + 60.0
    while not set(peers) <= done | (set(peers) - s.alive()) and time.monotonic() < deadline:
        received = s.receive(0.05, check_peers=False)
        if received is not None:
            end = messages.decode("EndOfRun", received.payload)
            if end.reason == "bye":
                done.add(end.node)
print("ok", name, flush=True)
"""


#: A port picked free may be taken by another process before the node binds it (a second
#: suite on the machine): such an order is run again on new ports, this many times at most.
PORT_TAKEN_RETRIES = 3


def _barrier_runs(orders: list[tuple[str, ...]]) -> list[tuple[tuple[str, ...], str]]:
    """Start each order's three nodes, 0.4 s apart step by step; (order, stderr) of each node that failed."""
    runs = []
    for order in orders:
        run_id, ports = "b" + secrets.token_hex(4), {n: free_port() for n in NODES}
        runs.append((order, run_id, ports, []))
    for step in range(3):
        for order, run_id, ports, procs in runs:
            node = order[step]
            others = [f"tcp/127.0.0.1:{ports[o]}" for o in NODES if o != node]
            procs.append(subprocess.Popen(
                [sys.executable, "-c", _BARRIER_NODE, run_id, node, f"tcp/127.0.0.1:{ports[node]}", *others],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        time.sleep(0.4)
    failures = []
    for order, _, _, procs in runs:
        for proc in procs:
            out, err = proc.communicate(timeout=300)
            if proc.returncode != 0 or not out.startswith("ok"):
                failures.append((order, err))
    return failures


def test_the_start_barrier_holds_for_every_start_order_with_delays():
    """Nodes started in each of the 6 orders, 0.4 s apart: each passes, and its first put reaches both peers."""
    failures = _barrier_runs(list(itertools.permutations(NODES)))
    for _ in range(PORT_TAKEN_RETRIES):
        taken = sorted({order for order, err in failures if "Address already in use" in err})
        if not taken:
            break
        failures = [f for f in failures if f[0] not in taken] + _barrier_runs(taken)
    assert not failures, [(order, err[-1000:]) for order, err in failures]


def test_kill_9_of_the_controller_loses_at_most_one_batch_and_the_log_reads(tmp_path):
    run_id, log = "k" + secrets.token_hex(3), tmp_path / "run.mcap"
    procs = start(hand_commands(load_scenario(None, {"run.duration": 60}), tmp_path, run_id, log)[0])
    try:
        for line in procs["recorder"].stdout:
            if line.startswith("cosim-progress ") and json.loads(line.split(" ", 1)[1])["k"] >= 350:
                break
        procs["controller"].send_signal(signal.SIGKILL)
        out, _ = procs["plant"].communicate(timeout=120)
        procs["recorder"].communicate(timeout=120)
    finally:
        reap(procs)
    plant = NodeResult.from_json(next(li for li in out.splitlines() if li.startswith(RESULT_PREFIX))[len(RESULT_PREFIX):])
    run = read_log(log)  # finished by the recorder: no recovery needed
    controls = run.counts[messages.key(run_id, "Control")]
    # The plant applied `plant.samples` controls; the controller's unsent batch held at most 0.1 s.
    assert plant.samples - BATCH_NS // Ts_NS <= controls <= plant.samples + 1
    assert run.end is not None and "controller node" in run.end.reason
