"""Real time at Ts = 1 ms: deadline misses of `cosim run --mode realtime`, their causes and the machine's own stalls.

The default scenario (``paper_keepout``, the paper's Ts = 1 ms) run as ``cosim run`` runs it,
in real-time mode: the plant keeps the wall-clock pace and holds the last control when the
controller's answer is late (a deadline miss; a control that comes late is applied at the
next tick, and the controller solves the newest state it has, skipping the ones that waited).

Per run, from its log: misses in all and after the first 0.1 s (the issue's target: 0 after
0.1 s in 20 s at load < 1), states skipped, the tracking error, the controller node's logged
time (state taken off the wire to command ready: decoding, estimator, solve) and the plant's
lateness (each state's publication against its tick; the clock starts at control 0), and
the cause of each miss after 0.1 s:

- ``skipped``: no control for the sample: the controller was behind and solved a newer state;
- ``plant late``: the state went out more than Ts/4 after its tick;
- ``controller slow``: the node took more than Ts/2 from the state to the command;
- ``wire / wake-up``: neither: the time went between the nodes (zenoh, the waits' wake-ups).

Before the runs, the machine's own stalls: a thread at real-time priority that sleeps 20 us
at a time, alone on each CPU for 5 s (root only); a gap over 1 ms there is time the machine
(other processes' interrupts, the hypervisor) took from any real-time thread, ours included.
During each run the same probe runs on each CPU below the nodes' priority (``stalled``: misses
after 0.1 s within 2 ms of a probe gap over 1 ms on some CPU: the CPU was taken from the probe,
by the machine or, for at most a few hundred us a sample, by the nodes themselves).

    python benchmarks/realtime.py [--duration 20] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import cosim
from cosim.bench.common import LoadWatch
from cosim.log.reader import iter_decoded, read_log
from cosim.service.cpus import HELPER_PRIORITY, REALTIME_PRIORITY
from cosim.service.launch import run

#: The issue's target: no miss after this much simulated time [s].
SETTLE_S = 0.1
TS_NS = 1_000_000
CAUSES = ("skipped", "plant late", "controller slow", "wire / wake-up")


def in_process(duration: float) -> tuple[np.ndarray, float]:
    """Solve times [s] and tracking error of the closed loop in process (no messages, no deadline)."""
    result = cosim.simulate(cosim.load_scenario(None, {"run.duration": duration}))
    return np.asarray(result.solve_time, dtype=float), result.metrics.tracking_error


def machine_stalls(seconds: float = 5.0) -> dict[int, tuple[int, float]]:
    """Per CPU: (gaps over 1 ms, longest gap [us]) of a SCHED_FIFO thread sleeping 20 us at a
    time; empty where real-time scheduling is not allowed."""
    stalls = {}
    affinity = os.sched_getaffinity(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
    except (OSError, AttributeError):
        return stalls
    try:
        for cpu in sorted(affinity):
            os.sched_setaffinity(0, {cpu})
            gaps, t = [], time.perf_counter_ns()
            end = t + int(seconds * 1e9)
            while t < end:
                time.sleep(20e-6)
                now = time.perf_counter_ns()
                gaps.append(now - t)
                t = now
            g = np.asarray(gaps)
            stalls[cpu] = (int((g > 1_000_000).sum()), float(g.max()) * 1e-3)
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, affinity)
    return stalls


#: The probe of :func:`machine_stalls` as a process of its own, below the nodes' priority:
#: argv = cpu, seconds, output .npy of its gaps over 1 ms as (start, end) wall times [ns].
PROBE = """
import os, sys, time, numpy as np
cpu, seconds, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(%d))
gaps, t = [], time.time_ns()
end = t + int(seconds * 1e9)
while t < end:
    time.sleep(20e-6)
    now = time.time_ns()
    if now - t > 1_000_000:
        gaps.append((t, now))
    t = now
np.save(out, np.array(gaps, dtype=np.int64).reshape(-1, 2))
""" % HELPER_PRIORITY


def realtime(duration: float, folder: Path, probe: bool) -> dict:
    """One real-time run: its summary and, from its log, the numbers of the table (``probe``:
    with the stall probe on each CPU during the run)."""
    log = folder / "realtime.mcap"
    probes = [subprocess.Popen([sys.executable, "-c", PROBE, str(cpu), str(duration + 8.0), str(folder / f"gaps{cpu}.npy")])
              for cpu in sorted(os.sched_getaffinity(0))] if probe else []
    summary = run(cosim.load_scenario(None, {"run.duration": duration, "run.mode": "realtime"}), log=log,
                  progress=False)
    for process in probes:
        process.wait()
    gaps = np.concatenate([np.load(folder / f"gaps{cpu}.npy") for cpu in sorted(os.sched_getaffinity(0))]) \
        if probe else np.empty((0, 2), dtype=np.int64)
    recorded = read_log(log, salvage=True)
    states, controls = {}, {}
    for schema, _, _, decoded in iter_decoded(log, salvage=True):
        if schema is not None and schema.name == "cosim.PlantState":
            states[decoded.k] = (decoded.wall_time_ns, decoded.deadline_miss)
        elif schema is not None and schema.name == "cosim.Control":
            controls[decoded.k] = (decoded.wall_time_ns, decoded.solve_time_ns)
    log.unlink()
    K = max(states)
    wall = np.array([states[k][0] for k in range(K + 1)], dtype=np.int64)
    miss = np.array([states[k][1] for k in range(K + 1)], dtype=bool)
    ks = np.arange(1, K + 1)
    origin = np.min(wall[1:] - ks * TS_NS)  # the clock starts at control 0: states 1.. are on its ticks
    late = np.r_[0, wall[1:] - origin - ks * TS_NS]
    settle = int(round(SETTLE_S * 1e9 / TS_NS))
    causes = dict.fromkeys(CAUSES, 0)
    stalled = 0
    for k in np.flatnonzero(miss[settle:]) + settle - 1:  # state k+1 flags control k late
        t0, t1 = origin + k * TS_NS, origin + (k + 1) * TS_NS  # the sample's interval of wall time
        stalled += bool(np.any((gaps[:, 0] < t1 + 2_000_000) & (gaps[:, 1] > t0 - 2_000_000)))
        if k not in controls:
            causes["skipped"] += 1
        elif late[k] > TS_NS // 4:
            causes["plant late"] += 1
        elif controls[k][1] > TS_NS // 2:
            causes["controller slow"] += 1
        else:
            causes["wire / wake-up"] += 1
    node = np.array([c[1] for c in controls.values()], dtype=float) * 1e-3
    return {
        "rate": summary.samples_per_s, "ended": summary.reason, "miss": miss, "settle": settle,
        "skipped": int((~recorded.controlled[:-1]).sum()),  # the final row carries no control by design
        "tracking": recorded.metrics.tracking_error, "node_us": node, "late_us": late[1:] * 1e-3, "causes": causes,
        "stalled": stalled if probe else None,
    }


def _quantiles(values: np.ndarray) -> str:
    return f"{np.nanmedian(values):.1f} / {np.nanpercentile(values, 99):.1f} / {np.nanmax(values):.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    watch = LoadWatch()
    stalls = machine_stalls()  # empty: real-time scheduling is not allowed here
    baseline, tracking = in_process(args.duration)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            watch.sample()
            runs.append(realtime(args.duration, Path(tmp), probe=bool(stalls)))
    machine = watch.machine()
    print(f"# real time: default scenario (paper_keepout), Ts = 1 ms, {args.duration:g} s per run, cosim run --mode realtime")
    print("\n".join(f"# {line}" for line in machine.header()))
    if stalls:
        print("# the machine's own stalls before the runs (a real-time thread sleeping 20 us, 5 s per CPU): "
              + "; ".join(f"CPU {cpu}: {n} gaps > 1 ms, longest {longest:.0f} us" for cpu, (n, longest) in stalls.items()))
    print()
    print("| run | samples/s | deadline misses | misses after 0.1 s | " + " | ".join(CAUSES) + " | stalled | states skipped "
          "| tracking error | node time median / p99 / max [us] | plant lateness median / p99 / max [us] | ended |")
    print("|---" * (10 + len(CAUSES)) + "|")
    print(f"| in process (baseline) | - | - | - | {' | '.join('-' for _ in CAUSES)} | - | - | {tracking:.4g} "
          f"| solve {_quantiles(baseline * 1e6)} | - | - |")
    for i, r in enumerate(runs):
        miss = r["miss"]
        print(f"| {i} | {r['rate']:.0f} | {int(miss.sum())} of {miss.size} | {int(miss[r['settle']:].sum())} | "
              + " | ".join(str(r["causes"][c]) for c in CAUSES)
              + f" | {'-' if r['stalled'] is None else r['stalled']} | {r['skipped']} | {r['tracking']:.4g} | {_quantiles(r['node_us'])} | {_quantiles(r['late_us'])} "
              f"| {r['ended'][:120]} |")
    print()
    late = [int(r["miss"][r["settle"]:].sum()) for r in runs]
    print(f"target: 0 misses after {SETTLE_S:g} s -> {late} ({'met' if max(late) == 0 else 'MISSED'}, at load "
          f"{machine.load_start:.1f}-{machine.load_max:.1f}; the target is stated for load < 1)")


if __name__ == "__main__":
    main()
