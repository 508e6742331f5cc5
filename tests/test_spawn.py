"""How cosim run starts its nodes (cosim.service.spawn): forked where that is safe, the same run
either way, bit for bit; never forked beside a thread. Each case runs in a fresh interpreter:
this test process has zenoh's runtime threads, beside which a fork is exactly what is refused."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from cosim.log.reader import read_log

pytestmark = pytest.mark.process

_RUN = """
import json, sys
from cosim.scenario import load_source, parse_scenario
from cosim.service.launch import run
text = load_source("paper_keepout").read_text()  # a scenario from text: passed as is to a fork, resolved to a file else
scenario = parse_scenario(text, base_dir=".", name="paper_keepout", overrides={"run.duration": 0.3})
summary = run(scenario, log=sys.argv[1], progress=False, fork={"fork": True, "spawn": False}[sys.argv[2]])
print(json.dumps({"ok": summary.ok, "samples": summary.metrics.samples}))
"""


def _run(how: str, log) -> tuple[dict, set[str]]:
    """The summary of a run whose nodes start ``how``, and the names of its node processes."""
    proc = subprocess.Popen([sys.executable, "-c", _RUN, str(log), how], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    names: set[str] = set()
    parent = psutil.Process(proc.pid)
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline and len(names - {"python"}) < 3:
        try:
            names |= {c.name() for c in parent.children()}  # a fork is "python" until it names itself
        except psutil.Error:  # a child came or went while it was listed
            pass
        time.sleep(0.01)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1]), names


def test_forked_and_new_interpreter_nodes_run_the_same_lockstep_bit_for_bit(tmp_path):
    forked, forked_names = _run("fork", tmp_path / "fork.mcap")
    spawned, spawned_names = _run("spawn", tmp_path / "spawn.mcap")
    assert forked == spawned == {"ok": True, "samples": 300}
    assert forked_names - {"python"} == {"cosim-plant", "cosim-controlle", "cosim-record"}  # 15 characters a name
    assert spawned_names == {"python"}  # python -m cosim.cli ...
    one, two = read_log(tmp_path / "fork.mcap"), read_log(tmp_path / "spawn.mcap")
    for field in ("x", "u", "x_hat", "residual", "cost"):
        np.testing.assert_array_equal(getattr(one, field), getattr(two, field))


_CAN_FORK = """
import threading, zenoh
from cosim.service.spawn import can_fork
seen = [can_fork()]
stop = threading.Event()
thread = threading.Thread(target=stop.wait)
thread.start()
seen.append(can_fork())
stop.set(); thread.join()
seen.append(can_fork())
session = zenoh.open(zenoh.Config())
seen.append(can_fork())
session.close()
print(seen)
"""


def test_no_fork_beside_a_python_thread_or_zenohs_runtime():
    out = subprocess.run([sys.executable, "-c", _CAN_FORK], capture_output=True, text=True, timeout=300)
    assert out.stdout.strip() == "[True, False, True, False]", out.stderr[-2000:]


_FORKED = """
from cosim.scenario import load_scenario
from cosim.service.nodes.common import NodeConfig
from cosim.service.nodes.entry import node_process
from cosim.service.spawn import ForkedNode
scenario = load_scenario("paper")
bad = ForkedNode("plant", lambda reports: node_process("plant", NodeConfig(scenario, "no good"), reports))
waiting = ForkedNode("plant", lambda reports: node_process("plant", NodeConfig(scenario, "alone"), reports))
next(line for line in waiting.stderr if "waiting for the" in line)
waiting.terminate()
print(bad.wait(timeout=300), bad.stderr.read().strip().splitlines()[-1])
print(waiting.wait(timeout=300), waiting.poll())
"""


def test_a_forked_node_reports_its_exit_status_and_stderr_as_a_process_would():
    out = subprocess.run([sys.executable, "-c", _FORKED], capture_output=True, text=True, timeout=300)
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 2, out.stderr[-2000:]
    status, message = lines[0].split(" ", 1)
    assert status == "2" and message.startswith("cosim plant: error: run id must be") and "'no good'" in message
    # SIGTERM at the barrier: the node stops as a plant does on SIGTERM, with the status of an interrupt.
    assert lines[1] == "130 130", lines[1]


def test_a_nodes_reports_cross_their_pipe_typed_and_whole():
    import itertools
    import os

    from cosim.service.nodes.common import NodeResult
    from cosim.service.reports import ReportWriter, read_reports

    read_fd, write_fd = os.pipe()
    writer = ReportWriter(write_fd)
    result = NodeResult("recorder", False, "log_incomplete", "samples are missing", 41, log="x.mcap", rejected=2,
                        wall_s=1.5, extra={"messages_Control": 40.0})
    writer.progress({"k": 40, "t": 0.04, "samples_per_s": 1000.0})
    writer.result(result)
    with os.fdopen(read_fd, "r", encoding="utf-8") as file:
        assert list(itertools.islice(read_reports(file), 2)) == [("progress", {"k": 40, "t": 0.04, "samples_per_s": 1000.0}),
                                            ("result", result)]
