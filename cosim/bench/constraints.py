"""``cosim bench constraints``: do state constraints hold, from starts no one tuned for?

For each model with a state constraint (the paper's Lotka-Volterra disk, a vehicle passing a
circular obstacle, a crane with a swing limit) and each formulation (the keep-out rule's
quadratic and barrier; for the disk also the paper's Gaussian, fast and feasible), a seeded
set of random starts spread over the approach region is run closed loop in process. Per
formulation: starts that entered, the worst margin of the state and of the predicted paths,
median / p99 / max solve time over every sample of every start, fallbacks, tracking error.
Plus each formulation's run of the scenario itself (for the disk: the paper's 2 pi s from
(40, 40)).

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
from controller.closed_loop import simulate
from controller.result import Controller
from cosim.bench.common import LoadWatch, Machine, bench_map
from cosim.scenario import Scenario, load_scenario
from cosim.scenario.load import scenario_from_mapping
from plants.spec import open_plant

#: Starts per model and formulation, by default.
STARTS = 200
#: Seed of the start sets.
SEED = 11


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
}


@dataclass(frozen=True, eq=False)
class StartRow:
    """One closed loop from one start.

    Attributes
    ----------
    x0 : list of float
    entered : bool
        Some sample's state violated a constraint.
    margin : float
        ``min_k -max_i C_i(x_k)`` of the state [C-units].
    predicted_margin : float
        The same along every predicted path, finely evaluated.
    tracking_error : float
    fallbacks : int
    solve_time : ndarray, shape (K,)
        Every sample's solve time [s] (for the statistics over all starts).
    """

    x0: list[float]
    entered: bool
    margin: float
    predicted_margin: float
    tracking_error: float
    fallbacks: int
    solve_time: np.ndarray


def start_row(scenario: Scenario, overrides: dict[str, Any], controller: Controller | None = None) -> StartRow:
    """Run ``scenario`` with ``overrides`` (e.g. ``{"run.x0": [...]}``) closed loop in process.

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
    controller.reset()
    with open_plant(run.plant, run.base_dir) as plant:
        loop = simulate(controller, plant, run.x0, run.duration, run.Ts)
    m = loop.metrics
    return StartRow(x0=run.x0.tolist(), entered=m.violations > 0, margin=m.constraint_margin,
                    predicted_margin=m.predicted_margin, tracking_error=m.tracking_error, fallbacks=m.fallbacks,
                    solve_time=loop.solve_time)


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
    worst_margin, worst_predicted_margin : float
        Worst over the starts of the state's and the predicted paths' margin [C-units].
    entered_starts : list of list of float
        The starts that entered.
    median_us, p99_us, max_us : float
        Solve time over every sample of every start [us].
    fallbacks : int
        Over every start.
    tracking_error : float
        Mean over the starts.
    own : dict
        The scenario's own run (its x0 and duration): tracking_error, margin, predicted_margin,
        median_us, p99_us, max_us, fallbacks.
    """

    model: str
    formulation: str
    scenario: str
    parameters: list[dict[str, Any]]
    starts: int
    entered: int
    worst_margin: float
    worst_predicted_margin: float
    entered_starts: list[list[float]]
    median_us: float
    p99_us: float
    max_us: float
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
    t = times[np.isfinite(times)] * 1e6
    return float(np.median(t)), float(np.percentile(t, 99)), float(t.max())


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
        times = np.concatenate([r.solve_time for r in results]) if results else np.zeros(0)
        median, p99, worst = _times_us(times) if times.size else (math.nan,) * 3
        own_median, own_p99, own_max = _times_us(own.solve_time)
        rows.append(FormulationRow(
            model=model, formulation=formulation.name, scenario=formulation.scenario,
            parameters=_parameters(scenario), starts=len(results), entered=sum(r.entered for r in results),
            worst_margin=min((r.margin for r in results), default=math.nan),
            worst_predicted_margin=min((r.predicted_margin for r in results), default=math.nan),
            entered_starts=[r.x0 for r in results if r.entered],
            median_us=median, p99_us=p99, max_us=worst, fallbacks=sum(r.fallbacks for r in results),
            tracking_error=float(np.mean([r.tracking_error for r in results])) if results else math.nan,
            own={"x0": own.x0, "tracking_error": own.tracking_error, "margin": own.margin,
                 "predicted_margin": own.predicted_margin, "median_us": own_median, "p99_us": own_p99,
                 "max_us": own_max, "fallbacks": own.fallbacks},
        ))  # fmt: skip
    return ConstraintsReport(watch.machine(), seed, duration, rows)


def format_constraints(report: ConstraintsReport) -> str:
    """The report as a printed table."""
    length = "the scenario's duration" if report.duration is None else f"{report.duration:g} s"
    lines = [
        "cosim bench constraints: do state constraints hold from random starts? (in process, lockstep)",
        *report.machine.header(),
        f"Seeded starts (seed {report.seed}) over each model's approach region, {length} each; margins are "
        "min -C over samples [C-units] (< 0: entered), the predicted paths' evaluated finely; times over every "
        "sample of every start; 'own run' is the scenario's x0 and duration (the disk: 2 pi s from (40, 40)).",
        "",
        f"{'model':15s} {'formulation':18s} {'starts':>6s} {'entered':>7s} {'margin':>8s} {'pred.':>8s} "
        f"{'median':>8s} {'p99':>8s} {'max':>9s} {'fallb':>5s} {'track':>7s} | own run: {'track':>7s} "
        f"{'margin':>7s} {'pred.':>7s} {'median':>7s} {'p99':>7s} {'max':>8s} {'fallb':>5s}",
    ]
    for r in report.rows:
        o = r.own
        lines.append(
            f"{r.model:15s} {r.formulation:18s} {r.starts:6d} {r.entered:7d} {r.worst_margin:8.3f} "
            f"{r.worst_predicted_margin:8.3f} {r.median_us:8.1f} {r.p99_us:8.1f} {r.max_us:9.1f} {r.fallbacks:5d} "
            f"{r.tracking_error:7.3f} | {'':9s}{o['tracking_error']:7.3f} {o['margin']:7.3f} "
            f"{o['predicted_margin']:7.3f} {o['median_us']:7.1f} {o['p99_us']:7.1f} {o['max_us']:8.1f} "
            f"{o['fallbacks']:5d}"
        )
    lines += ["", "times in us; parameters as used:"]
    for r in report.rows:
        lines.append(f"  {r.model} {r.formulation}: " + "; ".join(
            ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in p.items())
            for p in r.parameters))
        if r.entered_starts:
            shown = ", ".join("(" + ", ".join(f"{v:.3g}" for v in x0) + ")" for x0 in r.entered_starts[:8])
            more = f" and {len(r.entered_starts) - 8} more" if len(r.entered_starts) > 8 else ""
            lines.append(f"    entered from {shown}{more}")
    return "\n".join(lines)

