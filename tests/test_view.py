"""The live view: what it records equals the replay of the log, and the run never notices it.

Real node processes on loopback, a real viewer process (``cosim view``), real ``.rrd``
files read back with Rerun's own reader.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from urllib.parse import urlsplit

import numpy as np
import psutil
import pytest
import rerun as rr
import rerun.chunk as rrc
from helpers import in_process
from synthetic_log import synth, write_run
from viewing import CAP_S, Proc, finish, rrd_columns, start_run, viewed_scenario, viewer_process

from cosim.cli import main as cli
from cosim.log.reader import from_messages, iter_decoded, read_log
from cosim.service.transport import free_port
from cosim.view.series import RunSeries, new_recording
from cosim.view.sinks import Sinks

pytestmark = pytest.mark.process

#: Every temporal entity of a run the viewer and the replay both write (``Ts``: two rows).
PER_SAMPLE = ("state", "reference", "error", "control", "costate", "solve_time", "iterations", "status",
              "phase/trajectory", "phase/state", "phase/reference_point", "phase/horizon")
def test_a_viewer_from_the_start_records_what_the_replay_of_the_log_shows(tmp_path):
    live, replayed, log = tmp_path / "live.rrd", tmp_path / "replay.rrd", tmp_path / "run.mcap"
    assert cli(["run", "paper", "--duration", "0.3", "--view", str(live), "--from-start", "--log", str(log)]) == 0
    assert cli(["replay", str(log), "--save", str(replayed)]) == 0
    run = read_log(log)
    (live_t, live_s), (replay_t, replay_s) = rrd_columns(live), rrd_columns(replayed)
    root = f"/{run.run_id}/"
    for entity in PER_SAMPLE:
        assert live_t[root + entity]["sample"] == run.k.tolist(), entity  # one row per sample, none missing
    assert len(live_t[root + "Ts"]["sample"]) == 2
    ours = {e: c for e, c in live_t.items() if e.startswith(root)}
    assert ours.keys() == {e for e in replay_t if e.startswith(root)}
    for entity, columns in ours.items():  # repr: NaN (no control in the final row) equals NaN
        assert repr(columns) == repr(replay_t[entity]), entity
    assert root + "phase/forbidden" in replay_s  # the paper's disk
    for entity in ("solve_time_histogram", "phase/reference", "phase/forbidden"):
        assert repr(live_s[root + entity]) == repr(replay_s[root + entity]), entity
    np.testing.assert_array_equal(np.array(live_t[root + "state"]["Scalars:scalars"]), run.x)



def test_a_live_view_of_a_system_plant_draws_each_component_as_the_replay_and_lays_out_a_view_each(tmp_path):
    live, replayed, log = tmp_path / "live.rrd", tmp_path / "replay.rrd", tmp_path / "run.mcap"
    assert cli(["run", "motor_load_sensor", "--duration", "0.1", "--view", str(live), "--from-start",
                "--log", str(log)]) == 0
    assert cli(["replay", str(log), "--save", str(replayed)]) == 0
    run = read_log(log)
    root = f"/{run.run_id}/system/"
    (live_t, _), (replay_t, _) = rrd_columns(live), rrd_columns(replayed)
    drawn = {e for e in live_t if e.startswith(root)}
    assert drawn == {root + e for e in ("motor/i", "motor/tau", "load/omega", "sensor/y")}
    for entity in drawn:
        assert repr(live_t[entity]) == repr(replay_t[entity]), entity
    titles = set()
    reader = rrc.RrdReader(str(live))
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                titles |= {v[0] for v in batch.column("ViewBlueprint:display_name").to_pylist() if v}
    assert {f"{c} · {run.run_id}" for c in ("motor", "load", "sensor")} <= titles

def _costates_sent(path, by_type: dict[str, dict], batches: list[range], metadata) -> dict[str, list]:
    """The costate columns of a recording fed ``batches`` of rows of ``by_type``, as a live view feeds it."""
    rec = new_recording(f"batches-{path.stem}")
    rec.set_sinks(rr.FileSink(str(path)))
    series = RunSeries(rec, "run", np.array([200, 50, 50], dtype=np.uint8))
    for rows in batches:
        series.send(from_messages({t: {k: m for k, m in msgs.items() if k in rows} for t, msgs in by_type.items()},
                                  "synth", metadata))
    series.send_Ts()  # the end of a live view: the rows known at the end, whatever the batches were
    rec.flush()
    rec.disconnect()
    return rrd_columns(path)[0]["/run/costate"]


def test_costates_in_a_live_view_do_not_depend_on_how_the_rows_were_batched(tmp_path):
    # Seen once in a suite at load 7: the final row (no control, so no costate) came alone in the
    # viewer's last batch and was left out of the costate entity the replay has it in.
    write_run(str(tmp_path / "synth.mcap"), synth(40), "synth")
    by_type: dict[str, dict] = {}
    for _, _, _, decoded in iter_decoded(tmp_path / "synth.mcap"):
        if type(decoded).__name__ in ("PlantState", "Control", "HorizonSolution"):
            by_type.setdefault(type(decoded).__name__, {})[decoded.k] = decoded
    last = max(by_type["PlantState"])
    # The last row carries no control, as a run's final state; rows 0-1 neither: a first batch of
    # rows without costates, as a run whose first solves fell back would give.
    for kind in ("Control", "HorizonSolution"):
        by_type[kind] = {k: m for k, m in by_type[kind].items() if 2 <= k < last}
    metadata = read_log(tmp_path / "synth.mcap").metadata
    whole = _costates_sent(tmp_path / "whole.rrd", by_type, [range(last + 1)], metadata)
    batched = _costates_sent(tmp_path / "batched.rrd", by_type, [range(2), range(2, last), range(last, last + 1)],
                             metadata)
    assert whole["sample"] == batched["sample"] == list(range(last + 1))
    assert repr(whole) == repr(batched)


def test_a_viewer_attached_mid_run_holds_every_sample_from_its_attach_point_on(tmp_path):
    run_id = "midrun" + os.urandom(3).hex()
    procs, ports = start_run(tmp_path, 60.0, False, run_id)
    out = tmp_path / "live.rrd"
    viewer = None
    try:
        procs["recorder"].wait_line('"k": 5')  # the run is going
        # Every node's endpoint: with one, zenoh's gossip did not link the controller 1 run in 7
        # beside a test suite (the hint for that case: the next test).
        viewer = viewer_process(run_id, [f"tcp/127.0.0.1:{port}" for port in ports.values()], out)
        first = int(viewer.wait_line("viewer: showing run", procs).rsplit(" ", 1)[1])
        assert first > 0
        time.sleep(0.5)
        procs["plant"].process.send_signal(signal.SIGTERM)  # end the run: a finished log
        finish(procs)
        assert viewer.wait() == 0, viewer.lines[-10:]
    finally:
        for proc in [*procs.values(), *([viewer] if viewer else [])]:
            proc.kill()
    run = read_log(tmp_path / "run.mcap")
    temporal, _ = rrd_columns(out)
    shown = np.array(temporal[f"/{run_id}/state"]["sample"])
    assert shown[0] == first and shown[-1] == run.k[-1] > first
    np.testing.assert_array_equal(shown, np.arange(first, run.k[-1] + 1))
    np.testing.assert_array_equal(np.array(temporal[f"/{run_id}/state"]["Scalars:scalars"]), run.x[first:])
    controls = np.array(temporal[f"/{run_id}/control"]["Scalars:scalars"])
    np.testing.assert_array_equal(controls, run.by_row().u[first:])  # NaN where a row has no control


def test_a_viewer_linked_to_the_run_but_not_to_its_controller_says_whose_endpoint_to_give(tmp_path):
    run_id = "nolink" + os.urandom(3).hex()
    port = free_port()
    recorder = Proc([sys.executable, "-m", "cosim.cli", "record", "paper", "--run-id", run_id, "--listen",
                     f"tcp/127.0.0.1:{port}", "--log", str(tmp_path / "run.mcap"),
                     "--set", "transport.timeout_s=60"])  # waits for the others (3 x 60 s)
    viewer = None
    try:
        recorder.wait_line("waiting for the")
        viewer = viewer_process(run_id, [f"tcp/127.0.0.1:{port}"], tmp_path / "live.rrd")
        hint = viewer.wait_line("but not to its controller", {"recorder": recorder})
        assert f"linked to the recorder node of run {run_id}" in hint and "--connect" in hint
        recorder.process.terminate()  # the only node it saw goes: the viewer must not wait on
        assert viewer.process.wait(CAP_S) == 1, viewer.lines[-5:]
        assert any("viewer: nodes gone" in line for line in viewer.lines), viewer.lines[-5:]
    finally:
        for proc in [recorder, *([viewer] if viewer else [])]:
            proc.kill()


def test_a_viewer_that_gets_messages_but_no_node_token_stops_after_its_timeout_of_silence(tmp_path):
    """Log batches of states published by a session that never announces itself (no liveliness
    token), then silence: the viewer must not wait for an end that no node will send."""
    from cosim import messages
    from cosim.scenario import TransportConfig
    from cosim.service.transport import NodeSession

    run_id, port = "silent" + os.urandom(3).hex(), free_port()
    with NodeSession(run_id, "plant", TransportConfig(), [f"tcp/127.0.0.1:{port}"]) as session:
        publisher = session.publisher("LogBatch")
        viewer = Proc([sys.executable, "-m", "cosim.cli", "view", run_id, "--connect", f"tcp/127.0.0.1:{port}",
                       "--save", str(tmp_path / "live.rrd"), "--timeout", "3"])
        try:
            deadline = time.monotonic() + CAP_S
            while not publisher.matched:
                assert time.monotonic() < deadline and viewer.process.poll() is None, viewer.lines[-5:]
                time.sleep(0.01)
            for k in range(100):
                state = messages.plant_state(run_id, k, 0.01, np.zeros(2))
                record = messages.Record("PlantState", state.t_ns, state.SerializeToString())
                publisher.put(messages.log_batch(run_id, "controller", k, [record]))
                time.sleep(0.005)
            code = viewer.process.wait(CAP_S)
        finally:
            viewer.kill()
    assert code == 1 and any("viewer: nodes gone" in line for line in viewer.lines), viewer.lines[-5:]


def test_nodes_waiting_only_for_the_viewer_say_so(tmp_path):
    procs, _ = start_run(tmp_path, 0.1, True, "awaitv" + os.urandom(3).hex())
    try:
        procs["recorder"].wait_line("waiting for the viewer node of run", procs)
    finally:
        for proc in procs.values():
            proc.kill()
    said = [line for proc in procs.values() for line in proc.lines if "waiting for the" in line]
    assert not [line for line in said if "waiting for the  node" in line], said  # the viewer was once left unnamed


def test_kill_9_of_the_viewer_changes_nothing_for_the_run(tmp_path):
    run_id = "kill9v" + os.urandom(3).hex()
    duration = 2.0
    procs, ports = start_run(tmp_path, duration, True, run_id)  # the viewer is in the barrier: it sees the run
    viewer = viewer_process(run_id, [f"tcp/127.0.0.1:{p}" for p in ports.values()], tmp_path / "live.rrd")
    try:
        viewer.wait_line("viewer: showing run", procs)
        viewer.process.send_signal(signal.SIGKILL)
        viewer.wait()
        codes = finish(procs)
    finally:
        viewer.kill()
        for proc in procs.values():
            proc.kill()
    assert codes == {"plant": 0, "controller": 0, "recorder": 0}, {n: p.lines[-5:] for n, p in procs.items()}
    run, ref = read_log(tmp_path / "run.mcap"), in_process(viewed_scenario(duration))
    K = len(ref.u)
    assert run.end is not None and run.end.ok and run.end.samples == K
    assert np.array_equal(run.x, ref.x) and np.array_equal(run.u[:K], ref.u)


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


def _children() -> set[int]:
    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_replay_without_a_display_says_so_in_one_line_and_leaves_no_process(tmp_path, no_display, capsys):
    log = tmp_path / "s.mcap"
    write_run(str(log), synth(50, seed=3), run_id="nodisp")
    before = _children()
    assert cli(["replay", str(log)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "--save" in lines[0] and "--serve" in lines[0], lines
    assert _children() <= before


def test_run_view_without_a_display_refuses_before_anything_starts(tmp_path, no_display, capsys):
    before = _children()
    log = tmp_path / "never.mcap"
    assert cli(["run", "--duration", "0.1", "--view", "--log", str(log)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "--view serve" in lines[0], lines
    assert _children() <= before and not log.exists()


def _listening(ports: set[int]) -> set[tuple[str, int]]:
    return {(c.laddr.ip, c.laddr.port) for c in psutil.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN and c.laddr.port in ports}


def test_the_web_viewer_and_its_grpc_server_listen_on_loopback_by_default_and_are_reaped():
    before = _children()
    with Sinks(serve=True) as sinks:
        ports = {urlsplit(sinks.urls["grpc"]).port, urlsplit(sinks.urls["web"]).port}
        assert _listening(ports) == {("127.0.0.1", p) for p in ports}
        started = _children() - before
        assert started
    assert not (_children() - before)
    assert not [p for p in started if psutil.pid_exists(p) and psutil.Process(p).status() == psutil.STATUS_ZOMBIE]


def test_replay_serve_listens_on_loopback_only(tmp_path):
    log = tmp_path / "s.mcap"
    write_run(str(log), synth(50, seed=4), run_id="serve")
    grpc_port, web_port = free_port(), free_port()
    child = Proc([sys.executable, "-m", "cosim.cli", "replay", str(log), "--serve", "--port", str(grpc_port),
                   "--web-port", str(web_port)])
    try:
        child.wait_line(f"serving rerun+http://127.0.0.1:{grpc_port}/proxy")
        assert _listening({grpc_port, web_port}) == {("127.0.0.1", grpc_port), ("127.0.0.1", web_port)}
    finally:
        child.process.send_signal(signal.SIGINT)
        try:
            child.wait()
        finally:
            child.kill()
    assert not _listening({grpc_port, web_port})  # the web server went with it
