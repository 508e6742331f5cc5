"""What a live viewer costs a run, and how far it lags: the paper's scenario with and without ``cosim view``.

Both variants start the three nodes exactly as ``cosim run`` does (same command lines, same
CPU pinning from ``cosim.service.cpus.node_cpus``, each node pinning itself at its barrier; the viewer is pinned as ``cosim run
--view`` pins it, beside the recorder). "with" adds a ``cosim view`` process sending to a
``rerun --serve-web`` server on loopback (what ``cosim run --view serve`` starts; no browser
is attached, the machine has no display), and starts the nodes with ``--wait-for-viewer`` so
the viewer sees every sample. The runs alternate (with, without, ...) so both see the same
machine load. The run's wall time is the plant's own, from its start barrier to its end
(the lockstep loop); the viewer's lag is, per sample shown, the wall time from the plant
publishing it to its batch going to Rerun (median and max over the run).

    python benchmarks/live_view.py [--duration 20] [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.scenario import load_scenario, write_resolved
from cosim.service.launch import new_run_id, node_commands
from cosim.service.nodes.common import RESULT_PREFIX, NodeResult
from cosim.service.transport import free_port
from cosim.view.sinks import Sinks

#: Target of issue 14: a viewer makes the lockstep run at most this much slower.
TARGET = 0.05
#: Targets of issue 26 on one quiet host (load < 1): the viewer's lag behind the plant, median
#: and max [s].
LAG_MEDIAN_TARGET_S, LAG_MAX_TARGET_S = 0.10, 0.25


def _result(out: str) -> NodeResult:
    line = next(li for li in out.splitlines() if li.startswith(RESULT_PREFIX))
    return NodeResult.from_json(line[len(RESULT_PREFIX):])


def run_once(duration: float, folder: Path, grpc_url: str | None) -> tuple[float, NodeResult | None]:
    """(the plant's run wall [s], the viewer's result) of one run; ``grpc_url`` None: no viewer."""
    run_id = new_run_id()
    ports: dict[str, int] = {}
    while len(set(ports.values())) < 3:
        ports = {node: free_port() for node in ("plant", "controller", "recorder")}
    resolved = write_resolved(load_scenario(None, {"run.duration": duration}), folder / f"{run_id}.json")
    commands = node_commands(resolved, run_id, folder / f"{run_id}.mcap", ports, wait_for_viewer=grpc_url is not None,
                             pin=True)
    if grpc_url is not None:
        commands["viewer"] = [sys.executable, "-m", "cosim.cli", "view", run_id, "--to", grpc_url, "--timeout", "120",
                              *[a for p in ports.values() for a in ("--connect", f"tcp/127.0.0.1:{p}")]]
    procs = {node: subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    process_group=0)
             for node, command in commands.items()}
    results: dict[str, NodeResult] = {}
    for node, proc in procs.items():
        out, err = proc.communicate(timeout=600)
        if proc.returncode != 0:
            raise SystemExit(f"{node} failed: {err[-2000:]}")
        results[node] = _result(out)
    for path in folder.glob("*.mcap"):
        path.unlink()
    return results["plant"].wall_s, results.get("viewer")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    load_before = os.getloadavg()
    rows: dict[bool, list[tuple[float, NodeResult | None]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory() as tmp, Sinks(serve=True) as server:
        for _ in range(args.repeat):
            for viewer in (True, False):
                rows[viewer].append(run_once(args.duration, Path(tmp), server.urls["grpc"] if viewer else None))
                time.sleep(0.5)
    load_after = os.getloadavg()
    K = int(round(args.duration / 1e-3))
    print(f"# live view: paper scenario, {args.duration:g} s = {K} samples, lockstep, over zenoh, with a "
          f"cosim view process (to a loopback rerun --serve-web) vs without, alternating, {args.repeat} runs each")
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}, "
          f"Python {platform.python_version()}")
    print(f"# load average (1, 5, 15 min) before {tuple(round(v, 2) for v in load_before)}, "
          f"after {tuple(round(v, 2) for v in load_after)} (the machine is shared with other jobs)")
    print()
    print("| run | viewer | run wall [s] | samples/s | rows shown | thinned | lag median [ms] | lag max [ms] |")
    print("|---|---|---|---|---|---|---|---|")
    for i in range(args.repeat):
        for viewer in (True, False):
            wall, v = rows[viewer][i]
            shown = (f"{v.samples} | {v.extra['thinned']:.0f} | {v.extra['lag_median_s'] * 1e3:.0f} | "
                     f"{v.extra['lag_max_s'] * 1e3:.0f}") if v is not None else "- | - | - | -"
            print(f"| {i} | {'with' if viewer else 'without'} | {wall:.3f} | {K / wall:.0f} | {shown} |")
    on = float(np.median([r[0] for r in rows[True]]))
    off = float(np.median([r[0] for r in rows[False]]))
    slower = on / off - 1.0
    lag_median = float(np.median([r[1].extra["lag_median_s"] for r in rows[True]]))
    lag_max = float(max(r[1].extra["lag_max_s"] for r in rows[True]))
    print()
    print(f"median run wall: with a viewer {on:.3f} s, without {off:.3f} s; the viewer makes the run "
          f"{slower * 100:+.1f} % slower (target <= {TARGET * 100:.0f} %: {'met' if slower <= TARGET else 'MISSED'})")
    quiet = load_before[0] < 1.0

    def verdict(ok: bool) -> str:
        return ("met" if ok else "MISSED") if quiet else "not judged"

    print(f"viewer lag behind the plant: median {lag_median * 1e3:.0f} ms (median of the runs' medians; target <= "
          f"{LAG_MEDIAN_TARGET_S * 1e3:.0f} ms: {verdict(lag_median <= LAG_MEDIAN_TARGET_S)}), max "
          f"{lag_max * 1e3:.0f} ms (target <= {LAG_MAX_TARGET_S * 1e3:.0f} ms: {verdict(lag_max <= LAG_MAX_TARGET_S)})"
          + ("" if quiet else f"; load {load_before[0]:.2f} >= 1 at the start: not a quiet host"))
    print(json.dumps({"with_s": on, "without_s": off, "slower": slower, "lag_median_s": lag_median,
                      "lag_max_s": lag_max}))


if __name__ == "__main__":
    main()
