"""Soak: a long lockstep run of three node processes; memory and per-sample time must stay flat.

Runs the stabilisation scenario (Python Lotka-Volterra plant, compiled PMP controller,
Ts = 10 ms, N = 20) for ``--samples`` samples in lockstep with logging on (the recorder
writes the MCAP file into a temporary folder, removed afterwards unless ``--keep``).
While it runs, the RSS of each node is read from ``/proc/<pid>/status`` every second and
the recorder's progress lines give (wall time, samples logged). Printed: RSS of each node
at the start (first sample) and at the end (last reading before the end of run), and the
per-sample wall time over the first and the last 10 % of the run, with their ratio.

Not part of the test suite. Usage::

    python benchmarks/soak.py                 # 10^6 samples (about 10 min on 2 cores)
    python benchmarks/soak.py --samples 200000
"""
from __future__ import annotations

import argparse
import math
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from cosim.bench.common import cpu_name
from cosim.scenario import load_scenario, write_resolved
from cosim.commands.record import PROGRESS_PREFIX
from cosim.service.launch import node_commands
from cosim.service.nodes.common import RESULT_PREFIX
from cosim.service.transport import free_port
from quiet import wait_quiet

#: How long after the run the load is read again [s]: the 1-minute average of the run's own
#: nodes decays by exp(-SETTLE_S / 60), so what remains above that is the rest of the machine's.
SETTLE_S = 120.0

NODES = ("plant", "controller", "recorder")


def rss_mib(pid: int) -> float:
    """Resident set size of process ``pid`` [MiB] (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def soak(samples: int, keep: Path | None) -> str:
    """Run the soak and return the report as text."""
    scenario = load_scenario("stabilisation")
    duration = samples * scenario.Ts
    ports: dict[str, int] = {}
    while len(set(ports.values())) < 3:
        ports = {node: free_port() for node in NODES}
    run_id = "soak" + os.urandom(3).hex()
    folder = keep or Path(tempfile.mkdtemp(prefix="cosim-soak-"))
    log = folder / f"{run_id}.mcap"
    resolved = write_resolved(load_scenario("stabilisation", {"run.duration": duration}), folder / f"{run_id}.json")
    commands = node_commands(resolved, run_id, log, ports)
    wait_quiet()  # the run starts on a quiet machine; the load at its end is its own three nodes'
    load_start = os.getloadavg()
    started = time.monotonic()
    procs = {n: subprocess.Popen(c, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True) for n, c in commands.items()}
    progress: list[tuple[float, int]] = []
    results: dict[str, dict] = {}

    def read(node: str) -> None:
        for line in procs[node].stdout:
            if line.startswith(PROGRESS_PREFIX):
                progress.append((time.monotonic(), int(json.loads(line[len(PROGRESS_PREFIX):])["k"])))
            elif line.startswith(RESULT_PREFIX):
                results[node] = json.loads(line[len(RESULT_PREFIX):])

    threads = [threading.Thread(target=read, args=(n,), daemon=True) for n in NODES]
    for thread in threads:
        thread.start()
    rss: list[tuple[int, dict[str, float]]] = []  # (k at reading, MiB per node)
    while any(p.poll() is None for p in procs.values()):
        k = progress[-1][1] if progress else -1
        if k > 0:
            reading = {n: rss_mib(p.pid) for n, p in procs.items()}
            if all(reading.values()):
                rss.append((k, reading))
        time.sleep(1.0)
    for thread in threads:
        thread.join(5.0)
    total = time.monotonic() - started
    log_bytes = log.stat().st_size if log.exists() else 0
    resolved.unlink()
    if keep is None:
        log.unlink(missing_ok=True)
        folder.rmdir()
    load_end = os.getloadavg()
    time.sleep(SETTLE_S)
    return _report(samples, scenario.Ts, progress, rss, results, total, log_bytes, load_start, load_end, os.getloadavg())


def _per_sample_us(progress: list[tuple[float, int]], lo: float, hi: float) -> float:
    """Mean wall time per sample [us] between the progress readings at fractions lo and hi of the run."""
    t = np.array([p[0] for p in progress])
    k = np.array([p[1] for p in progress], dtype=float)
    K = k[-1]
    i, j = int(np.searchsorted(k, lo * K)), int(np.searchsorted(k, hi * K))
    j = min(j, len(k) - 1)
    return float((t[j] - t[i]) / max(k[j] - k[i], 1.0) * 1e6)


def _report(samples, Ts, progress, rss, results, total, log_bytes, load_start, load_end, load_settled) -> str:
    own = load_end[0] * math.exp(-SETTLE_S / 60.0)  # what the run's own nodes leave in the 1-min average
    lines = [
        f"# benchmarks/soak.py --samples {samples}",
        f"machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"load average at start {load_start[0]:.2f}, at end {load_end[0]:.2f} (the run's own three nodes), "
        f"{SETTLE_S:g} s after the end {load_settled[0]:.2f} (of which the run's own, decayed: {own:.2f}; "
        f"so the rest of the machine: {max(0.0, load_settled[0] - own):.2f})",
        f"scenario: stabilisation (Python LV plant, compiled PMP, Ts = {Ts:g} s, N = 20), lockstep, logging ON",
        f"simulated {samples * Ts:g} s; wall {total:.1f} s with process start; MCAP {log_bytes / 2**20:.1f} MiB",
        "",
    ]
    for node in NODES:
        r = results.get(node)
        lines.append(
            f"{node:<10} ok={r['ok'] if r else None} samples={r['samples'] if r else '-'} "
            f"rejected={r['rejected'] if r else '-'} reason: {r['message'] if r else 'no result'}"
        )
    lines.append("")
    if rss:
        (k0, first), (k1, last) = rss[0], rss[-1]
        lines.append(f"RSS [MiB]   at k={k0:<8} at k={k1:<8} change")
        for node in NODES:
            lines.append(f"{node:<10} {first[node]:>12.1f} {last[node]:>12.1f} {last[node] - first[node]:>+8.1f}")
        lines.append("")
    if len(progress) > 10:
        first_us = _per_sample_us(progress, 0.0, 0.1)
        last_us = _per_sample_us(progress, 0.9, 1.0)
        lines += [
            "per-sample wall time [us]  first 10 %   last 10 %   last/first",
            f"{'':<26} {first_us:>9.1f} {last_us:>11.1f} {last_us / first_us:>12.3f}",
        ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--keep", type=Path, default=None, metavar="DIR", help="write the log here and keep it")
    args = parser.parse_args()
    print(soak(args.samples, args.keep), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
