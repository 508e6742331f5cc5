"""``cosim bench solver``: our PMP solver against solve_bvp and CasADi SQP, how it scales, and
whether the constraint-respecting mode keeps out of the disk from many starts.

Three tables, all measured in one process on one machine:

1. the default scenario closed loop per solver (our PMP in "fast" and "feasible" mode,
   ``solve_bvp``, CasADi multiple shooting with ``sqpmethod``), ratios to our fast mode;
2. our solver on a chained Lotka-Volterra model (``plants.chained_lv``), nx x horizon steps,
   with the build cost (derivation, then code generation + gcc + load) apart from solve time;
3. fast vs feasible mode from a ring of initial states around the disk and x0 = (40, 40).
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from cosim.bench.common import BASELINE, LoadWatch, Machine, MethodRow, fmt, ratio, run_method
from cosim.scenario import Scenario, load_scenario
from cosim.uncertainty import open_scenario_plant
from plants.chained_lv import ChainedLotkaVolterra
from plants.spec import PlantSpec, open_plant

#: The forbidden disk of the paper's example (eq. 23): centre and radius.
DISK_CENTRE = np.array([100.0, 51.5])
DISK_RADIUS = 5.0
SCALING_NX = (2, 4, 8, 16)
SCALING_STEPS = (10, 20, 50, 100)
#: Ring radii [state units] around the disk centre and starts per ring, for the starts study.
RING_RADII = (10.0, 20.0, 40.0)
RING_ANGLES = 8


@dataclass(frozen=True)
class ScalingRow:
    """Our PMP solver on the chain with ``nx`` species and ``steps`` horizon steps.

    Attributes
    ----------
    nx, steps : int
    samples : int
    median_us, p99_us, max_us : float
        Solve time per sample [us].
    median_iterations : float
    fallbacks : int
    derive_s : float
        Symbolic derivation of the PMP equations [s].
    compile_s : float
        Code generation, gcc and loading of the library [s] (no cache).
    """

    nx: int
    steps: int
    samples: int
    median_us: float
    p99_us: float
    max_us: float
    median_iterations: float
    fallbacks: int
    derive_s: float
    compile_s: float


@dataclass(frozen=True)
class StartRun:
    """One start of the starts study: its closed loop in one mode.

    Attributes
    ----------
    mode : {"fast", "feasible"}
    x0 : tuple of float
    min_distance : float
        ``min_k ||x_k - centre||`` [state units]; the disk's radius is 5.
    median_us, max_us : float
    fallbacks : int
    """

    mode: str
    x0: tuple[float, ...]
    min_distance: float
    median_us: float
    max_us: float
    fallbacks: int


@dataclass(frozen=True)
class StartsSummary:
    """One mode over all starts: how many kept ``min_distance >= 5``.

    Attributes
    ----------
    mode : str
    starts : int
    kept_out : int
    paper_x0_distance : float
        ``min_distance`` from x0 = (40, 40).
    worst_distance : float
    median_us, max_us : float
        Median and maximum solve time over all samples of all starts [us].
    fallbacks : int
    """

    mode: str
    starts: int
    kept_out: int
    paper_x0_distance: float
    worst_distance: float
    median_us: float
    max_us: float
    fallbacks: int


@dataclass(frozen=True)
class SolverReport:
    """Everything ``cosim bench solver`` measured."""

    machine: Machine
    scenario: str
    duration_s: float
    rows: list[MethodRow]
    scaling: list[ScalingRow]
    starts_duration_s: float
    starts: list[StartsSummary]
    start_runs: list[StartRun]
    targets: list[tuple[str, str, bool]]


def solver_methods(scenario: Scenario) -> tuple[str, ...]:
    """The solvers of table 1: ours (fast, feasible), solve_bvp, CasADi SQP multiple shooting, do-mpc."""
    return ("pmp", "pmp-feasible", "solve_bvp", f"casadi-sqp-ms{scenario.problem.horizon_steps}", "do-mpc")


def chain_problem(nx: int, steps: int) -> OptimalControlProblem:
    """The scaling problem: the chain held at a constant positive reference, no penalty.

    ``x_ref`` alternates the paper's (100, 50), the weights alternate Table 2's (Q = P =
    diag(10, 35), R = 500 I), ``u_ref`` is the feed-forward input of that equilibrium.
    """
    model = ChainedLotkaVolterra(nx)
    x_ref = np.array([100.0 if i % 2 == 0 else 50.0 for i in range(nx)])
    q = np.array([10.0 if i % 2 == 0 else 35.0 for i in range(nx)])
    return OptimalControlProblem(model, Q=q, R=np.full(nx, 500.0), P=q, x_ref=x_ref, Ts=1e-3,
                                 horizon_steps=steps, u_ref=np.array(model.feedforward(x_ref)))


def chain_x0(nx: int) -> np.ndarray:
    """The scaling runs' start: 5 % off the reference, alternating up and down."""
    x_ref = chain_problem(nx, 1).x_ref
    return np.asarray(x_ref, dtype=float) * (1 + 0.05 * (-1.0) ** np.arange(nx))


def scaling_row(nx: int, steps: int, duration: float) -> ScalingRow:
    """Build (timed) and run our solver on the chain for ``duration`` [s], without a work budget:
    the scaling of the solve itself (at the default 0.5 Ts the budget is spent from nx = 16 on,
    the plan is held and the chain diverges)."""
    from controller.derivation import derive
    from controller.pmp import PMPController

    problem, options = chain_problem(nx, steps), SolverOptions(time_budget=0.0)
    start = time.perf_counter()
    derive(problem, options)
    derived = time.perf_counter()
    controller = PMPController(problem, options)  # derives again, then generates, compiles, loads
    built = time.perf_counter()
    spec = PlantSpec(kind="python", model="plants.chained_lv:ChainedLotkaVolterra", params={"n": nx})
    from cosim.inprocess import closed_loop

    with open_plant(spec) as plant:
        result = closed_loop(controller, plant, chain_x0(nx), duration, problem.Ts)
    m = result.metrics
    s = m.solve_time
    derive_s = derived - start
    return ScalingRow(nx, steps, len(result.solve_time), s.median * 1e6, s.p99 * 1e6, s.max * 1e6,
                      float(np.median(result.iterations)), m.fallbacks, derive_s,
                      max(built - derived - derive_s, 0.0))


def ring_starts(radii: Sequence[float] = RING_RADII, angles: int = RING_ANGLES) -> list[tuple[float, float]]:
    """x0 = (40, 40) first, then ``angles`` starts on each ring of ``radii`` around the disk centre."""
    starts = [(40.0, 40.0)]
    for radius in radii:
        for k in range(angles):
            phi = 2 * math.pi * k / angles
            starts.append((round(float(DISK_CENTRE[0] + radius * math.cos(phi)), 6),
                           round(float(DISK_CENTRE[1] + radius * math.sin(phi)), 6)))
    return starts


def start_runs(scenario: Scenario, starts: Sequence[tuple[float, float]],
               duration: float) -> tuple[list[StartRun], dict[str, np.ndarray]]:
    """Fast and feasible mode from every start, ``duration`` [s] each (one build per mode).

    Returns the runs and, per mode, every sample's solve time [us] over all starts.
    """
    from controller import make_controller
    from cosim.inprocess import closed_loop

    runs, times = [], {}
    for mode in ("fast", "feasible"):
        chunks = []
        controller = make_controller(scenario.problem, replace(scenario.solver, method="pmp", mode=mode))
        for x0 in starts:
            controller.reset()
            with open_scenario_plant(scenario) as plant:
                result = closed_loop(controller, plant, np.array(x0), duration, scenario.Ts)
            distance = float(np.min(np.linalg.norm(result.x - DISK_CENTRE, axis=1)))
            runs.append(StartRun(mode, tuple(x0), distance, float(np.median(result.solve_time)) * 1e6,
                                 float(np.max(result.solve_time)) * 1e6, result.metrics.fallbacks))
            chunks.append(result.solve_time * 1e6)
        times[mode] = np.concatenate(chunks)
    return runs, times


def summarise_starts(runs: Sequence[StartRun], times: dict[str, np.ndarray]) -> list[StartsSummary]:
    """One :class:`StartsSummary` per mode; ``times`` holds all solve times [us] per mode."""
    out = []
    for mode in ("fast", "feasible"):
        mine = [r for r in runs if r.mode == mode]
        if not mine:
            continue
        paper = [r.min_distance for r in mine if r.x0 == (40.0, 40.0)]
        out.append(StartsSummary(
            mode, len(mine), sum(r.min_distance >= DISK_RADIUS for r in mine), paper[0] if paper else math.nan,
            min(r.min_distance for r in mine), float(np.median(times[mode])), float(np.max(times[mode])),
            sum(r.fallbacks for r in mine),
        ))
    return out


def run_solver(scenario_name: str = "paper", duration: float = 20.0, slow_duration: float = 2 * math.pi,
               methods: Sequence[str] | None = None, nx_values: Sequence[int] = SCALING_NX,
               steps_values: Sequence[int] = SCALING_STEPS, scaling_duration: float = 0.3,
               starts: Sequence[tuple[float, float]] | None = None, starts_duration: float = 0.3,
               fresh_cache: bool = True) -> SolverReport:
    """Measure the three tables (module docstring).

    Parameters
    ----------
    scenario_name : str
        Shipped scenario or TOML file of table 1 and the starts study.
    duration : float
        Closed-loop time of table 1 [s].
    slow_duration : float
        Cap for ``solve_bvp`` [s] (tens of ms per sample).
    methods : sequence of str, optional
        Subset of :func:`solver_methods` (our fast mode is always run: it is the baseline).
    nx_values, steps_values : sequence of int
        The scaling grid.
    scaling_duration : float
        Closed-loop time of each scaling cell [s].
    starts : sequence of (float, float), optional
        Initial states of the starts study (default :func:`ring_starts`).
    starts_duration : float
        Closed-loop time of each start [s] (the approach transient is the first ~0.1 s).
    fresh_cache : bool
        Build into an empty cache so that build times include gcc.
    """
    if fresh_cache:
        os.environ["COSIM_CACHE_DIR"] = tempfile.mkdtemp(prefix="cosim-bench-")
    watch = LoadWatch()
    scenario = load_scenario(scenario_name)
    chosen = list(methods or solver_methods(scenario))
    if BASELINE not in chosen:
        chosen.insert(0, BASELINE)
    timed = []
    for name in chosen:
        length = min(duration, slow_duration) if name == "solve_bvp" else duration
        timed.append(run_method(name, scenario.problem, scenario.solver,
                                lambda: open_scenario_plant(scenario), scenario.x0, length))
        watch.sample()
    base = next(t for t in timed if t.method == BASELINE).result.metrics.solve_time.mean
    rows = [MethodRow.of(t, base) for t in timed]
    scaling = []
    for nx in nx_values:
        for steps in steps_values:
            scaling.append(scaling_row(nx, steps, scaling_duration))
            watch.sample()
    starts = list(starts or ring_starts())
    runs, times = start_runs(scenario, starts, starts_duration)
    watch.sample()
    summaries = summarise_starts(runs, times)
    return SolverReport(watch.machine(), scenario.name, duration, rows, scaling, starts_duration, summaries, runs,
                        targets(rows, scaling, summaries))


def targets(rows: Sequence[MethodRow], scaling: Sequence[ScalingRow],
            starts: Sequence[StartsSummary]) -> list[tuple[str, str, bool]]:
    """The issue's targets as (target, measured, met); only those this run measured."""
    by = {r.method: r for r in rows}
    out: list[tuple[str, str, bool]] = []
    ours = by[BASELINE]
    out.append(("ours median <= 15 us", f"{ours.median_ms * 1e3:.1f} us", ours.median_ms * 1e3 <= 15))
    out.append(("ours p99 <= 30 us", f"{ours.p99_ms * 1e3:.1f} us", ours.p99_ms * 1e3 <= 30))
    out.append(("ours max < 1 ms", f"{ours.max_ms:.3f} ms", ours.max_ms < 1))
    per20 = ours.fallbacks * 20.0 / ours.duration_s if ours.duration_s else math.nan
    out.append(("ours fallbacks <= 10 per 20 s", f"{ours.fallbacks} in {ours.duration_s:g} s", per20 <= 10))
    out.append(("ours controls all finite", str(ours.all_finite), ours.all_finite))
    for name, factor in (("casadi-sqp", 40.0), ("solve_bvp", 50.0)):
        other = next((r for r in rows if r.method.startswith(name)), None)
        if other is not None:
            out.append((f"mean >= {factor:g}x below {other.method}", f"{other.mean_ratio:.0f}x",
                        other.mean_ratio >= factor))
    big = [s for s in scaling if s.nx == 16]
    if big:
        worst = max(big, key=lambda s: s.median_us)
        ten = next((s for s in big if s.steps == 10), worst)
        out.append(("nx = 16 median <= 100 us", f"{ten.median_us:.0f} us at N = {ten.steps} "
                    f"({worst.median_us:.0f} us at N = {worst.steps})", ten.median_us <= 100))
    feasible = next((r for r in rows if r.method == "pmp-feasible"), None)
    if feasible is not None:
        out.append(("feasible median <= 100 us", f"{feasible.median_ms * 1e3:.1f} us", feasible.median_ms <= 0.1))
        out.append(("feasible max < 1 ms", f"{feasible.max_ms:.3f} ms", feasible.max_ms < 1))
    summary = next((s for s in starts if s.mode == "feasible"), None)
    if summary is not None:
        out.append(("feasible min distance >= 5 from (40, 40)", f"{summary.paper_x0_distance:.3f}",
                    summary.paper_x0_distance >= DISK_RADIUS))
        out.append(("feasible keeps out from most starts", f"{summary.kept_out} of {summary.starts}",
                    summary.kept_out > summary.starts / 2))
    return out


def format_solver(report: SolverReport) -> str:
    """The report as the printed tables."""
    lines = ["cosim bench solver", *report.machine.header(), ""]
    lines.append(f"1. scenario {report.scenario!r} closed loop, {report.duration_s:g} s unless the duration column "
                 "says shorter; solve time per sample in us; ratio = mean / mean of pmp (same run)")
    lines.append(f"{'method':18s} {'dur s':>6s} {'samples':>7s} {'mean':>9s} {'median':>9s} {'p99':>9s} {'max':>9s} "
                 f"{'SD':>9s} {'iter':>5s} {'fallb':>5s} {'track err':>9s} {'margin':>7s} {'build s':>7s} {'ratio':>7s} "
                 f"{'optimizer':>9s} {'ratio':>7s}")
    base_ms = next(r.mean_ms for r in report.rows if r.method == BASELINE)
    for r in report.rows:
        lines.append(f"{r.method:18s} {r.duration_s:6.3g} {r.samples:7d} {fmt(r.mean_ms * 1e3, 9, 1)} "
                     f"{fmt(r.median_ms * 1e3, 9, 1)} {fmt(r.p99_ms * 1e3, 9, 1)} {fmt(r.max_ms * 1e3, 9, 1)} "
                     f"{fmt(r.sd_ms * 1e3, 9, 1)} {r.median_iterations:5.0f} {r.fallbacks:5d} "
                     f"{fmt(r.tracking_error, 9)} {fmt(r.constraint_margin, 7)} {r.build_s:7.2f} {r.mean_ratio:6.1f}x "
                     f"{fmt(r.optimizer_mean_ms * 1e3, 9, 1)} {ratio(r.optimizer_mean_ms, base_ms)}")
    lines.append("margin: min over samples of -C(x) = distance to the disk centre - 5 (negative: inside the disk); "
                 "iter: median iterations; build: controller construction (cached builds are faster); optimizer: "
                 "mean of the optimizer call alone (do-mpc's IPOPT inside make_step) and its ratio to pmp's mean")
    lines.append("")
    lines.append("2. scaling of our solver: chained Lotka-Volterra (plants.chained_lv), nx species = inputs, constant "
                 "reference, no penalty, Ts = 1 ms; solve time per sample in us; build = derivation + (codegen, gcc, "
                 "load), no cache")
    if report.scaling:
        steps = sorted({s.steps for s in report.scaling})
        lines.append(f"{'nx':>3s} {'N':>4s} {'median':>8s} {'p99':>8s} {'max':>8s} {'iter':>5s} {'fallb':>5s} "
                     f"{'derive s':>8s} {'compile s':>9s}")
        for s in report.scaling:
            lines.append(f"{s.nx:3d} {s.steps:4d} {s.median_us:8.1f} {s.p99_us:8.1f} {s.max_us:8.1f} "
                         f"{s.median_iterations:5.0f} {s.fallbacks:5d} {s.derive_s:8.2f} {s.compile_s:9.2f}")
        lines.append("median solve time [us], nx (rows) x N (columns):")
        lines.append("nx   " + "".join(f"{n:>9d}" for n in steps))
        for nx in sorted({s.nx for s in report.scaling}):
            cells = {s.steps: s.median_us for s in report.scaling if s.nx == nx}
            lines.append(f"{nx:<5d}" + "".join(fmt(cells.get(n, math.nan), 9, 1) for n in steps))
    lines.append("")
    lines.append(f"3. constraint-respecting mode from {len({r.x0 for r in report.start_runs})} initial states "
                 f"(x0 = (40, 40) and rings of radius {', '.join(f'{r:g}' for r in RING_RADII)} around the disk "
                 f"centre (100, 51.5)), {report.starts_duration_s:g} s each; kept out = min distance to the centre "
                 ">= 5 at every sample")
    lines.append(f"{'mode':9s} {'kept out':>12s} {'from (40,40)':>12s} {'worst':>8s} {'median us':>9s} "
                 f"{'max us':>9s} {'fallb':>5s}")
    for s in report.starts:
        lines.append(f"{s.mode:9s} {f'{s.kept_out} of {s.starts}':>12s} {s.paper_x0_distance:12.3f} "
                     f"{s.worst_distance:8.3f} {s.median_us:9.1f} {s.max_us:9.1f} {s.fallbacks:5d}")
    lines.append("per start (min distance fast / feasible):")
    fast = {r.x0: r for r in report.start_runs if r.mode == "fast"}
    for r in (r for r in report.start_runs if r.mode == "feasible"):
        other = fast.get(r.x0)
        lines.append(f"  x0 = ({r.x0[0]:7.2f}, {r.x0[1]:6.2f}): "
                     f"{other.min_distance if other else math.nan:7.3f} / {r.min_distance:7.3f}")
    lines.append("")
    lines.append("targets (issue 2):")
    m = report.machine
    load = (f" (1-min load average {m.load_start:.2f} at start, max {m.load_max:.2f}, on {m.cores} cores: "
            "a time target missed under load may be the machine's)")
    for target, measured, met in report.targets:
        lines.append(f"  [{'met ' if met else 'MISS'}] {target}: {measured}{'' if met else load}")
    return "\n".join(lines)
