"""``cosim bench constraints``: do state constraints hold, from starts no one tuned for?

For each model with a state constraint (the paper's Lotka-Volterra disk, a vehicle passing a
circular obstacle, a crane with a swing limit, a driftless unicycle passing a disk it may head
straight at) and each formulation (the keep-out rule's quadratic and barrier; for the disk
also the paper's Gaussian, fast and feasible), a seeded set of random starts spread over the
approach region is run closed loop in process, each twice. Per formulation: starts that
entered, that reached their reference and that stalled (kept out but stopped approaching it:
:mod:`controller.metrics`), the worst margin of the state and of the predicted paths, the
share of samples whose applied plan's predicted path entered, median / p99 / max solve time
over every sample of every start (raw: the first run's; and per sample the smaller of the two
identical runs', which removes most pre-emption by other processes), fallbacks, tracking
error. Plus each formulation's run of the scenario itself (for the disk: the paper's 2 pi s
from (40, 40)).

The work per start is one function, :func:`start_row` (scenario + overrides -> row); the
starts run as tasks of the sweep engine (:func:`cosim.bench.common.bench_map`, Ray), each
worker building a formulation's scenario and controller once (:func:`start_job`).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller import make_controller
from cosim.execution.closed_loop import check_plan
from cosim.inprocess import closed_loop
from controller.result import Controller
from cosim.bench.common import LoadWatch, Machine, bench_map
from cosim.scenario import Scenario, load_scenario
from cosim.scenario.load import scenario_from_mapping
from cosim.uncertainty import open_scenario_plant

#: Starts per model and formulation, by default.
STARTS = 200
#: Seed of the start sets.
SEED = 11
#: Identical closed loops per start: each sample's time is also reported as the smallest of these.
REPEATS = 2


def _lotka_volterra_starts(rng: np.random.Generator) -> list[float]:
    """Uniform over the annulus 7.5-50 around the disk's centre (100, 51.5): the zone begins at 7.1."""
    r = math.sqrt(rng.uniform(7.5**2, 50.0**2))
    a = rng.uniform(0.0, 2 * math.pi)
    return [100.0 + r * math.cos(a), 51.5 + r * math.sin(a)]


def _vehicle_starts(rng: np.random.Generator) -> list[float]:
    """At rest, anywhere in [-3, 3.5] x [-3, 3] at least 1.5 from the obstacle's centre (5, 0.2)."""
    while True:
        px, py = rng.uniform(-3.0, 3.5), rng.uniform(-3.0, 3.0)
        if math.hypot(px - 5.0, py - 0.2) >= 1.5:
            return [px, py, 0.0, 0.0]


def _crane_starts(rng: np.random.Generator) -> list[float]:
    """Cart in [-1, 1.5] m moving at up to 0.5 m/s, the load swinging within 0.08 rad and 0.1 rad/s."""
    return [rng.uniform(-1.0, 1.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.08, 0.08), rng.uniform(-0.1, 0.1)]


def _unicycle_starts(rng: np.random.Generator) -> list[float]:
    """At (0, y0) heading along x to the goal (10, 0), y0 uniform over [-1, 1.4]: across the whole disk
    (radius 1 at (5, 0.2)) and 0.2 beyond either side, so that many head almost straight at it."""
    return [0.0, rng.uniform(-1.0, 1.4), 0.0]


@dataclass(frozen=True)
class Formulation:
    """One way to state a model's constraints: a scenario and the overrides that pick the formulation."""

    name: str
    scenario: str
    overrides: dict[str, Any] = field(default_factory=dict)


def _keep_out(scenario: str, constraints: int) -> tuple[Formulation, ...]:
    return tuple(
        Formulation(kind, scenario, {f"controller.constraint.{i}.formulation": kind for i in range(constraints)})
        for kind in ("quadratic", "barrier")
    )


#: Model -> (its formulations, the start sampler).
MODELS: dict[str, tuple[tuple[Formulation, ...], Callable[[np.random.Generator], list[float]]]] = {
    "lotka_volterra": (
        (*_keep_out("paper_keepout", 1),
         Formulation("gaussian-fast", "paper"),
         Formulation("gaussian-feasible", "paper", {"controller.solver.mode": "feasible"})),
        _lotka_volterra_starts,
    ),
    "vehicle": (_keep_out("vehicle_obstacle", 1), _vehicle_starts),
    "crane": (_keep_out("crane_swing", 2), _crane_starts),
    "unicycle": (_keep_out("unicycle_obstacle", 1), _unicycle_starts),
}


@dataclass(frozen=True, eq=False)
class StartRow:
    """One closed loop from one start.

    Attributes
    ----------
    x0 : list of float
    entered : bool
        Some sample's state violated a constraint.
    reached : bool
        The run ended at its reference (``RunMetrics.at_reference``).
    stalled : bool
        Kept out, but stopped approaching the reference (``RunMetrics.stalled``).
    margin : float
        ``min_k -max_i C_i(x_k)`` of the state [C-units].
    predicted_margin : float
        The same along every predicted path, finely evaluated.
    plan_entered : int
        Samples whose applied plan's predicted path entered a forbidden region.
    tracking_error : float
    fallbacks : int
    solve_time : ndarray, shape (K - 1,)
        Every sample's solve time [s] in the first run after the warm-up (the first sample,
        which has no budget), for the statistics over all starts.
    solve_time_min : ndarray, shape (K - 1,)
        Per sample, the smallest over the :data:`REPEATS` identical runs [s].
    warm_up : float
        The first sample's solve time, the smallest over the runs [s].
    repeats_equal : bool
        The repeated runs' states were equal bit for bit (as a lockstep loop must be).
    """

    x0: list[float]
    entered: bool
    reached: bool
    stalled: bool
    margin: float
    predicted_margin: float
    plan_entered: int
    tracking_error: float
    fallbacks: int
    solve_time: np.ndarray
    solve_time_min: np.ndarray
    warm_up: float
    repeats_equal: bool


def start_row(scenario: Scenario, overrides: dict[str, Any], controller: Controller | None = None) -> StartRow:
    """Run ``scenario`` with ``overrides`` (e.g. ``{"run.x0": [...]}``) closed loop in process,
    :data:`REPEATS` times (the controller reset before each).

    Parameters
    ----------
    scenario : Scenario
        With its keep-out choices written in (:func:`with_choices`), so the overrides keep them.
    overrides : dict
        Dotted overrides of this start.
    controller : Controller, optional
        A controller built for this scenario's problem and solver, reused (reset first);
        default: built here.
    """
    run = scenario.with_overrides(overrides)
    controller = controller or make_controller(run.problem, run.solver)
    loops = []
    with open_scenario_plant(run) as plant:
        for _ in range(REPEATS):
            controller.reset()  # each applied plan checked on the fine grid, off the clock, as the logs have it
            loops.append(closed_loop(controller, plant, run.x0, run.duration, run.Ts,
                                  observe=lambda result: check_plan(controller, result)))
    loop, m = loops[0], loops[0].metrics
    # The first sample is the warm-up (no budget, controller.budget): timed apart.
    return StartRow(x0=run.x0.tolist(), entered=m.violations > 0, reached=m.at_reference, stalled=m.stalled,
                    margin=m.constraint_margin, predicted_margin=m.predicted_margin,
                    plan_entered=m.predicted_violations, tracking_error=m.tracking_error,
                    fallbacks=m.fallbacks, solve_time=loop.solve_time[1:],
                    solve_time_min=np.min([r.solve_time[1:] for r in loops], axis=0),
                    warm_up=float(np.min([r.solve_time[0] for r in loops])),
                    repeats_equal=all(np.array_equal(r.x, loop.x) for r in loops))


def with_choices(scenario: Scenario) -> Scenario:
    """``scenario`` read back from its resolved form: keep-out choices fixed as ``chosen`` tables."""
    return scenario_from_mapping(scenario.resolved(), base_dir=scenario.base_dir, name=scenario.name,
                                 source_text=scenario.source_text)


#: Per worker process: each formulation's scenario (keep-out choices fixed) and its controller.
_BUILT: dict[str, tuple[Scenario, Controller]] = {}


def start_job(job: tuple[str, dict[str, Any], list[float] | None, float | None]) -> StartRow:
    """One start on a worker: ``(scenario name, its overrides, x0 or None for its own, duration or None)``.

    The formulation's scenario and controller are built on the worker's first start of it and
    reused (reset) for the others.
    """
    name, overrides, x0, duration = job
    key = repr((name, sorted(overrides.items())))
    if key not in _BUILT:
        scenario = with_choices(load_scenario(name, overrides))
        _BUILT[key] = scenario, make_controller(scenario.problem, scenario.solver)
    scenario, controller = _BUILT[key]
    start = {} if x0 is None else {"run.x0": x0}
    return start_row(scenario, start | ({} if duration is None else {"run.duration": duration}), controller)


@dataclass(frozen=True)
class FormulationRow:
    """A formulation over every start of its model, and its run of the scenario itself.

    Attributes
    ----------
    model, formulation, scenario : str
    parameters : list of dict
        Each constraint's penalty parameters as used.
    starts : int
    entered : int
        Starts whose state entered a forbidden region.
    reached : int
        Starts that ended at their reference.
    stalled : int
        Starts that kept out but stopped approaching their reference.
    worst_margin, worst_predicted_margin : float
        Worst over the starts of the state's and the predicted paths' margin [C-units].
    plan_entered_share : float
        Samples whose applied plan's predicted path entered, over every sample of every start.
    entered_starts, stalled_starts, unreached_starts : list of list of float
        The starts that entered; that stalled; that did not reach their reference.
    median_us, p99_us, max_us : float
        Solve time over every sample of every start [us] (the first run of each).
    min_median_us, min_p99_us, min_max_us : float
        The same of each sample's smallest time over the repeated runs [us].
    warm_up_max_us : float
        The longest first sample (the warm-up, which has no budget; smallest of the runs) [us].
    unequal_repeats : int
        Starts whose repeated runs differed (then the smallest time mixes two loops).
    fallbacks : int
        Over every start.
    tracking_error : float
        Mean over the starts.
    own : dict
        The scenario's own run (its x0 and duration): tracking_error, margin, predicted_margin,
        reached, stalled, median_us, p99_us, max_us (and min_ of each), fallbacks.
    """

    model: str
    formulation: str
    scenario: str
    parameters: list[dict[str, Any]]
    starts: int
    entered: int
    reached: int
    stalled: int
    worst_margin: float
    worst_predicted_margin: float
    plan_entered_share: float
    entered_starts: list[list[float]]
    stalled_starts: list[list[float]]
    unreached_starts: list[list[float]]
    median_us: float
    p99_us: float
    max_us: float
    min_median_us: float
    min_p99_us: float
    min_max_us: float
    warm_up_max_us: float
    unequal_repeats: int
    fallbacks: int
    tracking_error: float
    own: dict[str, float]


@dataclass(frozen=True)
class ConstraintsReport:
    """Everything ``cosim bench constraints`` measured."""

    machine: Machine
    seed: int
    duration: float | None
    rows: list[FormulationRow]


def _times_us(times: np.ndarray) -> tuple[float, float, float]:
    """Median, p99 and max of the finite ``times`` [s], in us; NaN over none."""
    t = times[np.isfinite(times)] * 1e6
    if t.size == 0:
        return (math.nan,) * 3
    return float(np.median(t)), float(np.percentile(t, 99)), float(t.max())


def _all_times_us(times: list[np.ndarray]) -> tuple[float, float, float]:
    """:func:`_times_us` over every sample of every start."""
    return _times_us(np.concatenate(times) if times else np.zeros(0))


def _parameters(scenario: Scenario) -> list[dict[str, Any]]:
    out = []
    for penalty in scenario.resolved()["controller"]["penalty"]:
        out.append({k: v for k, v in penalty.items() if k != "constraint"})
    for constraint in scenario.constraints:
        out.append({"name": constraint.name, "kind": constraint.choice.formulation, **constraint.choice.parameters})
    return out


def run_constraints(starts: int = STARTS, seed: int = SEED, duration: float | None = None,
                    models: Sequence[str] | None = None, own_duration: float | None = None,
                    workers: int | None = None) -> ConstraintsReport:
    """Every formulation of every model over ``starts`` seeded random starts, and its own run.

    Parameters
    ----------
    starts : int
        Starts per model (the same set for each of its formulations).
    seed : int
    duration : float, optional
        Closed-loop time of each start [s]; default the scenario's.
    models : sequence of str, optional
        Subset of :data:`MODELS`.
    own_duration : float, optional
        Closed-loop time of the scenario's own run [s]; default the scenario's (the disk: 2 pi s).
    workers : int, optional
        Starts at once on the sweep engine (default 1: solve times compare across runs).
    """
    watch = LoadWatch()
    plans = []
    for model in models or MODELS:
        formulations, sampler = MODELS[model]
        rng = np.random.default_rng(seed)
        points = [sampler(rng) for _ in range(starts)]
        plans += [(model, formulation, points) for formulation in formulations]
    jobs = [(f.scenario, dict(f.overrides), x0, length) for _, f, points in plans
            for x0, length in [*((p, duration) for p in points), (None, own_duration)]]
    done = iter(bench_map(start_job, jobs, workers, watch))
    rows = []
    for model, formulation, points in plans:
        scenario = load_scenario(formulation.scenario, formulation.overrides)
        results = [next(done) for _ in points]
        own = next(done)
        raw, least = (_all_times_us([getattr(r, key) for r in results]) for key in ("solve_time", "solve_time_min"))
        samples = sum(r.solve_time.size + 1 for r in results)  # the warm-up's plan counts too
        own_raw, own_least = _times_us(own.solve_time), _times_us(own.solve_time_min)
        rows.append(FormulationRow(
            model=model, formulation=formulation.name, scenario=formulation.scenario,
            parameters=_parameters(scenario), starts=len(results), entered=sum(r.entered for r in results),
            reached=sum(r.reached for r in results), stalled=sum(r.stalled for r in results),
            worst_margin=min((r.margin for r in results), default=math.nan),
            worst_predicted_margin=min((r.predicted_margin for r in results), default=math.nan),
            plan_entered_share=sum(r.plan_entered for r in results) / samples if samples else math.nan,
            entered_starts=[r.x0 for r in results if r.entered],
            stalled_starts=[r.x0 for r in results if r.stalled],
            unreached_starts=[r.x0 for r in results if not r.reached],
            median_us=raw[0], p99_us=raw[1], max_us=raw[2],
            min_median_us=least[0], min_p99_us=least[1], min_max_us=least[2],
            warm_up_max_us=1e6 * max((r.warm_up for r in results), default=math.nan),
            unequal_repeats=sum(not r.repeats_equal for r in results), fallbacks=sum(r.fallbacks for r in results),
            tracking_error=float(np.mean([r.tracking_error for r in results])) if results else math.nan,
            own={"x0": own.x0, "tracking_error": own.tracking_error, "margin": own.margin,
                 "predicted_margin": own.predicted_margin, "reached": own.reached, "stalled": own.stalled,
                 "median_us": own_raw[0], "p99_us": own_raw[1], "max_us": own_raw[2],
                 "min_median_us": own_least[0], "min_p99_us": own_least[1], "min_max_us": own_least[2],
                 "fallbacks": own.fallbacks},
        ))  # fmt: skip
    return ConstraintsReport(watch.machine(), seed, duration, rows)


def format_constraints(report: ConstraintsReport) -> str:
    """The report as printed tables: the starts per formulation, then each scenario's own run."""
    length = "the scenario's duration" if report.duration is None else f"{report.duration:g} s"
    lines = [
        "cosim bench constraints: do state constraints hold from random starts? (in process, lockstep)",
        *report.machine.header(),
        f"Seeded starts (seed {report.seed}) over each model's approach region, {length} each, each run {REPEATS} "
        "times; entered: the state violated a constraint; reached: ended at the reference (within 10 % of the "
        "run's largest distance); stalled: kept out but no closer to the reference over the last 20 % of the run; "
        "plan%: share of samples whose applied plan's predicted path entered; margins are min -C over samples "
        "[C-units] (< 0: entered), the predicted paths' on the fine grid (PMPController.check_plan, after each "
        "step); solve times [us] over every sample of every start but its first (the warm-up, which has no budget: "
        f"its longest apart): raw (the first run) and per sample the smallest of the {REPEATS} identical runs.",
        "",
        f"{'model':15s} {'formulation':18s} {'starts':>6s} {'entered':>7s} {'reached':>7s} {'stalled':>7s} "
        f"{'plan%':>7s} {'margin':>8s} {'pred.':>8s} | raw: {'median':>7s} {'p99':>8s} {'max':>9s} | "
        f"min of {REPEATS}: {'median':>7s} {'p99':>8s} {'max':>9s} {'warm-up':>8s} | {'fallb':>5s} {'track':>7s}",
    ]
    for r in report.rows:
        lines.append(
            f"{r.model:15s} {r.formulation:18s} {r.starts:6d} {r.entered:7d} {r.reached:7d} {r.stalled:7d} "
            f"{100 * r.plan_entered_share:7.3f} {r.worst_margin:8.3f} {r.worst_predicted_margin:8.3f} | "
            f"{'':5s}{r.median_us:7.1f} {r.p99_us:8.1f} {r.max_us:9.1f} | {'':10s}{r.min_median_us:7.1f} "
            f"{r.min_p99_us:8.1f} {r.min_max_us:9.1f} {r.warm_up_max_us:8.1f} | {r.fallbacks:5d} {r.tracking_error:7.3f}"
        )
    lines += [
        "",
        "own run: the scenario's x0 and duration (the disk: 2 pi s from (40, 40))",
        f"{'model':15s} {'formulation':18s} {'track':>7s} {'margin':>7s} {'pred.':>7s} {'reached':>7s} "
        f"{'stalled':>7s} | raw: {'median':>7s} {'p99':>8s} {'max':>9s} | min of {REPEATS}: {'max':>9s} | "
        f"{'fallb':>5s}",
    ]
    for r in report.rows:
        o = r.own
        lines.append(
            f"{r.model:15s} {r.formulation:18s} {o['tracking_error']:7.3f} {o['margin']:7.3f} "
            f"{o['predicted_margin']:7.3f} {'yes' if o['reached'] else 'NO':>7s} "
            f"{'YES' if o['stalled'] else 'no':>7s} | "
            f"{'':5s}{o['median_us']:7.1f} {o['p99_us']:8.1f} {o['max_us']:9.1f} | {'':10s}{o['min_max_us']:9.1f} | "
            f"{o['fallbacks']:5d}"
        )
    lines += ["", "parameters as used:"]
    for r in report.rows:
        lines.append(f"  {r.model} {r.formulation}: " + "; ".join(
            ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in p.items())
            for p in r.parameters))
        for what, starts in (("entered from", r.entered_starts), ("stalled from", r.stalled_starts),
                             ("did not reach the reference from", r.unreached_starts)):
            if starts:
                shown = ", ".join("(" + ", ".join(f"{v:.3g}" for v in x0) + ")" for x0 in starts[:8])
                more = f" and {len(starts) - 8} more" if len(starts) > 8 else ""
                lines.append(f"    {what} {shown}{more}")
        if r.unequal_repeats:
            lines.append(f"    WARNING: the repeated runs of {r.unequal_repeats} starts differed (a lockstep loop must "
                         "not): their smallest times mix two loops")
    return "\n".join(lines)
