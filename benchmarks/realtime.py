"""Real time at Ts = 1 ms: deadline misses and solve times of `cosim run --mode realtime`.

The default scenario (``paper_keepout``, the paper's Ts = 1 ms) run as ``cosim run`` runs it,
in real-time mode: the plant keeps the wall-clock pace and holds the last control when the
controller's answer is late (a deadline miss; a control that comes late is applied at the
next tick, and the controller solves the newest state it has, skipping the ones that waited).
Reported per run: misses in all and after the first 0.1 s, states skipped, the tracking error (the issue's target: 0 after 0.1 s in 20 s at load <= 1), the solve time's median,
p99 and maximum inside the run, against the same scenario's solve times in process (the
baseline, measured in the same run), and the machine's header (load average at the start, the end and the highest).

    python benchmarks/realtime.py [--duration 20] [--repeat 3]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import cosim
from cosim.bench.common import LoadWatch
from cosim.log.reader import read_log
from cosim.service.launch import run

#: The issue's target: no miss after this much simulated time [s].
SETTLE_S = 0.1


def in_process(duration: float) -> tuple[np.ndarray, float]:
    """Solve times [s] and tracking error of the closed loop in process (no messages, no deadline)."""
    result = cosim.simulate(cosim.load_scenario(None, {"run.duration": duration}))
    return np.asarray(result.solve_time, dtype=float), result.metrics.tracking_error


def realtime(duration: float, folder: Path) -> tuple[np.ndarray, np.ndarray, float, str, int, float]:
    """(deadline-miss flag per sample, solve time per sample [s], controlled samples/s, how the run
    ended, states the controller skipped, tracking error) of one run; a run that failed (the plant
    diverging on held controls) counts up to there."""
    log = folder / "realtime.mcap"
    summary = run(cosim.load_scenario(None, {"run.duration": duration, "run.mode": "realtime"}), log=log,
                  progress=False)
    recorded = read_log(log, salvage=True)
    log.unlink()
    skipped = int((~recorded.controlled[:-1]).sum())  # the final row carries no control by design
    return (recorded.deadline_miss, recorded.solve_time, summary.samples_per_s, summary.reason, skipped,
            recorded.metrics.tracking_error)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    watch = LoadWatch()
    baseline, tracking = in_process(args.duration)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            watch.sample()
            runs.append(realtime(args.duration, Path(tmp)))
    machine = watch.machine()
    Ts = 1e-3
    settle = int(round(SETTLE_S / Ts))
    us = lambda a: f"{np.nanmedian(a) * 1e6:.1f} | {np.nanpercentile(a, 99) * 1e6:.1f} | {np.nanmax(a) * 1e6:.1f}"  # noqa: E731
    print(f"# real time: default scenario (paper_keepout), Ts = 1 ms, {args.duration:g} s per run, cosim run --mode realtime")
    print("\n".join(f"# {line}" for line in machine.header()))
    print()
    print("| run | samples/s | deadline misses | misses after 0.1 s | states skipped | tracking error "
          "| solve median [us] | solve p99 [us] | solve max [us] | ended |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print(f"| in process (baseline) | - | - | - | - | {tracking:.4g} | {us(baseline)} | - |")
    for i, (miss, solve, rate, ended, skipped, error) in enumerate(runs):
        print(f"| {i} | {rate:.0f} | {int(miss.sum())} of {miss.size} | {int(miss[settle:].sum())} | {skipped} "
              f"| {error:.4g} | {us(solve)} | {ended[:120]} |")
    print()
    late = [int(miss[settle:].sum()) for miss, *_ in runs]
    worst = max(float(np.nanmax(solve)) for _, solve, *_ in runs)
    print(f"targets: 0 misses after {SETTLE_S:g} s -> {late} ({'met' if max(late) == 0 else 'MISSED'}, at load "
          f"{machine.load_start:.1f}-{machine.load_max:.1f}; the target is stated for load <= 1); solve max < 1 ms inside the "
          f"run -> {worst * 1e3:.2f} ms ({'met' if worst < 1e-3 else 'MISSED'}; in process {np.nanmax(baseline) * 1e3:.2f} ms)")


if __name__ == "__main__":
    main()
