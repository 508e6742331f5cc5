"""``cosim check``: validate a scenario and check its derived PMP equations.

Runs before any process starts and on any user model: the scenario is loaded (every key
checked), its plant is opened once (an FMU's mapping checked against the controller's states
and inputs: ``cosim check --plant fmu:X.fmu`` checks a plant swap), the PMP equations are derived, the field is compared with finite differences
of the Hamiltonian and the co-state with finite differences of the optimal cost, both at
the scenario's initial state; with an EKF, its Jacobians with finite differences of its
discrete model and outputs. For each keep-out constraint (``hold = "hard"``) it reports the
penalty the keep-out rule chose, its parameters and why (controller/keepout.py).
"""
from __future__ import annotations

import argparse

import numpy as np

from cosim import jsonable

#: A derivation passes when both relative errors stay below this.
THRESHOLD = 1e-5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``cosim check [SCENARIO] [--json]``."""
    from cosim.scenario.arguments import add_scenario_arguments

    add_scenario_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def main(args: argparse.Namespace) -> int:
    """Load, derive and check; exit 0 if both checks pass, 1 otherwise."""
    from controller.check import check_costate, check_field
    from controller.derivation import derive
    from cosim.scenario.arguments import scenario_from_args
    from cosim.scenario.build import check_plant

    scenario = scenario_from_args(args)
    plant = check_plant(scenario)
    problem = scenario.problem
    costate = check_costate(problem, 0.0, scenario.x0, scenario.solver)
    field = check_field(derive(problem, scenario.solver), 0.0, scenario.x0, costate.lam0)
    ok = costate.relative_error < THRESHOLD and field.relative_error < THRESHOLD
    ekf = _check_estimator(scenario)
    ok = ok and (ekf is None or ekf < THRESHOLD)
    report = {
        "scenario": scenario.name,
        "plant": plant,
        "x0": scenario.x0.tolist(),
        "field_vs_dH": field.relative_error,
        "costate_vs_dJ": costate.relative_error,
        "lam0": costate.lam0.tolist(),
        "dJ_dx0": costate.gradient.tolist(),
        "solver_status": costate.status,
        "keep_out": [
            {"name": c.name, "formulation": c.choice.formulation, "parameters": c.choice.parameters,
             "reach": c.choice.reach, "slope": c.choice.slope, "reasons": list(c.choice.reasons)}
            for c in scenario.constraints
        ],
        "solver_mode": scenario.solver.mode,

        "ekf_jacobians_vs_differences": ekf,
        "ok": ok,
    }
    if args.json:
        print(jsonable.dumps(report, indent=2))
    else:
        np.set_printoptions(precision=8)
        print(f"scenario          {scenario.name} (valid)")
        print(f"plant             {plant} (opened; states and inputs match the controller's)")
        print(f"x0                {scenario.x0}")
        print(f"field vs dH       {field.relative_error:.2e} relative (derived x', lam' vs differences of H)")
        print(f"co-state vs dJ*   {costate.relative_error:.2e} relative (lam(t0) {costate.lam0} "
              f"vs dJ*/dx0 {costate.gradient})")
        for c in scenario.constraints:
            parameters = ", ".join(f"{k} = {v:.4g}" for k, v in c.choice.parameters.items())
            print(f"keep out {c.name:<8} {c.choice.formulation}: {parameters} (solver mode {scenario.solver.mode}, "
                  f"roots compete within {scenario.solver.candidate_margin:.3g} C-units)")
            print("\n".join(f"  because         {reason}" for reason in c.choice.reasons))

        if ekf is not None:
            print(f"EKF Jacobians     {ekf:.2e} relative (dPhi/dx, dh/dx vs differences of the RK4 step and h)")
        print("result            " + ("ok" if ok else f"FAILED (threshold {THRESHOLD:g})"))
    return 0 if ok else 1


def _check_estimator(scenario) -> float | None:
    """The EKF's derived Jacobians against finite differences at x0 and u = 0; None without an EKF."""
    from cosim.uncertainty import make_estimator

    ekf = make_estimator(scenario)
    return None if ekf is None else ekf.check_jacobians(scenario.x0, np.zeros(len(scenario.input_names)))
