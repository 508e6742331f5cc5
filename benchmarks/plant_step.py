"""Per-step cost of the plants: Python LV model vs the C LV FMU (FMI 2.0 CS/ME, FMI 3.0 CS).

One step = set inputs, advance dt = 1 ms under a zero-order hold, read the states.
Run: ``python benchmarks/plant_step.py`` (prints the table committed in plant_step.txt).
"""
from __future__ import annotations

import os
import platform
import tempfile
import time

import numpy as np

from plants.spec import PlantSpec, open_plant

STEPS, TS = 20_000, 1e-3
CASES = {
    "python LV (dop853, rtol 1e-10)": {"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra"},
    "python LV (dopri5, rtol 1e-10)": {"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra",
                                       "method": "dopri5"},
    "C FMU FMI 2.0 CS": {"kind": "fmu", "path": "builtin:lotka_volterra"},
    "C FMU FMI 3.0 CS": {"kind": "fmu", "path": "builtin:lotka_volterra", "fmi_version": "3.0"},
    "C FMU FMI 2.0 ME (dop853 here)": {"kind": "fmu", "path": "builtin:lotka_volterra", "interface": "me"},
}


def measure(spec: dict) -> np.ndarray:
    """Wall time of each of STEPS steps [s], shape (STEPS,)."""
    t = np.arange(STEPS) * TS
    u = np.column_stack([0.05 * np.sin(2 * np.pi * t / 5.0), -0.03 * np.cos(2 * np.pi * t / 3.0)])
    times = np.empty(STEPS)
    with open_plant(PlantSpec(**spec)) as plant:
        plant.reset(np.array([2.0, 1.5]))
        for k in range(STEPS):
            start = time.perf_counter()
            plant.step(u[k], TS)
            times[k] = time.perf_counter() - start
    return times


def main() -> None:
    os.environ.setdefault("COSIM_CACHE_DIR", tempfile.mkdtemp(prefix="cosim-bench-"))
    rows = {name: measure(spec) for name, spec in CASES.items()}
    base = np.median(rows[next(iter(CASES))])
    print(f"plant step, dt = 1 ms, {STEPS} steps, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"{'plant':34s} {'median us':>10s} {'p99 us':>9s} {'vs python dop853':>17s}")
    for name, times in rows.items():
        median = np.median(times)
        print(f"{name:34s} {median * 1e6:10.1f} {np.percentile(times, 99) * 1e6:9.1f} {base / median:16.1f}x")


if __name__ == "__main__":
    main()
