"""``cosim run``: one command that runs a scenario as three zenoh processes and sums it up.

The scenario is validated first (nothing starts on bad input). Then a fresh run id and
free ports are picked (on loopback, or on the address of ``--listen``: :func:`listen_endpoints`),
printed with the command that joins a viewer from another host, and the plant, controller and
recorder start, fully meshed: forked from this process where that is safe, each calling its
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

from cosim.errors import ConfigError
from cosim.scenario import Scenario, write_resolved
from cosim.scenario.build import check_plant
from cosim.service.console import RunConsole, start_block
from cosim.service.nodes.common import NodeConfig, NodeResult
from cosim.service.nodes.entry import node_process
from cosim.service.reports import read_reports
from cosim.service.spawn import ForkedNode, can_fork, start_process
from cosim.service.summary import RunSummary, summarize
from cosim.service.transport import NODES, free_port, session_config

#: The nodes in start order, with their verbs.
VERBS = {"recorder": "record", "controller": "controller", "plant": "plant"}
#: After one child failed, how long the others get to stop on their own [s].
STOP_GRACE_S = 3.0
#: After SIGTERM, how long a child gets before SIGKILL [s].
KILL_GRACE_S = 3.0


def new_run_id() -> str:
    """A fresh run id: UTC date and time plus 6 random hex digits."""
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + secrets.token_hex(3)


def listen_endpoints(scenario: Scenario, listen: str | None = None) -> dict[str, str]:
    """Each node's listening endpoint, its port picked free: ``listen``, else the scenario's one
    ``[transport] listen``, else loopback.

    Parameters
    ----------
    scenario : Scenario
        Its ``[transport]``: TLS (with a certificate and key) makes the default protocol ``tls``.
    listen : str, optional
        ``PROTO/HOST:PORT`` or ``HOST`` (e.g. ``tcp/10.0.0.2:0``, ``10.0.0.2``): the nodes listen
        on ``HOST``, port 0 or none meaning ports picked free, another ``PORT`` the ports
        ``PORT``, ``PORT + 1``, ``PORT + 2`` (recorder, controller, plant).

    Raises
    ------
    ConfigError
        More than one listen endpoint in the scenario, a malformed address, or ``HOST`` is no
        address of this host.
    """
    if listen is None and len(scenario.transport.listen) > 1:
        raise ConfigError(f"cosim run listens on one address, the scenario's [transport] listen names "
                          f"{len(scenario.transport.listen)}; keep one (the nodes' ports are picked on it)")
    address = listen or (scenario.transport.listen[0] if scenario.transport.listen else "127.0.0.1")
    tls = scenario.transport.tls
    proto = "tls" if tls is not None and tls.cert is not None and tls.key is not None else "tcp"
    if "/" in address:
        proto, address = address.split("/", 1)
    host, _, port_text = address.rpartition(":") if address.count(":") == 1 or address.startswith("[") \
        else (address, "", "0")
    host = host.strip("[]")
    if not host or not port_text.isdigit():
        raise ConfigError(f"--listen {listen or address!r}: give PROTO/HOST:PORT or HOST, e.g. tcp/10.0.0.2:0")
    port = int(port_text)
    if port:
        return {node: f"{proto}/{_bracketed(host)}:{port + i}" for i, node in enumerate(VERBS)}
    ports: dict[str, int] = {}
    try:
        while len(set(ports.values())) < len(VERBS):
            ports = {node: free_port(host) for node in VERBS}
    except OSError as exc:
        raise ConfigError(f"cannot listen on {host}: {exc.strerror} (give an address of this host, "
                          "or 0.0.0.0 for every interface)") from None
    return {node: f"{proto}/{_bracketed(host)}:{port}" for node, port in ports.items()}


def _bracketed(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def connect_endpoint(endpoint: str) -> str:
    """Where a node on this host reaches ``endpoint``: the same, but loopback for every-interface
    addresses (``0.0.0.0``, ``[::]``)."""
    for wildcard, local in (("/0.0.0.0:", "/127.0.0.1:"), ("/[::]:", "/[::1]:")):
        endpoint = endpoint.replace(wildcard, local)
    return endpoint


def node_configs(scenario: Scenario, run_id: str, endpoints: dict[str, str], wait_for_viewer: bool = False,
                 pin: bool = False) -> dict[str, NodeConfig]:
    """Each node's configuration: its own listening endpoint (of :func:`listen_endpoints`) and a
    connection to each other node's (``wait_for_viewer``: the start barrier also waits for a live
    viewer; ``pin``: each node pins its CPUs at the barrier, :mod:`cosim.service.cpus`)."""
    return {node: NodeConfig(
        scenario, run_id, listen=(endpoints[node],),
        connect=tuple(connect_endpoint(e) for other, e in endpoints.items() if other != node),
        peers=NODES, watchers=("viewer",) if wait_for_viewer else (), pin=pin,
    ) for node in VERBS}


def loopback_endpoints(ports: dict[str, int]) -> dict[str, str]:
    """``tcp/127.0.0.1:PORT`` of each node's port."""
    return {node: f"tcp/127.0.0.1:{port}" for node, port in ports.items()}


def node_commands(scenario_file: str | Path, run_id: str, log_path: Path, ports: dict[str, int],
                  wait_for_viewer: bool = False, pin: bool = False,
                  endpoints: dict[str, str] | None = None) -> dict[str, list[str]]:
    """The command line of each node, as a user types it on this host or another: the scenario
    file (a scenario built in Python: :func:`cosim.scenario.write_resolved` it first), its own
    listening endpoint and a connection to each other node's, the recorder's progress lines on
    stdout (``endpoints``: each node's, default ``tcp/127.0.0.1`` on its port of ``ports``;
    ``wait_for_viewer``, ``pin``: as for :func:`node_configs`)."""
    endpoints = endpoints or loopback_endpoints(ports)
    commands = {}
    for node, verb in VERBS.items():
        command = [sys.executable, "-m", "cosim.cli", verb, str(scenario_file)]
        command += ["--run-id", run_id, "--listen", endpoints[node]]
        for other, endpoint in endpoints.items():
            if other != node:
                command += ["--connect", connect_endpoint(endpoint)]
        if verb == "record":
            command += ["--log", str(log_path), "--progress"]
        if wait_for_viewer:
            command += ["--wait-for-viewer"]
        if pin:
            command += ["--pin"]
        commands[node] = command
    return commands


def join_command(run_id: str, endpoints: dict[str, str], scenario_name: str | None = None,
                 secured: bool = False) -> str:
    """The ``cosim view`` command that joins run ``run_id`` from another host (``secured``: the
    run uses TLS or a password, so the viewer takes the scenario's ``[transport]`` too)."""
    command = f"cosim view {run_id}" + "".join(f" --connect {e}" for e in endpoints.values())
    if secured:
        command += f" --scenario {scenario_name or 'SCENARIO'}"
    return command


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
        viewer: Sequence[str] | None = None, from_start: bool = False, fork: bool | None = None,
        listen: str | None = None, scenario_name: str | None = None) -> RunSummary:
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
        Show on stderr, before any node starts, the run id, the nodes' endpoints and the
        ``cosim view`` command that joins the run (one block), then the progress bar.
    viewer : sequence of str, optional
        Also start a live viewer, ``cosim view <run-id>`` connected to every node, with these
        arguments (e.g. ``["--to", URL]``); it is no node of the run (it may fail or be killed
        without effect on the run) and gets until :data:`KILL_GRACE_S` after the run to finish.
    from_start : bool
        The nodes' start barrier also waits for a viewer (``viewer``'s, or one that joins
        from elsewhere with the printed command), so it shows sample 0.
    fork : bool, optional
        Fork the nodes from this process (True) or start each in a new interpreter (False);
        default: fork when :func:`cosim.service.spawn.can_fork` (no thread running here).
    listen : str, optional
        The address the nodes listen on (:func:`listen_endpoints`; default the scenario's
        ``[transport] listen``, else loopback), so a viewer on another host can join.
    scenario_name : str, optional
        The scenario as the user named it, for the join command of a run with TLS or a password.

    Raises
    ------
    ConfigError
        ``listen`` is malformed or no address of this host.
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
    endpoints = listen_endpoints(scenario, listen)
    session_config(scenario.transport, list(endpoints.values()))  # TLS files and password: one line, nothing started
    samples = int(round(scenario.duration / scenario.Ts))
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    wait_for_viewer = from_start
    configs = node_configs(scenario, run_id, endpoints, wait_for_viewer, pin=True)
    # Every node is started before this process starts a thread (the console's, the pipes'
    # readers): then each may be forked from it (cosim.service.spawn). A start that fails
    # (or Ctrl-C meanwhile) takes the nodes already started with it.
    fork = can_fork() if fork is None else fork
    folder = None if fork else Path(tempfile.mkdtemp(prefix="cosim-run-"))
    commands = {} if folder is None else node_commands(
        write_resolved(scenario, folder / f"{run_id}.json"), run_id, log_path, {}, wait_for_viewer, pin=True,
        endpoints=endpoints)
    if progress:
        secured = scenario.transport.tls is not None or scenario.transport.auth is not None
        print(start_block(run_id, endpoints, join_command(run_id, endpoints, scenario_name, secured)),
              file=sys.stderr, flush=True)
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
            command += [arg for e in endpoints.values() for arg in ("--connect", connect_endpoint(e))]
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
