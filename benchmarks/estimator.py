"""Cost of the EKF step and of the plant's measurement noise per sample, against the solve.

For nx = 2 (the paper's scenario, only the predator measured, paper_predator_ekf) and
nx = 16 (the chained Lotka-Volterra model of ``cosim bench solver``, every state measured),
the closed loop runs in process with the EKF; each sample's EKF step and PMP solve are timed
where they run (``Estimate.time_ns``, ``ControlResult.solve_time_ns``), once with the EKF
compiled and once called through CasADi (same states, same results). The noise's cost is
what :class:`plants.uncertainty.UncertainPlant` (noise on every state) adds to a step of a
plant that does no work (the plant's own integration is ``benchmarks/plant_step.txt``).

Run: ``python benchmarks/estimator.py [--samples N]`` (prints the table committed in
estimator.txt; the committed numbers are from the default N on a quiet machine).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

import cosim
from controller import make_controller
from cosim.inprocess import closed_loop
from controller.estimator import EKFSpec, ExtendedKalmanFilter
from controller.options import SolverOptions
from cosim.bench.common import LoadWatch
from cosim.bench.solver import chain_problem, chain_x0
from plants.base import PlantBase
from plants.spec import PlantSpec, open_plant
from plants.uncertainty import Measurement, UncertainPlant, Uncertainty


def loop_times(problem, spec: EKFSpec, outputs, plant_spec: PlantSpec, x0, samples: int, std: float):
    """(EKF step times, solve times) [s] per sample of an in-process closed loop with noise and the EKF."""
    # No work budget: the EKF is set against the solve it takes, not one cut at 0.5 Ts (at nx = 16
    # the default budget is spent on the hardest samples, the plan is held and the loop diverges).
    controller = make_controller(problem, SolverOptions(time_budget=0.0))
    ekf = ExtendedKalmanFilter(problem, spec, outputs, SolverOptions().substeps)
    ny = len(outputs)
    measurement = Measurement(outputs=tuple(f"y{i}" for i in range(ny)), functions=tuple(outputs))
    with UncertainPlant(open_plant(plant_spec), Uncertainty(std=(std,) * ny, seed=1, measurement=measurement),
                        problem.Ts) as plant:
        loop = closed_loop(controller, plant, x0, samples * problem.Ts, problem.Ts, estimator=ekf)
    return np.array([e.time_ns for e in loop.estimates]) * 1e-9, loop.solve_time


class _Held(PlantBase):
    """A plant that holds its state (no integration): what is left of a step is the uncertainty layer."""

    def __init__(self, nx: int) -> None:
        self.state_names = tuple(f"x{i + 1}" for i in range(nx))
        self.input_names = tuple(f"u{i + 1}" for i in range(nx))
        self.t = 0.0

    def reset(self, x0, t0=0.0):
        self._x = np.array(x0, dtype=float)
        return self._x.copy()

    def step(self, u, dt):
        return self._x.copy()


def noise_cost(nx: int, samples: int, Ts: float) -> float:
    """Median extra time per sample [s] of measuring with noise on every state (the plant's own step excluded)."""
    times = {}
    for noisy in (False, True):
        plant = _Held(nx)
        if noisy:
            plant = UncertainPlant(plant, Uncertainty(std=(0.5,) * nx, seed=1), Ts)
        plant.reset(np.ones(nx))
        u = np.zeros(nx)
        t = np.empty(samples)
        for k in range(samples):
            start = time.perf_counter()
            plant.step(u, Ts)
            t[k] = time.perf_counter() - start
        times[noisy] = np.median(t)
    return times[True] - times[False]


def cases(samples: int):
    """(nx, problem, EKFSpec kwargs, outputs, plant spec, x0) of the two sizes."""
    sc = cosim.load_scenario("paper_predator_ekf")
    est = sc.estimator
    yield (2, sc.problem, dict(Qw=est.Qw, Rv=est.Rv, x0=est.x0, P0=est.P0), [lambda x: x[1]], sc.plant, sc.x0)
    nx = 16
    problem = chain_problem(nx, 10)
    x0 = chain_x0(nx)
    plant = PlantSpec(kind="python", model="plants.chained_lv:ChainedLotkaVolterra", params={"n": nx})
    spec = dict(Qw=np.full(nx, 1e-4), Rv=np.full(nx, 0.25), x0=x0 * 1.02, P0=np.full(nx, 10.0))
    yield (nx, problem, spec, [(lambda x, i=i: x[i]) for i in range(nx)], plant, x0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=3000, help="closed-loop samples per case (default 3000)")
    args = parser.parse_args()
    os.environ.setdefault("COSIM_CACHE_DIR", tempfile.mkdtemp(prefix="cosim-bench-"))
    watch = LoadWatch()
    rows = []
    for nx, problem, spec, outputs, plant, x0 in cases(args.samples):
        noise = noise_cost(nx, 10 * args.samples, problem.Ts)
        for implementation in ("compiled", "casadi"):
            ekf, solve = loop_times(problem, EKFSpec(**spec, implementation=implementation), outputs, plant, x0,
                                    args.samples, 0.5)
            rows.append((nx, len(outputs), implementation, ekf, float(np.median(solve)), noise))
            watch.sample()
    print(f"EKF step and measurement noise vs the PMP solve, {args.samples} closed-loop samples per case")
    print("\n".join(watch.machine().header()))
    print(f"{'nx':>3s} {'ny':>3s} {'EKF':>9s} {'EKF median us':>14s} {'p99 us':>8s} {'solve median us':>16s} "
          f"{'EKF / solve':>12s} {'noise us/sample':>16s} {'noise / solve':>14s}")
    for nx, ny, implementation, ekf, solve_median, noise in rows:
        print(f"{nx:3d} {ny:3d} {implementation:>9s} {np.median(ekf) * 1e6:14.1f} "
              f"{np.percentile(ekf, 99) * 1e6:8.1f} {solve_median * 1e6:16.1f} {np.median(ekf) / solve_median:11.2f}x "
              f"{noise * 1e6:16.2f} {noise / solve_median:13.3f}x")


if __name__ == "__main__":
    main()
