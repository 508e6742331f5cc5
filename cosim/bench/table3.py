"""``cosim bench table3``: the paper's Table 3 side by side with ours, every method logged.

Each method runs the closed loop of each reading of the example (feed-forward ``u_ref`` /
``u_ref = 0`` as printed), with and without the disk penalty. Every run is written to MCAP
(``<out>/<scenario>/<method>.mcap``: what ``cosim replay`` and ``cosim plot`` read), and the
paper's Figures 2-6 are drawn from those logs. The runs are tasks of the sweep engine
(:func:`cosim.sweep.parallel_map`): one at a time by default, ``--workers N`` at once.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from cosim.bench.common import (
    BASELINE,
    PMP_METHODS,
    LoadWatch,
    Machine,
    MethodRow,
    bench_map,
    fmt,
    ratio,
    run_method,
)
from cosim.errors import ConfigError
from cosim.scenario import load_scenario
from cosim.uncertainty import open_scenario_plant

#: The four readings: (scenario, what it is).
VARIANTS = (
    ("paper", "feed-forward u_ref, disk penalty (the reading that reproduces the paper)"),
    ("paper_unconstrained", "feed-forward u_ref, no penalty"),
    ("paper_literal", "u_ref = 0 as printed, disk penalty"),
    ("paper_literal_unconstrained", "u_ref = 0 as printed, no penalty"),
)
#: Table 3 of the paper (MATLAB, Xeon W-2123 3.6 GHz): column -> (mean, max, SD [ms], tracking error).
PAPER = {
    "PMP": (4.5, 14.6, 0.25, 0.173),
    "SQP-1": (7.2, 28.7, 1.4, 0.376),
    "IP-1": (6.3, 33.3, 1.5, 0.375),
    "NM-1": (15.6, 72.0, 1.6, 0.376),
    "SQP-10": (19.4, 273.8, 18.8, 0.201),
    "IP-10": (21.7, 373.1, 19.3, 0.200),
    "NM-10": (198.6, 464.2, 52.6, 0.214),
}
#: Default duration caps [s] of the slowest methods (tens to hundreds of ms per sample).
SLOW_CAPS = {"IP-10": 1.0, "NM-10": 0.2}
#: Keep-out rows: our PMP on the scenario that holds the reading's disk with the keep-out rule
#: (controller/keepout.py; feasible-first roots), beside the paper's formulation.
KEEPOUT = {"paper": "paper_keepout"}
KEEPOUT_METHOD = "pmp-keepout"
#: Methods overlaid in Fig. 5 (the paper's: PMP, SQP-1, SQP-10), when they ran.
FIG5_METHODS = ("pmp", "pmp-feasible", "pmp-keepout", "solve_bvp", "SQP-1", "SQP-10", "casadi-sqp-ms10", "do-mpc")


def table3_methods(horizon_steps: int = 10) -> tuple[str, ...]:
    """Our PMP (fast, feasible), PMP by solve_bvp, the direct methods in Table 3's order, then do-mpc."""
    from controller.direct import direct_method_names, peer_method_names

    return (*PMP_METHODS, *direct_method_names(horizon_steps), *peer_method_names())


def paper_column(method: str) -> str | None:
    """The column of the paper's Table 3 a method is compared with (its PMP is bvp5c)."""
    if method in PMP_METHODS or method == KEEPOUT_METHOD:
        return "PMP"
    return method if method in PAPER else None


@dataclass(frozen=True)
class Table3Row:
    """One method on one reading, the paper's numbers beside ours.

    Attributes
    ----------
    ours : MethodRow
    paper_column : str or None
        The column of the paper's Table 3 compared with (None: not in the paper).
    paper_mean_ms, paper_max_ms, paper_sd_ms, paper_tracking_error : float
        NaN when not in the paper.
    log : str
        The MCAP file of the run.
    """

    ours: MethodRow
    paper_column: str | None
    paper_mean_ms: float
    paper_max_ms: float
    paper_sd_ms: float
    paper_tracking_error: float
    log: str


@dataclass(frozen=True)
class VariantTable:
    """Table 3 for one reading of the example."""

    scenario: str
    description: str
    rows: list[Table3Row]


@dataclass(frozen=True)
class Table3Report:
    """Everything ``cosim bench table3`` measured and wrote."""

    machine: Machine
    tables: list[VariantTable]
    figures: list[str]


def run_table3(out: str | os.PathLike[str], figures: str | os.PathLike[str] | None, *,
               duration: float | None = None, slow_duration: float | None = None,
               methods: Sequence[str] | None = None, scenarios: Sequence[str] | None = None,
               workers: int | None = None) -> Table3Report:
    """Run every method on every reading, log each run, draw the figures.

    Parameters
    ----------
    out : path
        Folder of the MCAP logs (``<out>/<scenario>/<method>.mcap``).
    figures : path or None
        Folder of the PNG figures (None: none drawn).
    duration : float, optional
        Closed-loop time of every run [s]; default the scenario's (2 pi s).
    slow_duration : float, optional
        Cap of the slow methods [s]; default :data:`SLOW_CAPS`.
    methods : sequence of str, optional
        Subset of :func:`table3_methods`; our PMP is always run (every ratio is to it).
    scenarios : sequence of str, optional
        Subset of :data:`VARIANTS`' scenario names.
    workers : int, optional
        Runs at once, on the sweep engine (default 1: one at a time, timings as committed).
    """

    known = dict(VARIANTS)
    chosen_scenarios = list(scenarios or known)
    unknown = [s for s in chosen_scenarios if s not in known]
    if unknown:
        raise ConfigError(f"unknown table3 scenario(s) {', '.join(unknown)}; choose from {', '.join(known)}")
    watch = LoadWatch()
    plans = []
    for name in chosen_scenarios:
        scenario = load_scenario(name)
        allowed = table3_methods(scenario.problem.horizon_steps)
        keepout = KEEPOUT.get(name)
        chosen = list(methods or (*allowed[:len(PMP_METHODS)], *([KEEPOUT_METHOD] if keepout else ()),
                                  *allowed[len(PMP_METHODS):]))
        allowed = (*allowed, *([KEEPOUT_METHOD] if keepout else ()))
        bad = [m for m in chosen if m not in allowed]
        if bad:
            raise ConfigError(f"unknown table3 method(s) {', '.join(bad)}; choose from {', '.join(allowed)}")
        if BASELINE not in chosen:
            chosen.insert(0, BASELINE)
        lengths = [min(duration or scenario.duration, slow_duration or SLOW_CAPS[m]) if m in SLOW_CAPS
                   else duration or scenario.duration for m in chosen]
        plans.append((name, list(zip(chosen, lengths))))
    jobs = [(name, method, length) for name, cases in plans for method, length in cases]
    done = iter(bench_map(table3_run, jobs, workers, watch))
    tables = []
    for name, cases in plans:
        folder = Path(out) / name
        folder.mkdir(parents=True, exist_ok=True)
        made = [next(done) for _ in cases]
        base_ms = next(row.mean_ms for row, _ in made if row.method == BASELINE)
        rows = []
        for row, log in made:
            path = folder / f"{row.method}.mcap"
            path.write_bytes(log)
            column = paper_column(row.method)
            paper = PAPER.get(column or "", (math.nan,) * 4)
            mean_ratio = row.mean_ms / base_ms if base_ms > 0 else math.nan
            rows.append(Table3Row(replace(row, mean_ratio=mean_ratio), column, *paper, str(path)))
        tables.append(VariantTable(name, known[name], rows))
    drawn = draw_figures(tables, figures) if figures is not None else []
    return Table3Report(watch.machine(), tables, drawn)


def table3_run(job: tuple[str, str, float]) -> tuple[MethodRow, bytes]:
    """One case of the table on a worker: ``(scenario, method, duration)`` -> its row (ratio
    unset: the driver takes it against the baseline) and its MCAP log's bytes."""
    from cosim.log.writer import run_metadata, write_closed_loop

    name, method, length = job
    # The keep-out row: the keep-out scenario's problem and solver, feasible-first.
    scenario = load_scenario(KEEPOUT[name] if method == KEEPOUT_METHOD else name)
    timed = run_method("pmp-feasible" if method == KEEPOUT_METHOD else method, scenario.problem, scenario.solver,
                       lambda: open_scenario_plant(scenario), scenario.x0, length)
    timed = dataclasses.replace(timed, method=method)
    with tempfile.TemporaryDirectory(prefix="cosim-table3-") as tmp:
        path = Path(tmp) / f"{method}.mcap"
        write_closed_loop(path, method, scenario.Ts, timed.result,
                          metadata=run_metadata(scenario, "inprocess", bench="table3", method=method),
                          scenario_toml=scenario.source_text, scenario_resolved=scenario.resolved())
        return MethodRow.of(timed, math.nan), path.read_bytes()


def draw_figures(tables: Sequence[VariantTable], folder: str | os.PathLike[str]) -> list[str]:
    """Figures 2-4 and 6 of our PMP and Fig. 5 (several methods' phase planes) from the logs.

    Drawn for the first reading run (``paper`` when it ran).
    """
    import matplotlib.pyplot as plt

    from cosim.log.plot import phase_plane, write_figures
    from cosim.log.reader import read_log

    table = next((t for t in tables if t.scenario == "paper"), tables[0])
    logs = {row.ours.method: row.log for row in table.rows}
    paths = write_figures([read_log(logs[BASELINE])], folder)
    overlay = [read_log(logs[m]) for m in FIG5_METHODS if m in logs]
    fig = phase_plane(overlay)
    path = os.path.join(os.fspath(folder), "fig5_phase_plane_methods.png")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return [*paths, path]


def format_table3(report: Table3Report) -> str:
    """The report as printed tables."""
    lines = ["cosim bench table3: the paper's Table 3 (MATLAB, Xeon W-2123) beside ours", *report.machine.header(),
             "Every method: the scenario's model, cost, penalty and references; the same plant (error-controlled "
             "dop853); RK4 grid of 2 steps per Ts; warm start = previous solution shifted by Ts; optimisers at their "
             "library defaults (SLSQP, trust-constr, Nelder-Mead, IPOPT, sqpmethod), nothing tuned per method.",
             "Times in ms per sample; 'paper' columns are Table 3's (its PMP is bvp5c, compared with all three PMP "
             "rows); ratio = our mean / our pmp mean, same run; margin = min over samples of -C(x) (< 0: inside "
             "the disk, inf: no constraint).", ""]
    for table in report.tables:
        lines.append(f"== {table.scenario}: {table.description}")
        lines.append(f"{'method':18s} {'dur s':>6s} {'mean':>8s} {'max':>8s} {'SD':>8s} {'track err':>9s} | "
                     f"{'paper':>6s} {'mean':>6s} {'max':>6s} {'SD':>5s} {'err':>6s} | {'median':>8s} {'p99':>8s} "
                     f"{'fallb':>5s} {'!conv':>5s} {'margin':>7s} {'ratio':>8s} {'optim':>8s} {'ratio':>8s}")
        base_ms = next(row.ours.mean_ms for row in table.rows if row.ours.method == BASELINE)
        for row in table.rows:
            r = row.ours
            lines.append(
                f"{r.method:18s} {r.duration_s:6.3g} {fmt(r.mean_ms, 8)} {fmt(r.max_ms, 8)} {fmt(r.sd_ms, 8)} "
                f"{fmt(r.tracking_error, 9)} | {row.paper_column or '-':>6s} {fmt(row.paper_mean_ms, 6, 1)} "
                f"{fmt(row.paper_max_ms, 6, 1)} {fmt(row.paper_sd_ms, 5, 2)} {fmt(row.paper_tracking_error, 6)} | "
                f"{fmt(r.median_ms, 8)} {fmt(r.p99_ms, 8)} {r.fallbacks:5d} {r.not_converged:5d} "
                f"{fmt(r.constraint_margin, 7)} {r.mean_ratio:7.1f}x {fmt(r.optimizer_mean_ms, 8)} "
                f"{ratio(r.optimizer_mean_ms, base_ms)}")
        lines.append("")
    lines.append(f"logs: {', '.join(sorted({os.path.dirname(os.path.dirname(r.log)) for t in report.tables for r in t.rows}))}"
                 "  (cosim replay / cosim plot read them)")
    if report.figures:
        lines.append("figures: " + ", ".join(os.path.basename(p) for p in report.figures))
    return "\n".join(lines)
