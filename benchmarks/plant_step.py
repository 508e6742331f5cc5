"""Per-step cost of the plants: Python LV model vs the C LV FMU (FMI 2.0 CS/ME, FMI 3.0 CS).

One step = set inputs, advance dt = 1 ms under a zero-order hold, read the states. The last row
is the baseline of the Python plant's own call path: the same model and integrator, its
right-hand side called as ``F(t, x, u)`` with ``sum`` over a generator (the plant's path before
``plants.python_model.held_input_rhs``). Every case runs once per round, :data:`ROUNDS` rounds,
and the table takes each case's best round (the CPU alternates between two speeds).
Run: ``python benchmarks/plant_step.py`` (prints the table committed in plant_step.txt).
"""
from __future__ import annotations

import os
import platform
import tempfile
import time

import numpy as np

from cosim.bench.common import cpu_name
from plants.lotka_volterra import LotkaVolterra
from plants.python_model import PythonModelPlant
from plants.spec import PlantSpec, open_plant

STEPS, TS, ROUNDS = 20_000, 1e-3, 3
BASELINE = "python LV (dop853), F(t, x, u) as before"
CASES = {
    "python LV (dop853, rtol 1e-10)": {"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra"},
    "python LV (dopri5, rtol 1e-10)": {"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra",
                                       "method": "dopri5"},
    "C FMU FMI 2.0 CS": {"kind": "fmu", "path": "builtin:lotka_volterra"},
    "C FMU FMI 3.0 CS": {"kind": "fmu", "path": "builtin:lotka_volterra", "fmi_version": "3.0"},
    "C FMU FMI 2.0 ME (dop853 here)": {"kind": "fmu", "path": "builtin:lotka_volterra", "interface": "me"},
}


class GenericLV:
    """The LV model behind the ``F(t, x, u)`` interface, as the plant called control-affine models before."""

    state_names, input_names = LotkaVolterra.state_names, LotkaVolterra.input_names

    def __init__(self) -> None:
        self._lv = LotkaVolterra()

    def rhs(self, t: float, x: np.ndarray, u: np.ndarray) -> list[float]:
        xl, ul = x.tolist(), u.tolist()
        fx, gx = self._lv.f(xl), self._lv.g(xl)
        return [fi + sum(gij * uj for gij, uj in zip(gi, ul)) for fi, gi in zip(fx, gx)]


def measure(spec: dict | None) -> np.ndarray:
    """Wall time of each of STEPS steps [s], shape (STEPS,), of the plant ``spec`` (None: the baseline)."""
    t = np.arange(STEPS) * TS
    u = np.column_stack([0.05 * np.sin(2 * np.pi * t / 5.0), -0.03 * np.cos(2 * np.pi * t / 3.0)])
    times = np.empty(STEPS)
    baseline = spec is None
    with (PythonModelPlant(GenericLV(), rtol=1e-10, atol=1e-10) if baseline else open_plant(PlantSpec(**spec))) as plant:
        plant.reset(np.array([2.0, 1.5]))
        for k in range(STEPS):
            start = time.perf_counter()
            plant.step(u[k], TS)
            times[k] = time.perf_counter() - start
    return times


def main() -> None:
    os.environ.setdefault("COSIM_CACHE_DIR", tempfile.mkdtemp(prefix="cosim-bench-"))
    cases = {**CASES, BASELINE: None}
    load_before = os.getloadavg()
    rows: dict[str, np.ndarray] = {}
    for _ in range(ROUNDS):
        for name, spec in cases.items():
            times = measure(spec)
            if name not in rows or np.median(times) < np.median(rows[name]):
                rows[name] = times
    load_after = os.getloadavg()
    base = np.median(rows[next(iter(CASES))])
    print(f"plant step, dt = 1 ms, {STEPS} steps, best of {ROUNDS} alternated rounds, {cpu_name()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"load average (1 min) before {load_before[0]:.2f}, after {load_after[0]:.2f}")
    print(f"{'plant':40s} {'median us':>10s} {'p99 us':>9s} {'vs python dop853':>17s}")
    for name, times in rows.items():
        median = np.median(times)
        print(f"{name:40s} {median * 1e6:10.1f} {np.percentile(times, 99) * 1e6:9.1f} {base / median:16.2f}x")


if __name__ == "__main__":
    main()
