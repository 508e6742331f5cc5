"""Check a scenario: its plant against the controller's model, its derived PMP equations (``cosim check``).

Runs before any process starts and on any user model: the scenario is loaded (every key
checked), its plant is opened (an FMU's mapping checked against the controller's states
and inputs: ``cosim check --plant fmu:X.fmu`` checks a plant swap) and stepped once from x0
against the controller's model, so that a mapping that pairs the wrong variables fails here;
the PMP equations are derived, the field is compared with finite differences of the
Hamiltonian and the co-state with finite differences of the optimal cost (on a grid refined
until its discretisation is below the threshold), both at the scenario's initial state; with
an EKF, its Jacobians with finite differences of its discrete model and outputs. For each
keep-out constraint (``hold = "hard"``) it reports the penalty the keep-out rule chose, its
parameters and why (controller/keepout.py). The result line names every check that failed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from controller.check import CostateCheck, FieldCheck
    from cosim.scenario import Scenario


#: A derivation passes when both relative errors stay below this.
THRESHOLD = 1e-5
#: The plant passes when its one step from x0 stays this close to the controller model's, relative
#: to the step: a plant whose parameters differ by some per cent passes, a wrong mapping does not.
PLANT_THRESHOLD = 0.1


@dataclass(frozen=True)
class CheckReport:
    """What :func:`check` found: each check's relative error, the keep-out choices and the verdict.

    Attributes
    ----------
    scenario : Scenario
    plant : str
        The plant as opened, in words (:func:`cosim.scenario.build.check_plant`).
    step : PlantStep
        The plant's step from x0 against the controller's model.
    field : FieldCheck
        The derived field against finite differences of the Hamiltonian.
    costate : CostateCheck
        The co-state at t0 against finite differences of the optimal cost.
    ekf : float or None
        The EKF's Jacobians against finite differences (relative); None without an EKF.
    failed : list of str
        One line per check over its threshold; empty when every check passes.
    """

    scenario: Scenario
    plant: str
    step: PlantStep
    field: FieldCheck
    costate: CostateCheck
    ekf: float | None
    failed: list[str]

    @property
    def ok(self) -> bool:
        """True when every check passes."""
        return not self.failed

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON data (``cosim check --json``)."""
        scenario, step, field, costate = self.scenario, self.step, self.field, self.costate
        return {
            "scenario": scenario.name,
            "plant": self.plant,
            "plant_vs_model": step.mismatch,
            "plant_vs_model_worst": {"state": step.state, "u": step.u.tolist(), "plant": step.plant, "model": step.model},
            "x0": scenario.x0.tolist(),
            "field_vs_dH": field.relative_error,
            "costate_vs_dJ": costate.relative_error,
            "costate_grids": [{"substeps": n, "costate_vs_dJ": e} for n, e in costate.errors],
            "lam0": costate.lam0.tolist(),
            "dJ_dx0": costate.gradient.tolist(),
            "solver_status": costate.status,
            "keep_out": [
                {"name": c.name, "formulation": c.choice.formulation, "parameters": c.choice.parameters,
                 "reach": c.choice.reach, "slope": c.choice.slope, "reasons": list(c.choice.reasons)}
                for c in scenario.constraints
            ],
            "solver_mode": scenario.solver.mode,

            "ekf_jacobians_vs_differences": self.ekf,
            "failed": self.failed,
            "ok": self.ok,
        }

    def in_words(self) -> str:
        """The report as ``cosim check`` prints it, one check a line."""
        scenario, field, costate = self.scenario, self.field, self.costate
        with np.printoptions(precision=8):
            lines = [
                f"scenario          {scenario.name} (valid)",
                f"plant             {self.plant}",
                f"plant vs model    {self.step.in_words()}",
                f"x0                {scenario.x0}",
                f"field vs dH       {field.relative_error:.2e} relative (derived x', lam' vs differences of H)",
            ]
            grid = ""
            if len(costate.errors) > 1:
                coarser = ", ".join(f"{e:.2e} on {n}" for n, e in costate.errors[:-1])
                grid = (f" on a grid of {costate.substeps} RK4 steps per Ts ({coarser}: the grid's discretisation, "
                        "refined away)")
            lines.append(f"co-state vs dJ*   {costate.relative_error:.2e} relative{grid} (lam(t0) {costate.lam0} "
                         f"vs dJ*/dx0 {costate.gradient})")
            for c in scenario.constraints:
                parameters = ", ".join(f"{k} = {v:.4g}" for k, v in c.choice.parameters.items())
                lines.append(f"keep out {c.name:<8} {c.choice.formulation}: {parameters} (solver mode "
                             f"{scenario.solver.mode}, roots compete within {scenario.solver.candidate_margin:.3g} C-units)")
                lines += [f"  because         {reason}" for reason in c.choice.reasons]
            if self.ekf is not None:
                lines.append(f"EKF Jacobians     {self.ekf:.2e} relative (dPhi/dx, dh/dx vs differences of the RK4 "
                             "step and h)")
        lines.append("result            " + ("ok" if self.ok else f"FAILED: {'; '.join(self.failed)}"))
        return "\n".join(lines)


def check(scenario: Scenario) -> CheckReport:
    """Open and step the scenario's plant, derive its PMP equations and check them.

    Parameters
    ----------
    scenario : Scenario

    Raises
    ------
    plants.errors.PlantError
        The plant cannot be opened as the scenario says.
    """
    from controller.check import check_costate, check_field
    from controller.derivation import derive
    from cosim.scenario.build import check_plant

    plant = check_plant(scenario)
    step = plant_step(scenario)
    problem = scenario.problem
    costate = check_costate(problem, 0.0, scenario.x0, scenario.solver)
    field = check_field(derive(problem, scenario.solver), 0.0, scenario.x0, costate.lam0)
    ekf = _check_estimator(scenario)
    failed = [f"{line} {value:.2e} >= {threshold:g}" for line, value, threshold in (
        ("plant vs model", step.mismatch, PLANT_THRESHOLD), ("field vs dH", field.relative_error, THRESHOLD),
        ("co-state vs dJ*", costate.relative_error, THRESHOLD), ("EKF Jacobians", ekf, THRESHOLD),
    ) if value is not None and not value < threshold]
    return CheckReport(scenario, plant, step, field, costate, ekf, failed)


@dataclass(frozen=True)
class PlantStep:
    """The plant's step from x0 against the controller model's, over the inputs :func:`probe_inputs` gives.

    Attributes
    ----------
    mismatch : float
        Largest ``|x_plant(Ts) - x_model(Ts)|`` of a state over the probes, relative to that
        state's largest step ``|x(Ts) - x0|`` (of either side).
    state : str
        The state where it is largest.
    u : ndarray, shape (nu,)
        The probe input there.
    plant, model : float
        That state at ``Ts`` on each side.
    """

    mismatch: float
    state: str
    u: np.ndarray
    plant: float
    model: float

    def in_words(self) -> str:
        if self.mismatch < PLANT_THRESHOLD:
            return f"{self.mismatch:.2e} relative to the step over one Ts from x0 (largest in {self.state})"
        return (f"{self.mismatch:.2e} relative to the step: MISMATCH, {self.state} is {self.plant:.8g} on the plant and "
                f"{self.model:.8g} on the controller's model one Ts after x0 with u = {self.u.tolist()}; check the "
                "[plant] states and inputs mapping, and its parameters")


def probe_inputs(problem) -> np.ndarray:
    """Inputs to step with, shape (1 + nu, nu): zero (clipped into the box), then each input moved alone.

    A move is half the box's width where both bounds are finite, else 1, so a swapped input
    mapping moves other states than the model's.
    """
    lo, hi = problem.u_min, problem.u_max
    base = np.clip(np.zeros(problem.nu), lo, hi)
    width = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (hi - lo), 1.0)
    probes = [base]
    for i in range(problem.nu):
        u = base.copy()
        u[i] = base[i] + width[i] if base[i] + width[i] <= hi[i] else base[i] - width[i]
        probes.append(u)
    return np.array(probes)


def plant_step(scenario) -> PlantStep:
    """Step the scenario's plant and the controller's model once over Ts from x0, for each probe input.

    The plant is the bare plant (no noise, disturbance or delay); the model is integrated
    as a Python plant with the plant's default tolerances.
    """
    from cosim.system import open_plant
    from plants.python_model import PythonModelPlant

    problem, x0 = scenario.problem, scenario.x0
    probes = probe_inputs(problem)
    ends = []
    with open_plant(scenario.plant, scenario.base_dir) as plant, PythonModelPlant(problem.model) as model:
        for side in (plant, model):
            rows = []
            for u in probes:
                side.reset(x0)
                rows.append(np.asarray(side.step(u, problem.Ts), dtype=float))
            ends.append(np.array(rows))
    plant_end, model_end = ends
    scale = np.maximum(np.abs(plant_end - x0).max(axis=0), np.abs(model_end - x0).max(axis=0))
    scale = np.maximum(scale, 1e-12 * (1.0 + np.abs(x0)))
    relative = np.abs(plant_end - model_end) / scale
    j, i = np.unravel_index(int(np.argmax(relative)), relative.shape)
    return PlantStep(float(relative[j, i]), scenario.state_names[i], probes[j], float(plant_end[j, i]),
                     float(model_end[j, i]))


def _check_estimator(scenario) -> float | None:
    """The EKF's derived Jacobians against finite differences at x0 and u = 0; None without an EKF."""
    from cosim.uncertainty import make_estimator

    ekf = make_estimator(scenario)
    return None if ekf is None else ekf.check_jacobians(scenario.x0, np.zeros(len(scenario.input_names)))
