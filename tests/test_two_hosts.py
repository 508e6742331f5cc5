"""Plant and controller on two hosts: two network namespaces joined by a veth pair.

Host A (namespace ``<A>``, 10.231.7.1/24) runs ``cosim plant``; host B (``<B>``,
10.231.7.2/24) runs ``cosim controller`` and ``cosim record``. The addresses exist only
inside the two namespaces, so no traffic leaves them. The logged trajectory must equal the
single-host in-process loop bit for bit. Needs root and ``ip netns`` (CI runs as root).
"""
from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import sys

import numpy as np
import pytest

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim.log.reader import read_log
from cosim.scenario import load_scenario
from plants.spec import open_plant

HOST_A, HOST_B = "10.231.7.1", "10.231.7.2"
PORTS = {"plant": 7447, "controller": 7448, "recorder": 7449}
HOST_OF = {"plant": HOST_A, "controller": HOST_B, "recorder": HOST_B}
DURATION = 0.25


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


@pytest.fixture
def hosts():
    """Two namespaces (A, B) joined by a veth pair; removed again by the finalizer."""
    if shutil.which("ip") is None:
        pytest.skip("the iproute2 'ip' command is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs the tests as root)")
    tag = secrets.token_hex(3)
    a, b = f"cosimA{tag}", f"cosimB{tag}"
    made = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
    except subprocess.CalledProcessError as exc:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.strip()}")
    try:
        _ip("link", "add", f"va{tag}", "netns", a, "type", "veth", "peer", "name", f"vb{tag}", "netns", b)
        for ns, dev, address in ((a, f"va{tag}", HOST_A), (b, f"vb{tag}", HOST_B)):
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield {"plant": a, "controller": b, "recorder": b}
    finally:
        # Deleting a namespace deletes its end of the veth pair, and with it the other end.
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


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
