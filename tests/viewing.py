"""Runs watched by a live viewer in tests: node and viewer processes whose output is collected,
and a recording's columns read back with Rerun's own reader."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pyarrow as pa
import rerun.chunk as rrc
from helpers import hand_commands

from cosim.scenario import load_scenario

#: Generous cap of every wait on a process [s] (a loaded 2-core machine).
CAP_S = 120.0


def rrd_columns(path) -> tuple[dict[str, dict[str, list]], dict[str, dict[str, list]]]:
    """Temporal columns by entity (rows sorted by sample) and the last static columns by entity."""
    temporal: dict[str, dict[str, list]] = {}
    static: dict[str, dict[str, list]] = {}
    for chunk in rrc.RrdReader(str(path)).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        values = {}
        for name in batch.schema.names:
            if name == "rerun.controls.RowId":
                continue
            column = batch.column(name)
            if pa.types.is_duration(column.type):
                column = column.cast(pa.int64())
            values[name] = column.to_pylist()
        if chunk.is_static:  # the last write wins (a live view re-sends the growing statics)
            static.setdefault(chunk.entity_path, {}).update({name: column[-1:] for name, column in values.items()})
            continue
        target = temporal.setdefault(chunk.entity_path, {})
        for name, column in values.items():
            target.setdefault(name, []).extend(column)
    for entity, cols in temporal.items():
        order = np.argsort(cols["sample"], kind="stable")
        temporal[entity] = {name: [column[i] for i in order] for name, column in cols.items()}
    return temporal, static


def viewed_scenario(duration: float):
    """The paper's scenario over ``duration`` [s] with a start barrier of 2 min (3 x timeout_s): a
    viewer importing Rerun on a loaded machine, in another network namespace, has been seen to
    take more than the default 30 s to arrive."""
    return load_scenario("paper", overrides={"run.duration": duration, "transport.timeout_s": 40.0})


class Proc:
    """A process whose output lines are collected by threads (so its pipes never fill)."""

    def __init__(self, command: list[str]) -> None:
        self.lines: list[str] = []
        self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
        self._threads = [threading.Thread(target=self._read, args=(s,), daemon=True)
                         for s in (self.process.stdout, self.process.stderr)]
        for thread in self._threads:
            thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip())

    def wait_line(self, text: str, others: dict[str, Proc] | None = None) -> str:
        """The first line holding ``text``; a failure also shows the last lines of ``others``."""
        deadline = time.monotonic() + CAP_S
        while time.monotonic() < deadline:
            found = [line for line in self.lines if text in line]
            if found:
                return found[0]
            assert self.process.poll() is None or any(text in line for line in self.lines), self.lines[-20:]
            time.sleep(0.02)
        context = {name: proc.lines[-10:] for name, proc in (others or {}).items()}
        raise AssertionError(f"no line with {text!r} within {CAP_S} s: {self.lines[-20:]}; the others said {context}")

    def wait(self) -> int:
        rc = self.process.wait(timeout=CAP_S)
        for thread in self._threads:
            thread.join(timeout=5)
        return rc

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


def start_run(tmp_path, duration: float, wait_for_viewer: bool, run_id: str, prefix: list[str] | None = None,
              host: str = "127.0.0.1") -> tuple[dict[str, Proc], dict[str, int]]:
    """The three node processes of a run on ``host``, as ``cosim run`` starts them."""
    commands, ports = hand_commands(viewed_scenario(duration), tmp_path, run_id, tmp_path / "run.mcap", wait_for_viewer)
    procs = {}
    for node, command in commands.items():
        command = [c.replace("127.0.0.1", host) if c.startswith("tcp/") else c for c in command]
        procs[node] = Proc([*(prefix or []), *command])
    return procs, ports


def viewer_process(run_id: str, endpoints: list[str], out, prefix: list[str] | None = None) -> Proc:
    """``cosim view`` of run ``run_id`` connected to ``endpoints``, recording into ``out`` (.rrd)."""
    connect = [a for endpoint in endpoints for a in ("--connect", endpoint)]
    return Proc([*(prefix or []), sys.executable, "-m", "cosim.cli", "view", run_id, *connect,
                 "--save", str(out), "--timeout", "60"])


def finish(procs: dict[str, Proc]) -> dict[str, int]:
    """Each process's exit status once it ended (within :data:`CAP_S`); every one killed after."""
    try:
        return {node: proc.wait() for node, proc in procs.items()}
    finally:
        for proc in procs.values():
            proc.kill()
