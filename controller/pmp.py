"""The PMP-NMPC controller (Algorithm 1) on the compiled multiple-shooting solver."""
from __future__ import annotations

import numpy as np

from controller.compiled import CompiledSolver
from controller.derivation import PMPEquations, derive
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult

#: Driver status codes, in the order of the C enum.
STATUS_NAMES = ("converged", "max_iterations", "time_budget", "fallback", "non_finite", "failed")
#: Candidate codes of the C driver.
CANDIDATE_NAMES = ("warm", "alternative", "homotopy", "cold", "hold")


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
        buffer[o["B_MODE"]] = 1.0 if self.options.mode == "feasible" else 0.0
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
        self._candidates = self._solver.buffer[o["B_CAND_REPORT"]:o["B_CAND_REPORT"] + 16].reshape(4, 4)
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
        status = STATUS_NAMES[int(buffer[o["B_STATUS"]])]
        candidate = CANDIDATE_NAMES[int(buffer[o["B_CANDIDATE"]])]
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
        )
        self.last = result
        return result

    def _message(self, status: str, candidate: str) -> str:
        if candidate == "hold":
            return f"no usable root ({status}); holding the shifted previous solution"
        if self.options.mode != "feasible":
            return f"{candidate} start {status}"
        parts = []
        for name, (code, cost, margin, iterations) in zip(CANDIDATE_NAMES, self._candidates):
            if code >= 0:
                parts.append(f"{name}: cost {cost:.6g}, margin {margin:.3g}, {int(iterations)} it")
            elif code > -100:
                parts.append(f"{name}: {STATUS_NAMES[int(-code - 1)]} or same root")
        chosen = self._candidates[CANDIDATE_NAMES.index(candidate)]
        why = "cheapest feasible" if chosen[2] >= 0 else "no feasible root; least violation"
        return f"{candidate} won ({why}); " + "; ".join(parts)
