"""How ``cosim sweep`` scales on this machine, and what Ray costs per run.

1. A sweep of ``--runs`` (96) closed loops of ``--duration`` (0.3 s) of the paper's scenario,
   x0 on a grid, on a local Ray of 1 and of 2 workers: wall time from the first task to the
   last row (Ray's start reported apart), speed-up (target >= 1.8x on 2 cores).
2. The per-run overhead: the 1-worker sweep against a plain in-process loop making the same
   runs with the same reuse of the solver (``cosim.sweep.worker.make_run``, no Ray), per run
   (target <= 50 ms); and Ray's bare per-task cost (a task that does nothing).
3. The driver's memory over ``--memory-runs`` (1,000) short runs whose logs all come back:
   resident set size sampled while the sweep runs (target: flat).

Usage: ``python benchmarks/sweep_scaling.py [--runs 96] [--duration 0.3] [--memory-runs 1000]
[--save benchmarks/sweep_scaling.txt]``. Each sweep gets a fresh local Ray (loopback only).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on 127.0.0.1 only; read when Ray is imported
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import ray  # noqa: E402

from cosim.bench.common import LoadWatch  # noqa: E402
from cosim.sweep import open_sweep, sweep_spec  # noqa: E402
from cosim.sweep.engine import Engine  # noqa: E402
from cosim.sweep.worker import make_run  # noqa: E402


def grid_x0(runs: int) -> list[list[float]]:
    """``runs`` initial states on a grid around the paper's (40, 40), away from the disk."""
    side = int(np.ceil(np.sqrt(runs)))
    points = [[20.0 + 50.0 * i / max(side - 1, 1), 25.0 + 40.0 * j / max(side - 1, 1)]
              for i in range(side) for j in range(side)]
    return [[round(a, 3), round(b, 3)] for a, b in points[:runs]]


def rss_mib() -> float:
    """This process's resident set size [MiB]."""
    with open("/proc/self/status", encoding="utf-8") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def timed_sweep(spec, workers: int, root: Path) -> tuple[float, float, float, list[dict]]:
    """Ray's start [s]; the sweep's wall time on fresh workers and again on the same, warm
    workers (package imported, solver built) [s]; the rows of the first."""
    start = time.perf_counter()
    ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
    started = time.perf_counter()
    try:
        rows = open_sweep(spec, root=root).run().rows
        cold = time.perf_counter()
        open_sweep(spec, root=root).run()
        warm = time.perf_counter()
    finally:
        ray.shutdown()
    return started - start, cold - started, warm - cold, rows


def noop(item: int) -> int:
    """A task that does nothing: Ray's own cost per task."""
    return item


def task_overhead(tasks: int) -> float:
    """Mean wall time per trivial task once the workers are warm [s] (1 worker, tasks in sequence)."""
    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        with Engine() as engine:
            list(engine.map_unordered(noop, [[0]] * 20))  # warm the worker
            start = time.perf_counter()
            list(engine.map_unordered(noop, [[i] for i in range(tasks)]))
            return (time.perf_counter() - start) / tasks
    finally:
        ray.shutdown()


def memory_sweep(runs: int, duration: float, root: Path) -> tuple[list[tuple[float, float]], float]:
    """RSS samples ``(s since start, MiB)`` of the driver over a sweep of ``runs`` runs, logs kept."""
    side = int(np.ceil(np.sqrt(runs)))
    spec = sweep_spec("paper", {"run.x0": grid_x0(side * side)[:runs]}, duration=duration, logs="all")
    samples: list[tuple[float, float]] = []
    stop = threading.Event()
    start = 0.0

    def sample() -> None:
        while not stop.is_set():
            samples.append((time.perf_counter() - start, rss_mib()))
            stop.wait(0.5)

    sampler = threading.Thread(target=sample, daemon=True)
    ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
    try:
        start = time.perf_counter()
        sweep = open_sweep(spec, root=root)
        planned = time.perf_counter() - start
        sampler.start()
        sweep.run()
    finally:
        stop.set()
        ray.shutdown()
    return samples, planned


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=96)
    parser.add_argument("--duration", type=float, default=0.3)
    parser.add_argument("--memory-runs", type=int, default=1000)
    parser.add_argument("--memory-duration", type=float, default=0.01)
    parser.add_argument("--tasks", type=int, default=200, help="trivial tasks for Ray's per-task cost")
    parser.add_argument("--save", metavar="FILE", help="also write the report to FILE")
    args = parser.parse_args(argv)
    watch = LoadWatch()
    root = Path(tempfile.mkdtemp(prefix="cosim-sweep-bench-"))
    lines = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    try:
        spec = sweep_spec("paper", {"run.x0": grid_x0(args.runs)}, duration=args.duration, logs="none")
        sweep = open_sweep(spec, root=root / "plain")
        tasks = [sweep.task(run) for run in sweep.plan.runs]  # the tasks the sweep sends its workers
        [make_run(task) for task in tasks]  # warm, as the warm workers are: package imported, solver built
        start = time.perf_counter()
        plain = [make_run(task) for task in tasks]
        plain_s = time.perf_counter() - start
        watch.sample()
        init1, wall1, warm1, rows1 = timed_sweep(spec, 1, root / "one")
        watch.sample()
        init2, wall2, warm2, rows2 = timed_sweep(spec, 2, root / "two")
        watch.sample()
        per_task = task_overhead(args.tasks)
        watch.sample()
        samples, planned = memory_sweep(args.memory_runs, args.memory_duration, root / "memory")
        watch.sample()
        machine = watch.machine()
        say("benchmarks/sweep_scaling.py: cosim sweep on a local Ray (loopback only)")
        say(machine.header()[0])
        say(machine.header()[1])
        say(f"ray {ray.__version__}; {args.runs} runs of the paper scenario, {args.duration:g} s closed loop each "
            f"({round(args.duration / 0.001)} samples), x0 on a grid, logs none, batch 1")
        say()
        ok = all(r["status"] == "ok" for r in rows1 + rows2) and all(o.status == "ok" for o in plain)
        say(f"plain in-process loop (make_run, warm, solver reused): {plain_s:8.2f} s  "
            f"({plain_s / args.runs * 1e3:.1f} ms/run)")
        for n, init, wall, warm in ((1, init1, wall1, warm1), (2, init2, wall2, warm2)):
            say(f"sweep, {n} worker(s): Ray start {init:5.1f} s; sweep on fresh workers {wall:8.2f} s "
                f"({wall / args.runs * 1e3:.1f} ms/run), again on warm workers {warm:8.2f} s "
                f"({warm / args.runs * 1e3:.1f} ms/run)")
        speedup = wall1 / wall2
        say(f"speed-up 2 vs 1 workers, fresh workers: {speedup:.2f}x, warm: {warm1 / warm2:.2f}x "
            f"(target >= 1.8x: {'met' if speedup >= 1.8 else 'MISSED'})")
        overhead, steady = (wall1 - plain_s) / args.runs, (warm1 - plain_s) / args.runs
        say(f"per-run overhead of the 1-worker sweep over the plain loop: {overhead * 1e3:.1f} ms on fresh workers "
            f"(target <= 50 ms: {'met' if overhead <= 0.05 else 'MISSED'}; a fresh worker imports the package and "
            f"builds the solver in its first run), {steady * 1e3:.1f} ms on warm ones")
        say(f"Ray's bare cost per task (warm worker, {args.tasks} trivial tasks): {per_task * 1e3:.2f} ms")
        same = [r["tracking_error"] for r in rows1] == [r["tracking_error"] for r in rows2] == [
            o.metrics.tracking_error for o in plain]
        say(f"every run ok: {ok}; tracking errors identical in all three: {same}")
        say()
        rss = np.array([m for _, m in samples])
        if rss.size:
            tenth = max(1, rss.size // 10)
            say(f"driver memory over {args.memory_runs} runs of {args.memory_duration:g} s with logs (plan "
                f"and validation {planned:.1f} s, then {samples[-1][0] - planned:.1f} s of sweep): RSS "
                f"{rss[:tenth].mean():.1f} MiB in the first 10 %, {rss[-tenth:].mean():.1f} MiB in the last 10 %, "
                f"max {rss.max():.1f} MiB ({len(rss)} samples)")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if args.save:
        Path(args.save).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
