"""The plant node against stand-in controllers speaking the protocol over real zenoh.

The stand-in is a plain :class:`cosim.service.transport.NodeSession` named "controller" in the
test's thread; the plant node runs in another thread of the same process.
"""
from __future__ import annotations

import dataclasses
import os
import secrets
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cosim import messages
from cosim.scenario import load_scenario
from cosim.service.nodes import plant as plant_node
from cosim.service.nodes.common import NodeConfig
from cosim.service.transport import NodeSession, free_port
from plants.spec import open_plant

pytestmark = pytest.mark.process

PEERS = ("plant", "controller")


def _scenario(duration: float, mode: str = "lockstep", timeout_s: float = 10.0):
    scenario = load_scenario(None).with_overrides({"run.duration": duration, "run.mode": mode})
    return dataclasses.replace(scenario, transport=dataclasses.replace(scenario.transport, timeout_s=timeout_s))


def _start_plant(scenario):
    run_id = "t" + secrets.token_hex(4)
    port = free_port()
    config = NodeConfig(scenario, run_id, (f"tcp/127.0.0.1:{port}",), (), PEERS)
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("result", plant_node.run(config)), daemon=True)
    thread.start()
    standin = NodeSession(run_id, "controller", scenario.transport, [f"tcp/127.0.0.1:{free_port()}"],
                          [f"tcp/127.0.0.1:{port}"], peers=("plant",), subscribe=["PlantState", "EndOfRun"])
    return run_id, config, standin, thread, box


def _control(run_id: str, k: int, u) -> bytes:
    return messages.Control(run_id=run_id, k=k, u=list(u)).SerializeToString()


def _states_until_end(standin: NodeSession, run_id: str, on_state=None):
    states = []
    while True:
        received = standin.receive(10.0, check_peers=False)
        assert received is not None, "the plant went silent"
        if received.message_type == "EndOfRun":
            return states, messages.decode("EndOfRun", received.payload, run_id=run_id)
        state = messages.decode("PlantState", received.payload, run_id=run_id)
        states.append(state)
        if on_state is not None:
            on_state(state)


def test_wrong_run_and_wrong_k_are_rejected_and_counted_not_applied():
    scenario = _scenario(0.02)
    run_id, config, standin, thread, box = _start_plant(scenario)
    u = np.array([0.5, -0.25])
    with standin:
        pub = standin.publisher("Control")
        standin.start_barrier(30.0)

        def answer(state):
            if state.k < config.samples:
                pub.put(_control("someone-else", state.k, [99.0, 99.0]))  # another run
                pub.put(_control(run_id, state.k + 5, [-99.0, 99.0]))     # a wrong k
                pub.put(_control(run_id, state.k, u))

        states, end = _states_until_end(standin, run_id, answer)
    thread.join(10.0)
    result = box["result"]
    assert result.ok and end.ok and end.samples == config.samples == 20
    assert result.rejected == 2 * config.samples
    # Only the right controls were applied: the same plant stepped with u gives the same bits.
    reference = open_plant(scenario.plant, scenario.base_dir)
    x = [reference.reset(scenario.x0, 0.0)]
    for _ in range(config.samples):
        x.append(reference.step(u, scenario.Ts))
    assert [s.k for s in states] == list(range(config.samples + 1))
    assert np.array_equal(np.array([list(s.x) for s in states]), np.array(x))
    assert all(list(s.held_control) == u.tolist() for s in states[1:])


def test_lockstep_times_out_on_a_controller_that_never_answers():
    scenario = _scenario(0.02, timeout_s=0.5)
    run_id, config, standin, thread, box = _start_plant(scenario)
    with standin:
        standin.publisher("Control")
        standin.start_barrier(30.0)
        states, end = _states_until_end(standin, run_id)
    thread.join(10.0)
    result = box["result"]
    assert not result.ok and not end.ok
    assert result.code == end.code == "timeout"
    assert "no control for sample 0" in result.message and "does not answer" in end.reason
    assert [s.k for s in states] == [0] and result.samples == 0


def test_realtime_holds_the_previous_control_and_counts_misses():
    scenario = _scenario(0.03, mode="realtime")
    run_id, config, standin, thread, box = _start_plant(scenario)
    u = [0.5, -0.25]
    with standin:
        pub = standin.publisher("Control")
        standin.start_barrier(30.0)

        def answer_first_only(state):
            if state.k == 0:
                pub.put(_control(run_id, 0, u))

        states, end = _states_until_end(standin, run_id, answer_first_only)
    thread.join(10.0)
    result = box["result"]
    assert result.ok and end.ok and result.samples == config.samples == 30
    # Control 0 starts the plant's clock (it is waited for); all later ones never come, so
    # control 0 is held to the end and every later sample is a miss.
    misses = [s.deadline_miss for s in states[1:]]
    assert misses == [False] + [True] * (config.samples - 1) and result.deadline_misses == config.samples - 1
    assert all(list(s.held_control) == u for s in states[1:]) and result.late == 0


def test_realtime_clock_starts_at_control_0_however_late_it_comes():
    # A controller that leaves its start barrier late, or whose first solve is slow, costs no
    # tick: the plant waits for control 0 (here 0.3 s, six samples of 50 ms) as in lockstep.
    scenario = _scenario(0.5, mode="realtime").with_overrides({"controller.Ts": 0.05})
    run_id, config, standin, thread, box = _start_plant(scenario)
    with standin:
        pub = standin.publisher("Control")
        standin.start_barrier(30.0)

        def answer(state):
            if state.k == 0:
                time.sleep(0.3)
            if state.k < config.samples:
                pub.put(_control(run_id, state.k, [0.1, 0.0]))

        states, end = _states_until_end(standin, run_id, answer)
    thread.join(10.0)
    result = box["result"]
    assert result.ok and end.ok and result.samples == config.samples == 10
    assert result.deadline_misses == 0 and not any(s.deadline_miss for s in states)
    # State 0 went out 0.3 s before state 1; from state 1 on, one state every 50 ms.
    wall = np.array([s.wall_time_ns for s in states]) * 1e-9
    assert wall[1] - wall[0] >= 0.3 + 0.05


def test_realtime_applies_a_late_control_at_the_next_tick_rather_than_holding_an_older_one():
    # Ts = 50 ms; the stand-in answers state 0 at once (control 0 starts the plant's clock) and
    # every later state k only when state k+1 has come: every later control is late.
    scenario = _scenario(1.0, mode="realtime").with_overrides({"controller.Ts": 0.05})
    run_id, config, standin, thread, box = _start_plant(scenario)
    controls = {k: [0.01 * (k + 1), -0.02 * (k + 1)] for k in range(config.samples)}
    with standin:
        pub = standin.publisher("Control")
        standin.start_barrier(30.0)

        def answer_the_previous_state(state):
            if state.k == 0:
                pub.put(_control(run_id, 0, controls[0]))
            elif 1 < state.k <= config.samples:
                pub.put(_control(run_id, state.k - 1, controls[state.k - 1]))

        states, end = _states_until_end(standin, run_id, answer_the_previous_state)
    thread.join(10.0)
    result = box["result"]
    assert result.ok and end.ok and result.samples == config.samples == 20
    assert not states[1].deadline_miss and list(states[1].held_control) == controls[0]
    assert all(s.deadline_miss for s in states[2:]) and result.deadline_misses == config.samples - 1
    # What each state says was applied over the last sample: the newest late control there was
    # (control k-2 when the stand-in answered within a sample, an older one if it was slower),
    # control 0 before the first late one came: a plant that discarded late controls would hold
    # control 0 throughout.
    applied = [next((j for j, u in controls.items() if list(s.held_control) == u), None) for s in states[2:]]
    assert None not in applied, [list(s.held_control) for s in states[2:]]
    assert all(j <= k for j, k in zip(applied, range(len(applied)))) and applied == sorted(applied)
    assert applied[-1] > applied[0] and result.late >= len(set(applied)) - 1  # newer late ones replace older


@pytest.mark.parametrize("bad", [b"\xff\xff\xff", messages.EndOfRun(run_id="x").SerializeToString(), "nan", "inf"])
def test_garbage_on_the_control_key_is_rejected(bad):
    scenario = _scenario(0.005)
    run_id, config, standin, thread, box = _start_plant(scenario)
    with standin:
        pub = standin.publisher("Control")
        standin.start_barrier(30.0)

        def answer(state):
            if state.k < config.samples:
                pub.put(_control(run_id, state.k, [float(bad), 1.0]) if isinstance(bad, str) else bad)
                pub.put(_control(run_id, state.k, [0.0, 0.0]))

        _states_until_end(standin, run_id, answer)
    thread.join(10.0)
    assert box["result"].ok and box["result"].rejected == config.samples


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("verb", ["plant", "controller", "record"])
def test_a_node_waiting_at_its_barrier_stops_on_ctrl_c_or_sigterm_without_waiting_out_the_timeout(tmp_path, verb, signum):
    """Also when started with SIGINT ignored, as a script's background job (``cmd &``) is."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", verb, "paper", "--run-id", "alone" + secrets.token_hex(3),
         *(["--log", str(tmp_path / "alone.mcap")] if verb == "record" else [])],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        next(line for line in proc.stderr if "waiting for the" in line)  # at the barrier, alone
        proc.send_signal(signum)
        _, rest = proc.communicate(timeout=300)
    finally:
        proc.kill()
        proc.wait()
    assert "appeared within" not in rest and rest.strip().splitlines()[-1].endswith("interrupted"), rest[-1000:]
    assert proc.returncode in (1, 130)


def test_the_controller_says_when_it_compiles_the_solver_and_only_then(tmp_path):
    """A problem's first run compiles its solver while the peers wait: the controller says so; from the cache, not."""
    seen = []
    for _ in range(2):
        proc = subprocess.Popen(
            [sys.executable, "-m", "cosim.cli", "controller", "paper", "--run-id", "alone" + secrets.token_hex(3)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "COSIM_CACHE_DIR": str(tmp_path / "cache")},
        )
        try:
            lines = []
            for line in proc.stderr:
                lines.append(line)
                if "waiting for the" in line:
                    break
        finally:
            proc.kill()
            proc.wait()
        seen.append([line for line in lines if "compiling the solver" in line])
    first, second = seen
    assert len(first) == 1 and first[0].startswith("cosim controller: compiling the solver of this problem"), first
    assert str(tmp_path / "cache") in first[0] and second == []
