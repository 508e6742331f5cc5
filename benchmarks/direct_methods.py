"""Per-sample solve time of the direct NMPC baselines on the paper's scenario, closed loop.

Every method runs the same closed loop (the shipped ``paper`` scenario: feed-forward u_ref,
Gaussian disk penalty, plant integrated by its error-controlled solver) from x0 = (40, 40)
for the first SAMPLES samples: the fast transient, the pass by the disk and the start of
the tracking. NM-10 is slow and runs fewer samples (the table says how many). The PMP
controller runs the same loop as the reference row. Solve time is the optimiser call
alone (perf_counter_ns around it); the tracking error and constraint margin cover the
samples run, so they are not Table 3's one-period values.

Run: ``python benchmarks/direct_methods.py [--samples 300] [--slow-samples 100]``
(prints the table committed in direct_methods.txt).
"""
from __future__ import annotations

import os

# One BLAS thread: OpenBLAS threads on these tiny (20 x 20) problems made SLSQP 7x slower on
# a busy 2-core machine (spinning workers); set before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
from importlib.metadata import version  # noqa: E402

import numpy as np  # noqa: E402

from controller.closed_loop import ClosedLoopResult, simulate  # noqa: E402
from controller.direct import DIRECT_METHODS, make_direct_controller  # noqa: E402
from controller.pmp import PMPController  # noqa: E402
from cosim.scenario import load_scenario  # noqa: E402
from plants.spec import open_plant  # noqa: E402

SLOW = ("NM-10",)
BASELINE = "casadi-sqp-ms10"


def run(name: str, samples: int, scenario) -> ClosedLoopResult:
    """Closed loop of method ``name`` over ``samples`` samples (the controller is built first)."""
    if name == "PMP":
        controller = PMPController(scenario.problem, scenario.solver)
    else:
        controller = make_direct_controller(name, scenario.problem, scenario.solver)
    with open_plant(scenario.plant, scenario.base_dir) as plant:
        return simulate(controller, plant, scenario.x0, samples * scenario.Ts, scenario.Ts)


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper", help="shipped scenario name or TOML file")
    parser.add_argument("--samples", type=int, default=300, help="closed-loop samples per method")
    parser.add_argument("--slow-samples", type=int, default=100, help=f"samples for {', '.join(SLOW)}")
    args = parser.parse_args()
    os.environ.setdefault("COSIM_CACHE_DIR", tempfile.mkdtemp(prefix="cosim-bench-"))
    scenario = load_scenario(args.scenario)
    methods = ("PMP",) + DIRECT_METHODS
    runs = {name: run(name, args.slow_samples if name in SLOW else args.samples, scenario) for name in methods}
    base = runs[BASELINE].solve_stats.median
    pmp = runs["PMP"].solve_stats.mean
    print(f"direct NMPC baselines, scenario {scenario.name!r}, x0 = {scenario.x0.tolist()}, Ts = {scenario.Ts * 1e3:g} ms, "
          f"n = {scenario.problem.horizon_steps}, RK4 substeps = {scenario.solver.substeps}")
    print(f"{cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {version('numpy')}, "
          f"scipy {version('scipy')}, casadi {version('casadi')}, load average at the end {os.getloadavg()[0]:.1f}")
    print("times in ms per sample; optimiser defaults (scipy's, CasADi's); warm start = previous solution shifted by Ts; "
          f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    header = (f"{'method':18s} {'samples':>7s} {'median':>8s} {'mean':>8s} {'p99':>8s} {'max':>8s} {'SD':>7s} "
              f"{'iter':>5s} {'fallb':>5s} {'not conv':>8s} {'track err':>9s} {'margin':>7s} "
              f"{'median/' + BASELINE:>23s} {'mean/PMP':>9s}")
    print(header)
    for name, result in runs.items():
        s = result.solve_stats
        not_converged = collections.Counter(str(v) for v in result.status if v != "converged")
        print(f"{name:18s} {len(result.solve_time):7d} {s.median * 1e3:8.3f} {s.mean * 1e3:8.3f} {s.p99 * 1e3:8.3f} "
              f"{s.max * 1e3:8.3f} {s.sd * 1e3:7.3f} {np.median(result.iterations):5.0f} {result.fallbacks:5d} "
              f"{sum(not_converged.values()):8d} {result.tracking_error:9.3f} {result.constraint_margin:7.3f} "
              f"{s.median / base:22.2f}x {s.mean / pmp:8.0f}x")
    print("iter: median optimiser iterations; not conv: samples not 'converged' (max_iterations or fallback);")
    print("margin: min over samples of -max C(x) (negative = inside the disk); track err: mean ||x - x_ref|| over the samples.")


if __name__ == "__main__":
    main()
