"""``cosim bench solver | table3 | stability | constraints | budget``: the command line of the benchmarks, each printing a table."""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from cosim.bench.common import to_json
from cosim.commands._arguments import positive_duration, positive_int


def _write_json(path: str | None, text: str) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n", encoding="utf-8")


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _ints(text: str) -> list[int]:
    try:
        values = [int(v) for v in _names(text)]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers, got {text!r}") from exc
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers >= 1, got {text!r}")
    return values


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in _names(text)]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be comma-separated numbers, got {text!r}") from exc
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"must be comma-separated positive numbers, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim bench``."""
    subs = parser.add_subparsers(dest="bench", required=True, metavar="BENCH")
    about = "our PMP solver vs solve_bvp, CasADi SQP multiple shooting and do-mpc (IPOPT); scaling; many starts"
    solver = subs.add_parser("solver", help=about, description=about)
    solver.add_argument("--duration", type=positive_duration, default=20.0, help="closed-loop time [s] (20)")
    solver.add_argument("--slow-duration", type=positive_duration, default=2 * math.pi,
                        help="cap for solve_bvp [s] (2 pi)")
    solver.add_argument("--methods", type=_names, help="comma-separated subset of pmp,pmp-feasible,solve_bvp,"
                        "casadi-sqp-ms10,do-mpc (default: all)")
    solver.add_argument("--nx", type=_ints, default=[2, 4, 8, 16], help="scaling: states of the chain (2,4,8,16)")
    solver.add_argument("--steps", type=_ints, default=[10, 20, 50, 100], help="scaling: horizon steps (10,20,50,100)")
    solver.add_argument("--scaling-duration", type=positive_duration, default=0.3, help="per scaling cell [s] (0.3)")
    solver.add_argument("--starts-duration", type=positive_duration, default=0.3, help="per initial state [s] (0.3)")
    solver.add_argument("--starts-rings", type=_floats, help="ring radii around the disk centre (10,20,40)")
    solver.add_argument("--starts-angles", type=int, default=8, help="starts per ring (8)")
    solver.add_argument("--keep-cache", action="store_true", help="reuse built solvers (build times then exclude gcc)")
    solver.add_argument("--json", action="store_true", help="print JSON instead of the table")
    solver.add_argument("--save-json", metavar="FILE", help="also write the JSON to FILE")

    table3 = subs.add_parser("table3", help="the paper's Table 3 side by side, logs, Figures 2-6")
    table3.add_argument("--duration", type=positive_duration, help="closed-loop time of every run [s] (scenario's)")
    table3.add_argument("--slow-duration", type=positive_duration,
                        help="cap of the slowest methods [s] (IP-10: 1, NM-10: 0.2)")
    table3.add_argument("--methods", type=_names, help="comma-separated subset of the methods")
    table3.add_argument("--scenarios", type=_names, help="comma-separated subset of paper,paper_unconstrained,"
                        "paper_literal,paper_literal_unconstrained")
    table3.add_argument("--out", default=os.path.join("logs", "bench"), help="folder of the MCAP logs (logs/bench)")
    table3.add_argument("--figures", help="folder of the PNG figures (<out>/figures)")
    table3.add_argument("--workers", type=positive_int, help="runs at once on the sweep engine (Ray; default 1)")
    table3.add_argument("--json", action="store_true", help="print JSON instead of the table")
    table3.add_argument("--save-json", metavar="FILE", help="also write the JSON to FILE")

    stability = subs.add_parser("stability", help="Section 5: terminal weight P against limsup ||x - x_ref||")
    stability.add_argument("--p", type=_floats, default=[0.01, 0.1, 1.0, 10.0, 100.0, 1000.0],
                           help="terminal weights p, P = p I (0.01,...,1000)")
    stability.add_argument("--duration", type=positive_duration, help="closed-loop time [s] (scenario's, 10)")
    stability.add_argument("--plot", default=os.path.join("logs", "bench", "stability.png"),
                           help="PNG of the sweep (logs/bench/stability.png)")
    stability.add_argument("--workers", type=positive_int, help="runs at once on the sweep engine (Ray; default 1)")
    stability.add_argument("--json", action="store_true", help="print JSON instead of the table")
    stability.add_argument("--save-json", metavar="FILE", help="also write the JSON to FILE")

    budget = subs.add_parser("budget", help="the cost of a work unit on this machine, and the budget checked")
    budget.add_argument("--starts", type=positive_int, default=12, help="random starts per model (12)")
    budget.add_argument("--seed", type=int, default=11, help="seed of the start sets (11)")
    budget.add_argument("--models", type=_names, help="comma-separated subset of the constraint benchmark's models")
    budget.add_argument("--json", action="store_true", help="print JSON instead of the table")
    budget.add_argument("--save-json", metavar="FILE", help="also write the JSON to FILE")

    constraints = subs.add_parser("constraints", help="state constraints from random starts: entered, margins, times")
    constraints.add_argument("--starts", type=positive_int, default=200,
                             help="random starts per model (200; each run twice)")
    constraints.add_argument("--seed", type=int, default=11, help="seed of the start sets (11)")
    constraints.add_argument("--duration", type=positive_duration, help="closed-loop time per start [s] (scenario's)")
    constraints.add_argument("--own-duration", type=positive_duration,
                             help="closed-loop time of each scenario's own run [s] (scenario's: 2 pi s for the disk)")
    constraints.add_argument("--models", type=_names,
                             help="comma-separated subset of lotka_volterra,vehicle,crane,unicycle")
    constraints.add_argument("--workers", type=positive_int, help="starts at once on the sweep engine (Ray; default 1)")
    constraints.add_argument("--json", action="store_true", help="print JSON instead of the table")
    constraints.add_argument("--save-json", metavar="FILE", help="also write the JSON to FILE")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim bench``."""
    if args.bench == "solver":
        from cosim.bench.solver import format_solver, ring_starts, run_solver

        starts = ring_starts(args.starts_rings or (10.0, 20.0, 40.0), max(args.starts_angles, 1))
        report = run_solver(duration=args.duration, slow_duration=args.slow_duration, methods=args.methods,
                            nx_values=args.nx, steps_values=args.steps, scaling_duration=args.scaling_duration,
                            starts=starts, starts_duration=args.starts_duration, fresh_cache=not args.keep_cache)
        text = format_solver(report)
    elif args.bench == "table3":
        from cosim.bench.table3 import format_table3, run_table3

        figures = args.figures or os.path.join(args.out, "figures")
        report = run_table3(args.out, figures, duration=args.duration, slow_duration=args.slow_duration,
                            methods=args.methods, scenarios=args.scenarios, workers=args.workers)
        text = format_table3(report)
    elif args.bench == "budget":
        from cosim.bench.budget import format_budget, run_budget

        report = run_budget(args.starts, args.seed, args.models)
        text = format_budget(report)
    elif args.bench == "constraints":
        from cosim.bench.constraints import format_constraints, run_constraints

        report = run_constraints(max(args.starts, 1), args.seed, args.duration, args.models, args.own_duration,
                                 workers=args.workers)
        text = format_constraints(report)
    else:
        from cosim.bench.stability import format_stability, run_stability

        report = run_stability(args.p, duration=args.duration, plot=args.plot, workers=args.workers)
        text = format_stability(report)
    data = to_json(report)
    _write_json(args.save_json, data)
    print(data if args.json else text)
    return 0
