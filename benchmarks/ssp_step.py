"""Step cost of a system of FMUs: our master vs OSP libcosim (libcosimpy), same FMUs, same run.

For each shipped system, a 1 ms Jacobi step, STEPS steps, in this one process:
- held: inputs held, all steps in one call (``Execution.simulate_until`` vs libcosim's
  ``simulate_until``, nothing in Python between libcosim's steps);
- prescribed: a new input every step, outputs read every step (our loop vs libcosim's
  override manipulator and last-value observer called from Python);
- FMU calls alone: each FMU's set inputs, ``fmi2DoStep``, get outputs, no master (the floor).
Each cost is per component per step [us], the median of REPEATS runs, ours and libcosim's
taken in turns; the ratio is the median of ours over libcosim's, run by run; then the fastest
run of each. libcosim steps its FMUs on a pool of worker threads, and on this 2-core VM a run
of it is either fast or about four times slower, the same run in the same process (measured
0.20 s and 0.82 s for lv_split held): the fastest runs compare the two at libcosim's best. Run: ``python benchmarks/ssp_step.py`` (the table in ssp_step.txt); it
refuses to measure when the 1-minute load is 1 or more ("loaded: rerun").
"""
from __future__ import annotations

import os
import platform
import tempfile
import time

import numpy as np

from cosim.system import build_system
from cosim.system.reference import run_libcosim, run_master
from cosim.system.ssp import read_system, unpack
from plants.fmu.slave import open_slave

STEP_NS, STEPS, REPEATS = 1_000_000, 20_000, 7
T = np.arange(STEPS) * STEP_NS / 1e9
SYSTEMS = {
    "lv_split": ({("prey", "u1"): 0.05 * np.sin(2 * np.pi * T / 5.0), ("predator", "u2"): -0.03 * np.cos(2 * np.pi * T / 3.0)},
                 [("prey", "x1"), ("predator", "x2")]),
    "motor_load_sensor": ({("motor", "V"): 6.0 + 2.0 * np.sin(2 * np.pi * T)}, [("load", "omega"), ("sensor", "y")]),
}


def cpu_model() -> str:
    """The CPU's model name (Linux), else what platform says."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            return next(line.split(":", 1)[1].strip() for line in info if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def fmu_calls_alone(ssp, tmp: str) -> float:
    """Wall time of STEPS steps of every FMU of ``ssp`` (unpacked into ``tmp``) called directly, no master [s]."""
    d = read_system(unpack(ssp, tmp), ssp)
    slaves = [open_slave(c.fmu) for c in d.components.values()]
    try:
        for slave, c in zip(slaves, d.components.values()):
            slave.initialize(0.0, c.parameters)
        start = time.perf_counter()
        for k in range(STEPS):
            for slave in slaves:
                slave.do_step(k * 1e-3, 1e-3)
        return time.perf_counter() - start
    finally:
        for slave in slaves:
            slave.close()


def main() -> None:
    load = os.getloadavg()
    print(f"ssp step, Jacobi, step 1 ms, {STEPS} steps, median of {REPEATS}; {cpu_model()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}; load at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if load[0] >= 1.0:
        print("loaded: rerun")
        return
    print("per component per step [us]; median of the runs, then the fastest run of each")
    print(f"{'system':18s} {'run':11s} {'ours':>8s} {'libcosim':>12s} {'ratio':>6s} {'ours min':>9s} {'lc min':>9s} {'ratio':>6s}")
    for name, (inputs, outputs) in SYSTEMS.items():
        ssp = build_system(name)
        with tempfile.TemporaryDirectory() as tmp:
            n = len(read_system(unpack(ssp, tmp), ssp).components)
        per = 1e6 / (STEPS * n)
        for held in (True, False):
            pairs = []
            for k in range(REPEATS):  # ours and libcosim's in turns, first one then the other, so a burst of load hits both
                runs = (lambda: run_master(ssp, STEP_NS, inputs, outputs, held=held).seconds,
                        lambda: run_libcosim(ssp, STEP_NS, inputs, outputs, held=held).seconds)
                pair = [run() for run in (runs if k % 2 == 0 else runs[::-1])]
                pairs.append(pair if k % 2 == 0 else pair[::-1])
            (ours, theirs), (ours_min, theirs_min) = np.median(pairs, axis=0), np.min(pairs, axis=0)
            ratio = np.median([a / b for a, b in pairs])
            label = "held" if held else "prescribed"
            print(f"{name:18s} {label:11s} {ours * per:8.2f} {theirs * per:12.2f} {ratio:6.2f} {ours_min * per:9.2f} "
                  f"{theirs_min * per:9.2f} {ours_min / theirs_min:6.2f}")
        with tempfile.TemporaryDirectory() as tmp:
            alone = np.median([fmu_calls_alone(ssp, f"{tmp}/{k}") for k in range(REPEATS)])
        print(f"{name:18s} {'FMU alone':11s} {alone * per:8.2f}")
    load = os.getloadavg()
    print(f"load at end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}{'  (rose during the run: rerun)' if load[0] >= 1.0 else ''}")


if __name__ == "__main__":
    main()
