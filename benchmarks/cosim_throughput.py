"""End-to-end throughput of `cosim run` against the in-process closed loop, same scenario, same run.

The paper's scenario over 20 s (20 000 samples at Ts = 1 ms), lockstep, logging on: three
processes over zenoh on loopback. The in-process baseline makes the same calls in the same
order (controller.step, plant.step) in one process. Per-sample wall time over zenoh comes
from the logged ``PlantState.wall_time_ns`` (publish to publish); the zenoh overhead is its
median minus the in-process median. ``cosim run`` pins the nodes on a 2-CPU machine (plant
and controller share one CPU, the recorder has the other; see ``cosim.service.launch.node_cpus``).

    python benchmarks/cosim_throughput.py [--duration 20] [--repeat 1]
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

from controller import make_controller
from cosim import messages
from cosim.log.reader import iter_decoded
from cosim.scenario import load_scenario
from plants.spec import open_plant


def in_process(duration: float) -> tuple[float, np.ndarray]:
    """(wall [s], per-sample wall [s] (K,)) of the closed loop in one process."""
    scenario = load_scenario("paper").with_overrides({"run.duration": duration})
    controller = make_controller(scenario.problem, scenario.solver)
    plant = open_plant(scenario.plant, scenario.base_dir)
    samples = int(round(duration / scenario.Ts))
    per = np.empty(samples)
    x = plant.reset(np.asarray(scenario.x0, dtype=float), 0.0)
    start = time.perf_counter()
    for k in range(samples):
        t0 = time.perf_counter()
        result = controller.step(0.0 + k * scenario.Ts, x)
        x = plant.step(result.u, scenario.Ts)
        per[k] = time.perf_counter() - t0
    return time.perf_counter() - start, per


def over_zenoh(duration: float, folder: Path) -> tuple[dict, np.ndarray, float]:
    """(summary, per-sample wall [s] from the log, wall of the whole command [s])."""
    log = folder / f"bench-{time.time_ns()}.mcap"
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", "--duration", repr(duration), "--log", str(log), "--json"],
        capture_output=True, text=True, check=False,
    )
    total = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"cosim run failed: {proc.stderr}")
    summary = json.loads(proc.stdout)
    wall = sorted(
        (m.k, m.wall_time_ns) for _, channel, _, m in iter_decoded(log)
        if channel.topic.endswith("/" + messages.TOPICS["PlantState"])
    )
    per = np.diff(np.array([w for _, w in wall], dtype=float)) * 1e-9
    log.unlink()
    return summary, per, total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    rows = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            wall_ip, per_ip = in_process(args.duration)
            summary, per_z, total = over_zenoh(args.duration, Path(tmp))
            rows.append((wall_ip, per_ip, summary, per_z, total))
    load_after = os.getloadavg()
    K = int(round(args.duration / 1e-3))
    print(f"# cosim throughput: paper scenario, {args.duration:g} s = {K} samples, lockstep, logging on")
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}, Python {platform.python_version()}")
    print(f"# load average (1, 5, 15 min) before {tuple(round(v, 2) for v in load_before)}, "
          f"after {tuple(round(v, 2) for v in load_after)}")
    print("# (the machine is shared with other jobs; medians of per-sample times are the robust numbers)")
    print()
    print("| run | in-process samples/s | in-process median/sample [us] | zenoh samples/s | zenoh median/sample [us] "
          "| zenoh p99/sample [us] | overhead median [us] | ratio (in-process/zenoh rate) | wall incl. start [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (wall_ip, per_ip, summary, per_z, total) in enumerate(rows):
        rate_ip = len(per_ip) / wall_ip
        med_ip, med_z = np.median(per_ip) * 1e6, np.median(per_z) * 1e6
        print(f"| {i} | {rate_ip:.0f} | {med_ip:.1f} | {summary['samples_per_s']:.0f} | {med_z:.1f} | "
              f"{np.percentile(per_z, 99) * 1e6:.1f} | {med_z - med_ip:.1f} | {rate_ip / summary['samples_per_s']:.2f} | "
              f"{total:.2f} |")
    print()
    best = max(r[2]["samples_per_s"] for r in rows)
    overhead = min(np.median(r[3]) * 1e6 - np.median(r[1]) * 1e6 for r in rows)
    print(f"targets: >= 3000 samples/s -> best {best:.0f} ({'met' if best >= 3000 else 'MISSED'}); "
          f"overhead <= 150 us median -> best {overhead:.1f} us ({'met' if overhead <= 150 else 'MISSED'})")


if __name__ == "__main__":
    main()
