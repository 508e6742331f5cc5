"""What every ``cosim bench`` table shares: methods by name, one timed closed loop, the
machine header, statistics rows and JSON output.

Every method gets the same scenario: the same controller model, cost, penalties and
references (the scenario's problem), the same plant (the scenario's, opened as ``cosim run``
opens it, :func:`cosim.uncertainty.open_scenario_plant`: a Python model on its
error-controlled integrator, an FMU or a system of FMUs), the same RK4 grid (``substeps``) and the same warm start (the
previous solution shifted by Ts, each controller's own). Optimisers keep their library
defaults: nothing is tuned per method.
"""
from __future__ import annotations

import dataclasses
import math
import os
import platform
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.inprocess import closed_loop
from cosim.log.rows import RunLog
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import Controller
from cosim import jsonable

#: PMP methods by bench name -> (SolverOptions.method, SolverOptions.mode).
PMP_METHODS = {"pmp": ("pmp", "fast"), "pmp-feasible": ("pmp", "feasible"), "solve_bvp": ("solve_bvp", "fast")}
#: The reference row every ratio is taken against.
BASELINE = "pmp"


def make_method(name: str, problem: OptimalControlProblem, options: SolverOptions) -> Controller:
    """The controller of bench method ``name``: a key of :data:`PMP_METHODS` or a direct method name.

    ``options`` are the scenario's solver options; only ``method``/``mode`` change for the
    PMP methods, and the direct methods take their RK4 grid (``substeps``) from them.
    """
    if name in PMP_METHODS:
        from controller import make_controller

        method, mode = PMP_METHODS[name]
        return make_controller(problem, dataclasses.replace(options, method=method, mode=mode))
    from controller.direct import make_direct_controller

    return make_direct_controller(name, problem, options)


@dataclass(frozen=True, eq=False)
class TimedRun:
    """A closed loop and what it cost to set up.

    Attributes
    ----------
    method : str
    result : RunLog
    build_s : float
        Controller construction (derivation, code generation, compilation) [s].
    wall_s : float
        Wall time of the closed loop, plant included [s].
    """

    method: str
    result: RunLog
    build_s: float
    wall_s: float


def run_method(name: str, problem: OptimalControlProblem, options: SolverOptions, plant_factory: Callable[[], Any],
               x0: np.ndarray, duration: float) -> TimedRun:
    """Build method ``name`` and run it closed loop against a fresh plant for ``duration`` [s]."""
    start = time.perf_counter()
    controller = make_method(name, problem, options)
    built = time.perf_counter()
    with plant_factory() as plant:
        result = closed_loop(controller, plant, np.asarray(x0, dtype=float), duration, problem.Ts)
    return TimedRun(name, result, built - start, time.perf_counter() - built)


@dataclass(frozen=True)
class MethodRow:
    """One method's closed loop in numbers; times in ms.

    Attributes
    ----------
    method : str
    duration_s : float
        Simulated time of this row [s] (slow methods may run shorter).
    samples : int
    mean_ms, median_ms, p99_ms, max_ms, sd_ms : float
        Solve time per sample [ms].
    median_iterations : float
    fallbacks : int
        Samples whose control came from the shifted previous solution.
    not_converged : int
        Samples whose status is not "converged".
    tracking_error : float
        Mean ``||x_k - x_ref(t_k)||`` over the samples.
    constraint_margin : float
        ``min_k -max_i C_i(x_k)``; negative: the state entered a forbidden region; inf: none.
    all_finite : bool
        Every control finite.
    build_s : float
        Controller construction time [s].
    mean_ratio : float
        ``mean_ms`` over the baseline's (our PMP) ``mean_ms`` in the same run.
    optimizer_mean_ms : float
        Mean of the optimizer call alone [ms] for methods that wrap one (do-mpc's IPOPT); NaN otherwise.
    """

    method: str
    duration_s: float
    samples: int
    mean_ms: float
    median_ms: float
    p99_ms: float
    max_ms: float
    sd_ms: float
    median_iterations: float
    fallbacks: int
    not_converged: int
    tracking_error: float
    constraint_margin: float
    all_finite: bool
    build_s: float
    mean_ratio: float
    optimizer_mean_ms: float = math.nan

    @classmethod
    def of(cls, run: TimedRun, baseline_mean_s: float) -> MethodRow:
        """The row of ``run``; ratios against ``baseline_mean_s`` [s]."""
        r, m = run.result, run.result.metrics
        s, samples = m.solve_time, m.samples
        optimizer = np.array([c.optimizer_time_ns for c in r.results if c.optimizer_time_ns >= 0], dtype=float)
        return cls(
            method=run.method, duration_s=samples * float(r.t[1] - r.t[0]) if samples else 0.0, samples=samples,
            mean_ms=s.mean * 1e3, median_ms=s.median * 1e3, p99_ms=s.p99 * 1e3, max_ms=s.max * 1e3, sd_ms=s.sd * 1e3,
            median_iterations=float(np.median(r.iterations)) if samples else math.nan, fallbacks=m.fallbacks,
            not_converged=m.not_converged, tracking_error=m.tracking_error, constraint_margin=m.constraint_margin,
            all_finite=bool(np.all(np.isfinite(r.u))), build_s=run.build_s,
            mean_ratio=s.mean / baseline_mean_s if baseline_mean_s > 0 else math.nan,
            optimizer_mean_ms=float(np.mean(optimizer)) * 1e-6 if optimizer.size else math.nan,
        )


@dataclass(frozen=True)
class Machine:
    """Where and with what a benchmark ran.

    Attributes
    ----------
    cpu : str
    cores : int
    load_start, load_end, load_max : float
        1-minute load average at the start, at the end, and the highest seen between runs.
    python : str
    packages : dict of str to str
        Installed versions (``cosim.log.writer.package_versions``).
    openblas_threads : str
        ``OPENBLAS_NUM_THREADS`` (1: threaded BLAS made SLSQP 7x slower on 2 cores).
    commit : str
        ``git describe --always --dirty`` of the code measured ("unknown" outside a checkout).
    """

    cpu: str
    cores: int
    load_start: float
    load_end: float
    load_max: float
    python: str
    packages: dict[str, str]
    openblas_threads: str
    commit: str

    def header(self) -> list[str]:
        """The header lines of a printed table."""
        versions = ", ".join(f"{k} {v}" for k, v in self.packages.items() if k != "python" and v != "not installed")
        return [
            f"machine: {self.cpu}, {self.cores} cores; 1-min load average {self.load_start:.2f} at start, "
            f"{self.load_end:.2f} at end, max {self.load_max:.2f} (shared machine: compare ratios within this run)",
            f"Python {self.python}; {versions}; OPENBLAS_NUM_THREADS={self.openblas_threads}; code {self.commit}",
        ]


class LoadWatch:
    """Samples the load average between runs, for the machine header."""

    def __init__(self) -> None:
        self.start = os.getloadavg()[0]
        self.max = self.start

    def sample(self) -> None:
        """Record the current load average."""
        self.max = max(self.max, os.getloadavg()[0])

    def machine(self) -> Machine:
        """The machine record, with the load at the end."""
        from cosim.log.writer import package_versions

        end = os.getloadavg()[0]
        versions = package_versions()
        return Machine(
            cpu=cpu_name(), cores=os.cpu_count() or 0, load_start=self.start, load_end=end,
            load_max=max(self.max, end), python=versions["python"], packages=versions,
            openblas_threads=os.environ.get("OPENBLAS_NUM_THREADS", "unset"), commit=code_version(),
        )


def code_version() -> str:
    """``git describe --always --dirty`` of the package's checkout, or "unknown"."""
    try:
        done = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10,
                              cwd=os.path.dirname(os.path.abspath(__file__)))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() if done.returncode == 0 and done.stdout.strip() else "unknown"


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, or what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def bench_map(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int | None, watch: LoadWatch) -> list[Any]:
    """``[fn(job) for job in jobs]`` on the sweep engine (:func:`cosim.sweep.parallel_map`), the
    load sampled and a progress bar advanced on stderr as each result arrives.

    ``workers`` defaults to 1: one run at a time, so that solve times compare with the
    committed tables; more runs the jobs in parallel (the numbers then share the cores).
    """
    from cosim.sweep.parallel import parallel_map
    from cosim.sweep.progress import SweepProgress

    with SweepProgress(len(jobs), {}, enabled=True) as bar:  # the runs done, on stderr
        def done(index: int, result: Any) -> None:
            watch.sample()
            bar.advance("completed")

        return parallel_map(fn, jobs, workers=workers or 1, on_result=done)


def to_json(report: Any) -> str:
    """A report dataclass as strict JSON (:mod:`cosim.jsonable`: inf as ``"inf"``, NaN as null)."""
    return jsonable.dumps(report, indent=1)


def fmt(value: float, width: int, digits: int = 3) -> str:
    """``value`` right-aligned in ``width``; ``-`` for NaN."""
    if isinstance(value, float) and math.isnan(value):
        return "-".rjust(width)
    return f"{value:{width}.{digits}f}"


def ratio(value: float, base: float, width: int = 7) -> str:
    """``value / base`` right-aligned as ``12.3x`` in ``width``; ``-`` when there is no value."""
    return f"{value / base:{width - 1}.1f}x" if math.isfinite(value) and base > 0 else "-".rjust(width)
