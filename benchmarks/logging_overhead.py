"""What logging costs a run: the paper's scenario over zenoh with the recorder vs without it, same run.

Both variants start the nodes exactly as ``cosim run`` does (same command lines, same CPU
pinning from ``cosim.service.cpus.node_cpus``, each node pinning itself at its barrier); "off" runs the plant and the controller with
``--without recorder`` and no link to a recorder. The runs alternate (on, off, on, off, ...)
so both see the same machine load. The run's wall time is the longest of the nodes' own
(each from its start barrier until it ends), so with logging on it includes the recorder
catching up and finishing the file, not only the plant's loop. Each pair first waits for a
1-minute load below ``quiet.QUIET`` (``benchmarks/quiet.py``).

    python benchmarks/logging_overhead.py [--duration 20] [--repeat 2]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.bench.common import cpu_name
from cosim.scenario import load_scenario, write_resolved
from cosim.service.launch import new_run_id, node_commands
from cosim.service.nodes.common import RESULT_PREFIX, NodeResult
from cosim.service.transport import free_port
from quiet import QUIET, wait_quiet

TARGET = 0.10


def run_once(duration: float, folder: Path, logging: bool) -> tuple[float, float, NodeResult | None]:
    """(run wall: longest node wall from its barrier [s], command wall incl. process start [s], recorder result)."""
    run_id = new_run_id()
    ports: dict[str, int] = {}
    while len(set(ports.values())) < 3:
        ports = {node: free_port() for node in ("plant", "controller", "recorder")}
    resolved = write_resolved(load_scenario("paper", {"run.duration": duration}), folder / f"{run_id}.json")
    commands = node_commands(resolved, run_id, folder / f"{run_id}.mcap", ports, pin=True)
    if not logging:
        del commands["recorder"]
        for command in commands.values():
            command += ["--without", "recorder"]
        recorder_endpoint = f"tcp/127.0.0.1:{ports['recorder']}"
        for command in commands.values():
            i = command.index(recorder_endpoint)
            del command[i - 1:i + 1]  # the "--connect <recorder>" pair
    start = time.perf_counter()
    procs = {node: subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    process_group=0)
             for node, command in commands.items()}
    results: dict[str, NodeResult] = {}
    for node, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        if proc.returncode != 0:
            raise SystemExit(f"{node} failed: {err[-2000:]}")
        line = next(li for li in out.splitlines() if li.startswith(RESULT_PREFIX))
        results[node] = NodeResult.from_json(line[len(RESULT_PREFIX):])
    total = time.perf_counter() - start
    for path in folder.glob("*.mcap"):
        path.unlink()
    return max(r.wall_s for r in results.values()), total, results.get("recorder")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    rows: dict[bool, list[tuple[float, float, NodeResult | None]]] = {True: [], False: []}
    afters = []
    with tempfile.TemporaryDirectory() as tmp:
        for pair in range(args.repeat):
            wait_quiet()  # each pair starts on a quiet machine
            if not pair:
                load_before = os.getloadavg()
            for logging in (True, False):
                rows[logging].append(run_once(args.duration, Path(tmp), logging))
            afters.append(os.getloadavg())
    load_after = max(afters)  # the highest load right after a pair: the pair's own processes
    K = int(round(args.duration / 1e-3))
    print(f"# logging overhead: paper scenario, {args.duration:g} s = {K} samples, lockstep, over zenoh, "
          f"recorder on vs off, alternating, {args.repeat} runs each")
    print(f"# machine: {cpu_name()}, {os.cpu_count()} cores, {platform.platform()}, "
          f"Python {platform.python_version()}")
    print(f"# load average (1, 5, 15 min) before {tuple(round(v, 2) for v in load_before)}, "
          f"after {tuple(round(v, 2) for v in load_after)} (each pair waits for a 1-min load < {QUIET}; "
          "after: the highest right after a pair)")
    print()
    print("| run | logging | run wall [s] | samples/s | wall incl. start [s] | recorder CPU [us/sample] |")
    print("|---|---|---|---|---|---|")
    for i in range(args.repeat):
        for logging in (True, False):
            wall, total, recorder = rows[logging][i]
            cpu = f"{recorder.extra['cpu_s'] / K * 1e6:.0f}" if recorder is not None and "cpu_s" in recorder.extra else "-"
            print(f"| {i} | {'on' if logging else 'off'} | {wall:.3f} | {K / wall:.0f} | {total:.2f} | {cpu} |")
    on = float(np.median([r[0] for r in rows[True]]))
    off = float(np.median([r[0] for r in rows[False]]))
    overhead = on / off - 1.0
    print()
    print(f"median run wall: on {on:.3f} s, off {off:.3f} s; logging adds {overhead * 100:.1f} % "
          f"(target <= {TARGET * 100:.0f} %: {'met' if overhead <= TARGET else 'MISSED'})")
    print(json.dumps({"on_s": on, "off_s": off, "overhead": overhead}))


if __name__ == "__main__":
    main()
