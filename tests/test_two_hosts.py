"""Plant and controller on two hosts: two network namespaces joined by a veth pair.

Host A (namespace ``<A>``, 10.231.7.1/24) runs ``cosim plant``; host B (``<B>``,
10.231.7.2/24) runs ``cosim controller`` and ``cosim record``. The addresses exist only
inside the two namespaces, so no traffic leaves them. The logged trajectory must equal the
single-host in-process loop bit for bit. Needs root and ``ip netns`` (CI runs as root): the ``hosts`` fixture of ``conftest.py``.
"""
from __future__ import annotations

import secrets
import subprocess
import sys

import numpy as np
import pytest
from helpers import HOST_A, HOST_B

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim.log.reader import read_log
from cosim.scenario import load_scenario
from plants.spec import open_plant

pytestmark = pytest.mark.process

PORTS = {"plant": 7447, "controller": 7448, "recorder": 7449}
HOST_OF = {"plant": HOST_A, "controller": HOST_B, "recorder": HOST_B}
DURATION = 0.25


def test_plant_and_controller_on_two_hosts_log_the_single_host_trajectory(tmp_path, hosts):
    run_id = "hosts" + secrets.token_hex(3)
    log = tmp_path / "two_hosts.mcap"
    verbs = {"plant": "plant", "controller": "controller", "recorder": "record"}
    procs = {}
    try:
        for node, ns in hosts.items():
            command = ["ip", "netns", "exec", ns, sys.executable, "-m", "cosim.cli", verbs[node],
                       "--run-id", run_id, "--duration", str(DURATION),
                       "--listen", f"tcp/{HOST_OF[node]}:{PORTS[node]}"]
            for other in PORTS:
                if other != node:
                    command += ["--connect", f"tcp/{HOST_OF[other]}:{PORTS[other]}"]
            if node == "recorder":
                command += ["--log", str(log)]
            procs[node] = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                           stderr=subprocess.PIPE, text=True)
        outs = {node: proc.communicate(timeout=90) for node, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert all(p.returncode == 0 for p in procs.values()), {n: o[1][-800:] for n, o in outs.items()}
    scenario = load_scenario(None).with_overrides({"run.duration": DURATION})
    ref = closed_loop(make_controller(scenario.problem, scenario.solver), open_plant(scenario.plant, scenario.base_dir),
                   scenario.x0, scenario.duration, scenario.Ts)
    run = read_log(log)
    K = len(ref.u)
    assert np.array_equal(run.k, np.arange(K + 1))
    assert np.array_equal(run.x, ref.x) and np.array_equal(run.u[:K], ref.u)
    assert run.end is not None and run.end.ok and run.end.samples == K
