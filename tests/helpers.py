"""What several test files share: the in-process loop a zenoh run must equal, and a run's three
nodes started by hand as processes, each with its own command line (as on three hosts)."""
from __future__ import annotations

import subprocess
from pathlib import Path

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim.log.rows import RunLog
from cosim.scenario import Scenario, write_resolved
from cosim.service.launch import node_commands
from cosim.service.transport import NODES, free_port
from plants.spec import open_plant

#: Addresses of hosts A and B, inside the two network namespaces of the ``hosts`` fixture only.
HOST_A, HOST_B = "10.231.7.1", "10.231.7.2"


def in_process(scenario: Scenario, plant=None) -> RunLog:
    """The closed loop of ``scenario`` in this process (its own plant unless ``plant``): what a
    lockstep run over zenoh logs, bit for bit."""
    plant = open_plant(scenario.plant, scenario.base_dir) if plant is None else plant
    return closed_loop(make_controller(scenario.problem, scenario.solver), plant, scenario.x0, scenario.duration,
                       scenario.Ts)


def node_ports() -> dict[str, int]:
    """A free loopback port for each node of a run, three different ones."""
    ports: dict[str, int] = {}
    while len(set(ports.values())) < len(NODES):
        ports = {node: free_port() for node in NODES}
    return ports


def hand_commands(scenario: Scenario, folder: Path, run_id: str, log: Path, wait_for_viewer: bool = False,
                  ) -> tuple[dict[str, list[str]], dict[str, int]]:
    """The nodes' command lines on ``scenario`` (written as resolved into ``folder``) and their ports."""
    ports = node_ports()
    resolved = write_resolved(scenario, Path(folder) / f"{run_id}.json")
    return node_commands(resolved, run_id, log, ports, wait_for_viewer), ports


def start(commands: dict[str, list[str]]) -> dict[str, subprocess.Popen]:
    """Each command as a process with its stdout and stderr piped (text), no stdin."""
    return {node: subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True) for node, command in commands.items()}


def reap(procs: dict[str, subprocess.Popen]) -> None:
    """Kill whichever process still runs and wait for every one."""
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
        proc.wait()
