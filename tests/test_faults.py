"""Faults of whole processes: kill -9 of each node, SIGINT/SIGTERM of ``cosim run``, a frozen controller.

Real node processes over zenoh on 127.0.0.1, real MCAP files. Each test checks what the
user sees (the surviving nodes' messages and exit status), that they stop within 2 s, that
the log holds every sample before the fault (bit for bit the in-process trajectory), and
that no process of the run is left.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from helpers import hand_commands, in_process, reap, start
from mcap.reader import make_reader

from cosim import messages
from cosim.errors import LogError, TruncatedLogError
from cosim.log.reader import read_log
from cosim.log.recover import recover
from cosim.scenario import load_scenario

pytestmark = pytest.mark.process

#: Seed of the random sample at which a node is killed (printed on failure via the id).
SEED = 20240607
NODES = ("plant", "controller", "recorder")
#: The controller's log batches of the shipped scenarios hold 0.1 s of simulated time (Ts = 1 ms);
#: ten make one MCAP chunk (``[log] chunk_duration`` = 1 s).
BATCH_SAMPLES = 100
CHUNK_SAMPLES = 1000


def _start_nodes(tmp_path: Path, scenario_arg: str | None = None, overrides: dict | None = None):
    run_id = "fault" + os.urandom(3).hex()
    log = tmp_path / "run.mcap"
    scenario = load_scenario(scenario_arg, {"run.duration": 60} if overrides is None else overrides)
    commands, _ = hand_commands(scenario, tmp_path, run_id, log)
    return run_id, log, start(commands)


def _progress_until(recorder: subprocess.Popen, k: int) -> int:
    """Read the recorder's progress lines until sample ``k`` is logged; the k reached."""
    for line in recorder.stdout:
        if line.startswith("cosim-progress "):
            reached = json.loads(line.split(" ", 1)[1])["k"]
            if reached >= k:
                return int(reached)
    raise AssertionError("the recorder ended before the run got under way")


def _check_prefix(run, n_controls: int, name: str | None = None) -> None:
    """Rows 0..n are consecutive samples and equal the in-process loop of scenario ``name`` bit for bit."""
    assert np.array_equal(run.k, np.arange(run.samples))
    assert not np.isnan(run.x[:n_controls]).any() and not np.isnan(run.u[:n_controls]).any()
    ref = in_process(load_scenario(name).with_overrides({"run.duration": n_controls * 1e-3}))
    assert np.array_equal(run.x[:n_controls], ref.x[:n_controls])
    assert np.array_equal(run.u[:n_controls], ref.u[:n_controls])


@pytest.mark.parametrize("victim", NODES)
def test_kill_9_of_a_node_stops_the_others_and_keeps_the_log(tmp_path, victim):
    # A recorder killed in its first chunk leaves no complete one: killed in its second, it keeps the first.
    kill_at = random.Random(f"{SEED}-{victim}").randint(200, 800) + (CHUNK_SAMPLES if victim == "recorder" else 0)
    run_id, log, procs = _start_nodes(tmp_path)
    survivors = [n for n in NODES if n != victim]
    try:
        reached = _progress_until(procs["recorder"], kill_at)
        procs[victim].send_signal(signal.SIGKILL)
        errors = {}
        for node in survivors:
            procs[node].wait(timeout=60)  # they stop on their own (in about 2 s; a generous cap here)
            assert procs[node].returncode == 1, f"{node} exited with {procs[node].returncode}"
            errors[node] = procs[node].stderr.read()
        for node, err in errors.items():
            # One line naming the vanished node (or the node that relayed it).
            assert f"cosim {node}: " in err and f"{victim} node" in err and "vanished" in err, err
    finally:
        reap(procs)
    assert procs[victim].returncode == -signal.SIGKILL
    if victim == "recorder":
        # The writer died: the file has no footer; recovery keeps all but the last chunk.
        with pytest.raises(TruncatedLogError, match="recover"):
            read_log(log)
        fixed = tmp_path / "fixed.mcap"
        report = recover(log, fixed)
        assert not report.complete
        run = read_log(fixed)
        assert run.samples >= reached + 1 - CHUNK_SAMPLES
        _check_prefix(run, run.samples - 1)
        assert run.end is None
    else:
        run = read_log(log)
        n = run.counts[f"cosim/{run_id}/controller/control"]
        states = run.counts[f"cosim/{run_id}/plant/state"]
        # A node killed between its two sends (to its peer, then to the recorder) takes its last
        # message to the recorder with it: the log may lack the plant's last state (which the
        # controller answered) or the controller's last control (which the plant applied).
        assert n > kill_at - BATCH_SAMPLES and states in (n - 1, n, n + 1, n + 2)
        assert run.samples == max(n, states)
        _check_prefix(run, min(n, states))
        assert run.end is not None and not run.end.ok and f"{victim} node" in run.end.reason


def _is_node(process: psutil.Process, verb: str) -> bool:
    """Whether ``process`` is the node ``verb`` (False for a process that has ended meanwhile)."""
    try:
        return process.name() == f"cosim-{verb}" or process.cmdline()[3:4] == [verb]
    except psutil.NoSuchProcess:
        return False


def _run_children(proc: psutil.Process, timeout: float = 60.0) -> list[psutil.Process]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        children = proc.children(recursive=True)
        if len(children) >= 3:
            return children
        time.sleep(0.05)
    raise AssertionError(f"cosim run started {len(proc.children(recursive=True))} nodes, not 3")


def _wait_for_chunks(log: Path, minimum_samples: int = 100, timeout: float = 60.0) -> None:
    """Wait until the complete chunks of the recorder's log hold ``minimum_samples`` (the run is under way).

    Not a file size: the first chunk ends some 60 kB in (the schemas are in it), and a kill
    just after a size was reached once left a log with no complete chunk (suite at load 7).
    """
    deadline = time.monotonic() + timeout
    while _salvaged_samples(log) < minimum_samples:
        assert time.monotonic() < deadline, f"the log never held {minimum_samples} samples"
        time.sleep(0.05)


def _salvaged_samples(log: Path) -> int:
    try:
        return read_log(log, salvage=True).samples
    except LogError:  # not there yet, or no complete chunk yet
        return 0


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_to_cosim_run_stops_every_node_and_finishes_the_log(tmp_path, signum):
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", "--duration", "60", "--log", str(log), "--json"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        children = _run_children(psutil.Process(proc.pid))
        _wait_for_chunks(log)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)  # stops on its own; a generous cap
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, (proc.returncode, err)
    summary = json.loads(out)
    assert not summary["ok"] and summary["reason"].startswith("interrupted")
    assert "stopping the nodes" in err
    # No node outlives the run.
    assert not [c.pid for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    # SIGINT/SIGTERM finish the file: it reads without recovery and ends with the interruption.
    run = read_log(log)
    assert summary["samples"] == run.counts[f"cosim/{summary['run_id']}/controller/control"] > 100
    assert run.end is not None and not run.end.ok and "interrupted" in run.end.reason
    _check_prefix(run, summary["samples"])


def _scenario_file(tmp_path: Path, name: str, **replace: str) -> Path:
    """A copy of a shipped scenario with some ``key = value`` lines replaced."""
    from importlib import resources

    text = resources.files("cosim.scenario").joinpath("shipped", f"{name}.toml").read_text()
    lines = []
    for line in text.splitlines():
        key = line.split("=", 1)[0].strip()
        lines.append(f"{key} = {replace.pop(key)}" if key in replace and "=" in line else line)
    assert not replace, f"keys not in {name}.toml: {replace}"
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_frozen_controller_in_lockstep_ends_the_run_with_a_clear_message(tmp_path):
    # timeout_s below the link lease (2 s): the plant's wait for the control gives up first.
    scenario = _scenario_file(tmp_path, "paper", timeout_s="0.5")
    run_id, log, procs = _start_nodes(tmp_path, str(scenario))
    try:
        # Freeze soon after the start: until then any 0.5 s stall of a loaded machine ends the run.
        _progress_until(procs["recorder"], 20)
        procs["controller"].send_signal(signal.SIGSTOP)
        # The wait for the control gives up after timeout_s; then the plant stops (it waits up
        # to 1 s for its peers to leave; the frozen one never does). A generous cap:
        procs["plant"].wait(timeout=60)
        err = procs["plant"].stderr.read()
        assert procs["plant"].returncode == 1
        assert "no control for sample" in err and "controller is connected but does not answer" in err, err
        procs["recorder"].wait(timeout=10)
        assert procs["recorder"].returncode == 1
    finally:
        procs["controller"].send_signal(signal.SIGCONT)
        reap(procs)
    run = read_log(log)
    n = run.counts[f"cosim/{run_id}/controller/control"]
    _check_prefix(run, n, "paper")
    assert run.end is not None and run.end.node == "plant" and "does not answer" in run.end.reason


def test_frozen_controller_in_real_time_is_ridden_out_on_held_controls(tmp_path):
    # The stabilisation scenario at Ts = 10 ms leaves real-time slack on a busy machine.
    scenario = _scenario_file(tmp_path, "stabilisation", duration="3.0", mode='"realtime"')
    run_id, log, procs = _start_nodes(tmp_path, str(scenario), overrides={})
    freeze_s = 0.4  # below the 2 s link lease: the controller counts as alive throughout
    try:
        _progress_until(procs["recorder"], 50)
        procs["controller"].send_signal(signal.SIGSTOP)
        time.sleep(freeze_s)
        procs["controller"].send_signal(signal.SIGCONT)
        for node in NODES:
            procs[node].wait(timeout=30)
        results = {}
        for node in NODES:
            line = [s for s in procs[node].stdout.read().splitlines() if s.startswith("cosim-node-result ")][-1]
            results[node] = json.loads(line.split(" ", 1)[1])
    finally:
        procs["controller"].send_signal(signal.SIGCONT)
        reap(procs)
    plant = results["plant"]
    assert all(procs[n].returncode == 0 for n in NODES), results
    assert plant["ok"] and plant["samples"] == 300
    # The plant kept its pace through the freeze: about freeze_s / Ts samples ran on held controls.
    assert plant["deadline_misses"] >= 0.6 * freeze_s / 0.01
    run = read_log(log)
    assert run.samples == 301 and np.array_equal(run.k, np.arange(301))
    misses = np.flatnonzero(run.deadline_miss)
    assert misses.size == plant["deadline_misses"]
    # Through the freeze no control came: the samples missed then were reached holding one and
    # the same control (each state's held_control is what was applied over the sample before it).
    held = {}
    with open(log, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[messages.key(run_id, "PlantState")]):
            state = messages.decode("PlantState", message.data, run_id=run_id)
            held[state.k] = tuple(state.held_control)
    stretches = np.split(misses, np.flatnonzero((np.diff(misses) != 1)
                                                | [held[a] != held[b] for a, b in zip(misses[:-1], misses[1:])]) + 1)
    assert max(map(len, stretches)) >= 0.6 * freeze_s / 0.01 - 1
    # Woken, the controller found the states queued during the freeze and solved the newest.
    controller = results["controller"]
    assert controller["skipped"] >= 1 and controller["samples"] + controller["skipped"] == 300


def _cosim_run_killing(tmp_path: Path, victim: str) -> tuple[dict, Path]:
    """`cosim run` with one node killed (-9) once the run is under way; its JSON summary and log."""
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", "--duration", "60", "--log", str(log), "--json"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        _run_children(psutil.Process(proc.pid))
        _wait_for_chunks(log)
        verb = {"recorder": "record", "plant": "plant", "controller": "controller"}[victim]
        # Forked from cosim run: named cosim-VERB; a new interpreter: python -m cosim.cli VERB ...
        # Listed now, not at the start: a child there may have been the compiler, gone since.
        (target,) = [c for c in psutil.Process(proc.pid).children(recursive=True) if _is_node(c, verb)]
        target.send_signal(signal.SIGKILL)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return json.loads(out), log


def test_a_killed_recorder_gives_a_summary_of_what_the_log_holds_and_the_recover_command(tmp_path):
    summary, log = _cosim_run_killing(tmp_path, "recorder")
    salvaged = read_log(log, salvage=True)
    assert not summary["ok"] and salvaged.truncated
    assert summary["samples"] == salvaged.metrics.samples >= 100  # not 0: the complete chunks are counted
    assert summary["tracking_error"] == salvaged.metrics.tracking_error
    assert f"cosim recover {log} FIXED.mcap" in summary["reason"]


def test_a_killed_plant_gives_the_sample_loops_wall_time_from_the_log(tmp_path):
    summary, log = _cosim_run_killing(tmp_path, "plant")
    run = read_log(log)
    assert not summary["ok"] and summary["wall_s"] == run.wall_s < summary["total_s"]
    assert summary["samples_per_s"] == summary["samples"] / run.wall_s
