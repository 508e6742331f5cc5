"""``cosim run``: one command that runs a scenario as three zenoh processes and sums it up.

The scenario is validated first (nothing starts on bad input). Then a fresh run id and
free loopback ports are picked and the plant, controller and recorder start, fully meshed
over ``tcp/127.0.0.1``: forked from this process where that is safe, each calling its
node's ``run`` with the Scenario object; else each a new interpreter running
``cosim <verb>`` on the scenario as resolved, in a file (:mod:`.spawn`). Each reports its
result, and the recorder its progress, on a pipe of its own (:mod:`.reports`); the progress
drives the bar on stderr (:mod:`.console`), and at the end the log is read back for the
summary. Ctrl-C or SIGTERM stops every child cleanly (each sends its end-of-run, the recorder
finishes the file); a child that does not stop in time is killed.

Processes rather than ``multiprocessing``: each node is then exactly what a user starts by
hand on another host.
"""
from __future__ import annotations

import dataclasses
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import IO

from cosim.scenario import Scenario, write_resolved
from cosim.scenario.build import check_plant
from cosim.service.console import RunConsole
from cosim.service.nodes.common import NodeConfig, NodeResult
from cosim.service.nodes.entry import node_process
from cosim.service.reports import read_reports
from cosim.service.spawn import ForkedNode, can_fork, start_process
from cosim.service.summary import RunSummary, summarize
from cosim.service.transport import NODES, free_port

#: The nodes in start order, with their verbs.
VERBS = {"recorder": "record", "controller": "controller", "plant": "plant"}
#: After one child failed, how long the others get to stop on their own [s].
STOP_GRACE_S = 3.0
#: After SIGTERM, how long a child gets before SIGKILL [s].
KILL_GRACE_S = 3.0


def new_run_id() -> str:
    """A fresh run id: UTC date and time plus 6 random hex digits."""
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + secrets.token_hex(3)


def node_configs(scenario: Scenario, run_id: str, ports: dict[str, int], wait_for_viewer: bool = False,
                 pin: bool = False) -> dict[str, NodeConfig]:
    """Each node's configuration: its own listening port and a connection to each other node's
    (``wait_for_viewer``: the start barrier also waits for a live viewer; ``pin``: each node
    pins its CPUs at the barrier, :mod:`cosim.service.cpus`)."""
    return {node: NodeConfig(
        scenario, run_id, listen=(f"tcp/127.0.0.1:{ports[node]}",),
        connect=tuple(f"tcp/127.0.0.1:{port}" for other, port in ports.items() if other != node),
        peers=NODES, watchers=("viewer",) if wait_for_viewer else (), pin=pin,
    ) for node in VERBS}


def node_commands(scenario_file: str | Path, run_id: str, log_path: Path, ports: dict[str, int],
                  wait_for_viewer: bool = False, pin: bool = False) -> dict[str, list[str]]:
    """The command line of each node, as a user types it on this host or another: the scenario
    file (a scenario built in Python: :func:`cosim.scenario.write_resolved` it first), its own
    listening port and a connection to each other node's, the recorder's progress lines on
    stdout (``wait_for_viewer``, ``pin``: as for :func:`node_configs`)."""
    commands = {}
    for node, verb in VERBS.items():
        command = [sys.executable, "-m", "cosim.cli", verb, str(scenario_file)]
        command += ["--run-id", run_id, "--listen", f"tcp/127.0.0.1:{ports[node]}"]
        for other, port in ports.items():
            if other != node:
                command += ["--connect", f"tcp/127.0.0.1:{port}"]
        if verb == "record":
            command += ["--log", str(log_path), "--progress"]
        if wait_for_viewer:
            command += ["--wait-for-viewer"]
        if pin:
            command += ["--pin"]
        commands[node] = command
    return commands


class _Child:
    """One node process, what it printed and what it reported."""

    def __init__(self, node: str, process: subprocess.Popen[str] | ForkedNode, reports: IO[str] | None,
                 out: RunConsole) -> None:
        self.node = node
        self.process = process
        self.result: NodeResult | None = None
        self.stderr: list[str] = []
        self._out = out
        self._threads = [
            threading.Thread(target=self._read_stdout, daemon=True),
            threading.Thread(target=self._read_stderr, daemon=True),
        ]
        if reports is not None:
            self._threads.append(threading.Thread(target=self._read_reports, args=(reports,), daemon=True))
        for thread in self._threads:
            thread.start()

    def _read_reports(self, reports: IO[str]) -> None:
        with reports:
            for kind, value in read_reports(reports):
                if kind == "result":
                    self.result = value
                else:
                    self._out.update(value)

    def _read_stdout(self) -> None:
        for line in self.process.stdout:
            self._out.message(f"[{self.node}] {line.rstrip()}")

    def _read_stderr(self) -> None:
        for line in self.process.stderr:
            self.stderr.append(line.rstrip())
            self._out.message(f"[{self.node}] {line.rstrip()}")

    def join(self) -> None:
        for thread in self._threads:
            thread.join(timeout=2.0)

    @property
    def running(self) -> bool:
        return self.process.poll() is None


def _start(node: str, config: NodeConfig, command: list[str] | None) -> tuple[subprocess.Popen[str] | ForkedNode, IO[str]]:
    """Start one node: forked with ``config`` (``command`` None), else ``command`` in a new
    interpreter; the process and the read end of its report pipe."""
    if command is None:
        process = ForkedNode(VERBS[node], lambda reports: node_process(node, config, reports))
        return process, process.reports
    read_fd, write_fd = os.pipe()
    try:
        process = start_process([*command, "--report-fd", str(write_fd)], report_fd=write_fd)
    except BaseException:
        os.close(read_fd)
        raise
    finally:
        os.close(write_fd)
    return process, os.fdopen(read_fd, "r", buffering=1, encoding="utf-8")


def run(scenario: Scenario, *, log: str | Path | None = None, progress: bool = True,
        viewer: Sequence[str] | None = None, from_start: bool = False, fork: bool | None = None) -> RunSummary:
    """Run ``scenario`` as three zenoh processes on this host and return the summary.

    Forked nodes get ``scenario`` itself; nodes in a new interpreter load it as resolved
    from a temporary file (:func:`cosim.scenario.write_resolved`), so they run exactly what
    ``scenario`` is, however it was made (a file, a shipped name, TOML text, overrides).

    Parameters
    ----------
    scenario : Scenario
        From :func:`cosim.load_scenario` or :func:`cosim.scenario.parse_scenario`, with any overrides.
    log : str or Path, optional
        The MCAP file; default ``[log] path``, else ``<[log] dir>/<run-id>.mcap``.
    progress : bool
        Show the progress bar on stderr.
    viewer : sequence of str, optional
        Also start a live viewer, ``cosim view <run-id>`` connected to every node, with these
        arguments (e.g. ``["--to", URL]``); it is no node of the run (it may fail or be killed
        without effect on the run) and gets until :data:`KILL_GRACE_S` after the run to finish.
    from_start : bool
        The nodes' start barrier also waits for the viewer, so it shows sample 0.
    fork : bool, optional
        Fork the nodes from this process (True) or start each in a new interpreter (False);
        default: fork when :func:`cosim.service.spawn.can_fork` (no thread running here).

    Raises
    ------
    plants.errors.PlantError
        The plant cannot be built as the scenario says (checked before any process starts).
    """
    plant = check_plant(scenario)
    start = time.monotonic()
    run_id = new_run_id()
    if log is not None:
        log_path = Path(log)
    elif scenario.log.path is not None:
        log_path = Path(scenario.log.path)
    else:
        log_path = Path(scenario.log.dir) / f"{run_id}.mcap"
    scenario = dataclasses.replace(scenario, log=dataclasses.replace(scenario.log, path=str(log_path)))
    ports: dict[str, int] = {}
    while len(set(ports.values())) < 3:
        ports = {node: free_port() for node in ("plant", "controller", "recorder")}
    samples = int(round(scenario.duration / scenario.Ts))
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    wait_for_viewer = viewer is not None and from_start
    configs = node_configs(scenario, run_id, ports, wait_for_viewer, pin=True)
    # Every node is started before this process starts a thread (the console's, the pipes'
    # readers): then each may be forked from it (cosim.service.spawn). A start that fails
    # (or Ctrl-C meanwhile) takes the nodes already started with it.
    fork = can_fork() if fork is None else fork
    folder = None if fork else Path(tempfile.mkdtemp(prefix="cosim-run-"))
    commands = {} if folder is None else node_commands(
        write_resolved(scenario, folder / f"{run_id}.json"), run_id, log_path, ports, wait_for_viewer, pin=True)
    processes: dict[str, tuple[subprocess.Popen[str] | ForkedNode, IO[str]]] = {}
    try:
        for node, config in configs.items():
            processes[node] = _start(node, config, commands.get(node))
    except BaseException:
        for process, reports in processes.values():
            process.kill()
            process.wait()
            reports.close()
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    console = RunConsole(samples, scenario.Ts, progress)
    children = [_Child(node, process, reports, console) for node, (process, reports) in processes.items()]
    watcher: list[_Child] = []
    interrupted = False
    try:
        if viewer is not None:
            command = [sys.executable, "-m", "cosim.cli", "view", run_id, *viewer, "--timeout",
                       f"{3 * scenario.transport.timeout_s:g}"]
            command += [arg for port in ports.values() for arg in ("--connect", f"tcp/127.0.0.1:{port}")]
            watcher.append(_Child("viewer", start_process(command), None, console))
        failed_at: float | None = None
        while any(c.running for c in children):
            if stop.is_set() and not interrupted:
                interrupted = True
                console.message("cosim run: stopping the nodes")
                _interrupt(children)
            if failed_at is None and any(c.process.poll() not in (None, 0) for c in children):
                failed_at = time.monotonic()
            if failed_at is not None and time.monotonic() - failed_at > STOP_GRACE_S:
                _terminate([c for c in children if c.running])
                failed_at = float("inf")
            console.refresh()
            time.sleep(0.05)
        if watcher and watcher[0].running:
            try:  # the viewer sends its last rows, then leaves on its own
                watcher[0].process.wait(timeout=KILL_GRACE_S)
            except subprocess.TimeoutExpired:
                pass
    finally:
        _terminate([c for c in children + watcher if c.running])
        for child in children + watcher:
            child.join()
        for s, handler in previous.items():
            signal.signal(s, handler)
        console.close()
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
    return summarize(
        run_id, plant, log_path, {c.node: c.result for c in children}, {c.node: c.process.returncode for c in children},
        {c.node: c.stderr[-1] if c.stderr else "" for c in children}, time.monotonic() - start, interrupted,
    )


def _interrupt(children: list[_Child]) -> None:
    """Stop a run on the user's request: the plant first, so its end-of-run reaches the log.

    SIGTERM makes the plant publish an end-of-run ("interrupted"); the controller and the
    recorder end on it, the recorder after logging it and finishing the file. Whoever is
    still running after :data:`KILL_GRACE_S` gets SIGTERM (then SIGKILL) directly.
    """
    first = [c for c in children if c.node == "plant" and c.running]
    for child in first:
        child.process.terminate()
    deadline = time.monotonic() + (KILL_GRACE_S if first else 0.0)
    while any(c.running for c in children) and time.monotonic() < deadline:
        time.sleep(0.01)
    _terminate([c for c in children if c.running])


def _terminate(children: list[_Child]) -> None:
    """SIGTERM, then SIGKILL after :data:`KILL_GRACE_S`; returns when all have exited."""
    for child in children:
        if child.running:
            child.process.terminate()
    deadline = time.monotonic() + KILL_GRACE_S
    for child in children:
        try:
            child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.process.kill()
            child.process.wait()
