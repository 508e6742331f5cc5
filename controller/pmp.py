"""The PMP-NMPC controller (Algorithm 1) on the compiled multiple-shooting solver."""
from __future__ import annotations

import numpy as np

from controller.compiled import HOLD, MODE_CODES, CandidateReport, CompiledSolver
from controller.derivation import PMPEquations, derive
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult


class PMPController:
    """Receding-horizon control by solving the TPBVP (20) every sample.

    Derivation and compilation happen here, before the first sample; :meth:`step` is one
    foreign call on a preallocated buffer.

    Parameters
    ----------
    problem : OptimalControlProblem
    options : SolverOptions, optional
    """

    def __init__(self, problem: OptimalControlProblem, options: SolverOptions | None = None) -> None:
        self.problem = problem
        self.options = options or SolverOptions()
        self.equations: PMPEquations = derive(problem, self.options)
        self._solver = CompiledSolver(self.equations, problem.horizon_steps)
        nx, nu, nc, n = problem.nx, problem.nu, self.equations.nc, problem.horizon_steps
        buffer, o = self._solver.buffer, self._solver.layout.offsets
        buffer[o["B_TS"]] = problem.Ts
        buffer[o["B_SUBSTEPS"]] = self.options.substeps
        buffer[o["B_EVAL_SUBSTEPS"]] = self.options.eval_substeps
        buffer[o["B_TOL"]] = self.options.tolerance
        buffer[o["B_MAX_ITER"]] = self.options.max_iterations
        buffer[o["B_MAX_HALV"]] = self.options.max_halvings
        buffer[o["B_TIME_BUDGET"]] = self.options.time_budget
        buffer[o["B_MODE"]] = MODE_CODES.index(self.options.mode)
        buffer[o["B_HOM_STEPS"]] = self.options.homotopy_steps
        buffer[o["B_NEAR"]] = self.options.candidate_margin
        buffer[o["B_RESET"]] = 1.0
        self._o = o
        self._x_k = self._solver.view("O_XK", nx)
        self._u0 = self._solver.view("O_U0", nu)
        self._nodes = self._solver.view("O_S", (n + 1) * 2 * nx).reshape(n + 1, 2 * nx)
        self._u_nodes = self._solver.view("O_U", (n + 1) * nu).reshape(n + 1, nu)
        self._x_ref = self._solver.view("O_XREF", nx)
        self._constraint = self._solver.view("O_CK", nc)
        self._grid = problem.Ts * np.arange(n + 1)
        self.last: ControlResult | None = None

    def reset(self) -> None:
        """Forget the warm starts; the next sample starts cold."""
        self._solver.buffer[self._o["B_RESET"]] = 1.0
        self.last = None

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Control to hold over ``[t, t + Ts)`` for the state ``x`` (nx,) measured at ``t`` [s]."""
        buffer, o = self._solver.buffer, self._o
        buffer[o["B_T"]] = t
        self._x_k[:] = x
        self._solver.solve()
        nx = self.problem.nx
        status, candidate = self._solver.status(), self._solver.candidate()
        result = ControlResult(
            u=self._u0.copy(),
            status=status,
            message=self._message(status, candidate),
            iterations=int(buffer[o["B_ITER"]]),
            residual=float(buffer[o["B_RESIDUAL"]]),
            solve_time_ns=int(buffer[o["B_SOLVE_NS"]]),
            fallback=bool(buffer[o["B_FALLBACK"]]),
            cost=float(buffer[o["B_COST"]]),
            candidate=candidate,
            t=t + self._grid,
            x=self._nodes[:, :nx].copy(),
            lam=self._nodes[:, nx:].copy(),
            u_hat=self._u_nodes.copy(),
            x_ref=self._x_ref.copy(),
            constraint=self._constraint.copy(),
            predicted_margin=float(buffer[o["B_PRED_MARGIN"]]),
        )
        self.last = result
        return result

    def candidate_report(self) -> dict[str, CandidateReport]:
        """What the last :meth:`step` did with each candidate start, by name."""
        return self._solver.candidate_report()

    def _message(self, status: str, candidate: str) -> str:
        if candidate == HOLD:
            return f"no usable root ({status}); holding the shifted previous solution"
        if self.options.mode != "feasible":
            return f"{candidate} start {status}"
        report = self.candidate_report()
        parts = []
        for name, row in report.items():
            if row.usable:
                parts.append(f"{name}: cost {row.cost:.6g}, margin {row.margin:.3g}, {row.iterations} it")
            elif row.tried:
                parts.append(f"{name}: {row.status} or same root")
        why = "cheapest feasible" if report[candidate].margin >= 0 else "no feasible root; least violation"
        return f"{candidate} won ({why}); " + "; ".join(parts)
