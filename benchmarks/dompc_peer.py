"""do-mpc beside our PMP solver on the paper's scenario, in one process and one run.

1. Each controller runs the ``paper`` scenario's closed loop from its x0 = (40, 40) against the
   scenario's own plant (``plants.spec.open_plant``: dop853 at rtol = atol = 1e-10) for 2 pi s
   (``--duration``): our PMP in fast and feasible mode (at the default work budget and without
   it, :data:`METHODS`) and do-mpc as ``cosim bench`` builds it
   (``make_direct_controller("do-mpc", ...)``). do-mpc's time is ``make_step`` (what its user
   waits for) and, apart, the IPOPT call inside it (CasADi's ``t_wall_total``).
2. do-mpc's own log of every sample (its default, which :class:`DoMPCController` clears before
   each step, outside the timed call): a controller keeping it and one clearing it step
   alternately on the states of run 1, so that both see the same problems and the same load;
   the table gives the median extra ``make_step`` time of the kept log per quarter of the run.

Run: ``python benchmarks/dompc_peer.py > benchmarks/dompc_peer.txt``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as ``cosim bench``: before numpy and casadi load

import time  # noqa: E402

import numpy as np  # noqa: E402

from cosim.inprocess import closed_loop  # noqa: E402
from cosim.log.rows import RunLog  # noqa: E402
from controller.direct.do_mpc import DoMPCController  # noqa: E402
from cosim.bench.common import LoadWatch, make_method  # noqa: E402
from cosim.scenario import load_scenario  # noqa: E402
from plants.spec import open_plant  # noqa: E402

#: The disk of the paper's constraint (23): centre and radius.
DISK_CENTRE, DISK_RADIUS = np.array([100.0, 51.5]), 5.0


#: Rows of the table: name -> (bench method, solver options replaced). The last row is feasible
#: mode without the work budget (0.5 Ts by default): the Gaussian's feasible search needs up to
#: ~1 ms a sample here, more than the budget, within which the state enters the disk.
METHODS = {"pmp": ("pmp", {}), "pmp-feasible": ("pmp-feasible", {}),
           "pmp-feas-nobud": ("pmp-feasible", {"time_budget": 0.0}), "do-mpc": ("do-mpc", {})}


def run(method: str, scenario, duration: float, **options) -> tuple[RunLog, float]:
    """Build bench method ``method`` (its solver options replaced by ``options``) and run it closed
    loop; returns the run and the build time [s]."""
    start = time.perf_counter()
    controller = make_method(method, scenario.problem, dataclasses.replace(scenario.solver, **options))
    built = time.perf_counter() - start
    with open_plant(scenario.plant, scenario.base_dir) as plant:
        return closed_loop(controller, plant, np.asarray(scenario.x0, dtype=float), duration, scenario.Ts), built


def row(name: str, result: RunLog, build_s: float, pmp_mean: float) -> str:
    """One line of the table; times in microseconds."""
    s, m = result.solve_time * 1e6, result.metrics
    ipopt = np.array([r.optimizer_time_ns for r in result.results]) * 1e-3
    has_ipopt = bool(np.all(np.isfinite(ipopt)))
    distance = float(np.min(np.linalg.norm(result.x - DISK_CENTRE, axis=1)))
    cells = [f"{name:14s}", f"{s.mean():9.1f}", f"{np.median(s):9.1f}", f"{np.percentile(s, 99):9.1f}",
             f"{s.max():9.1f}", f"{ipopt.mean():9.1f}" if has_ipopt else f"{'-':>9s}",
             f"{np.median(ipopt):9.1f}" if has_ipopt else f"{'-':>9s}", f"{s.mean() / pmp_mean:8.1f}x",
             f"{ipopt.mean() / pmp_mean:8.1f}x" if has_ipopt else f"{'-':>9s}", f"{m.tracking_error:7.3f}",
             f"{m.constraint_margin:+7.3f}", f"{distance:6.3f}", f"{m.fallbacks:5d}", f"{m.not_converged:5d}",
             f"{build_s:6.2f}"]
    return " ".join(cells)


def log_study(problem, options, result: RunLog) -> tuple[list[float], bool]:
    """Median extra make_step [us] of do-mpc's kept log per quarter, stepping on ``result``'s states.

    Also returns whether both controllers gave the same controls (the log must not matter).
    """
    kept = DoMPCController(problem, options=options, keep_history=True)
    cleared = DoMPCController(problem, options=options)
    extra, same = np.empty(len(result.t) - 1), True
    for k, (t, x) in enumerate(zip(result.t[:-1], result.x[:-1])):
        pair = (kept, cleared) if k % 2 else (cleared, kept)  # alternate who goes first
        a, b = (c.step(float(t), x) for c in pair)
        by = {id(pair[0]): a, id(pair[1]): b}
        extra[k] = (by[id(kept)].solve_time_ns - by[id(cleared)].solve_time_ns) * 1e-3
        same = same and bool(np.allclose(a.u, b.u, rtol=1e-9, atol=1e-9))
    return [float(np.median(q)) for q in np.array_split(extra, 4)], same


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2 * math.pi, help="closed-loop time [s] (2 pi)")
    args = parser.parse_args()
    watch = LoadWatch()
    scenario = load_scenario("paper")
    problem, options = scenario.problem, scenario.solver
    runs = {}
    for name, (method, replaced) in METHODS.items():
        runs[name] = run(method, scenario, args.duration, **replaced)
        watch.sample()
    extra, same = log_study(problem, options, runs["do-mpc"][0])
    machine = watch.machine()
    means = {name: float(np.mean(result.solve_time)) * 1e6 for name, (result, _) in runs.items()}
    medians = {name: float(np.median(result.solve_time)) * 1e6 for name, (result, _) in runs.items()}
    dompc = runs["do-mpc"][0]
    ipopt = np.array([r.optimizer_time_ns for r in dompc.results]) * 1e-3
    print(f"do-mpc beside our PMP: scenario 'paper' closed loop from x0 = (40, 40), {args.duration:g} s, "
          f"{len(dompc.solve_time)} samples each, in one process")
    print(*machine.header(), sep="\n")
    print()
    print(f"1. {'method':14s} {'mean':>9s} {'median':>9s} {'p99':>9s} {'max':>9s} {'IPOPT mn':>9s} {'IPOPT md':>9s} "
          f"{'ratio':>8s} {'IPOPT rt':>9s} {'track':>7s} {'margin':>7s} {'min d':>6s} {'fallb':>5s} {'!conv':>5s} "
          f"{'build':>6s}")
    for name, (result, build_s) in runs.items():
        print("   " + row(name, result, build_s, means["pmp"]))
    print("times per sample in us: the controller's call (do-mpc: make_step, what its user waits for); IPOPT mn/md:")
    print("  mean/median of the IPOPT call alone inside make_step (CasADi's t_wall_total); ratio, IPOPT rt: mean over")
    print("  the mean of pmp (fast mode) in this run; track: mean ||x - x_ref||; margin: min over samples of -C(x) =")
    print("  min d - 5 (negative: inside the disk); min d: min distance to the disk centre (100, 51.5); fallb:")
    print("  samples on the shifted previous solution; !conv: samples not converged; build: construction [s];")
    print("  pmp-feas-nobud: feasible mode without the work budget (time_budget = 0; the default is 0.5 Ts)")
    for ours in ("pmp", "pmp-feasible", "pmp-feas-nobud"):
        print(f"do-mpc over {ours}: make_step mean {means['do-mpc'] / means[ours]:.0f}x, median "
              f"{medians['do-mpc'] / medians[ours]:.0f}x; IPOPT alone mean {ipopt.mean() / means[ours]:.0f}x, "
              f"median {np.median(ipopt) / medians[ours]:.0f}x")
    print()
    print("2. do-mpc's own log kept (its default) vs cleared before each step, stepping alternately on run 1's states:")
    print(f"   extra make_step median per quarter of the run: {', '.join(f'{e:+.0f}' for e in extra)} us; "
          f"same controls: {same}")


if __name__ == "__main__":
    main()
