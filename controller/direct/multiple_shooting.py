"""Direct multiple shooting over the PMP solver's grid, solved by CasADi's IPOPT or SQP method."""
from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from controller.direct.transcription import Transcription
from controller.errors import ProblemError
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult

#: NLP solvers of :class:`MultipleShootingController`: name suffix -> CasADi plugin.
NLP_SOLVERS = {"ipopt": "ipopt", "sqp": "sqpmethod"}


def _nlp_status(stats: dict[str, Any]) -> str:
    if stats.get("success"):
        return "converged"
    return_status = str(stats.get("return_status", ""))
    if "Maximum_Iterations" in return_status:
        return "max_iterations"
    if "CpuTime" in return_status or "WallTime" in return_status:
        return "time_budget"
    return "failed"


class MultipleShootingController:
    """Direct multiple shooting with ``N = n`` intervals, solved by CasADi's IPOPT or SQP method.

    Decision vector ``w = [X_0, U_0, X_1, U_1, ..., U_{N-1}, X_N]``, parameters
    ``p = [x_measured, t]``; constraints ``X_0 = x_measured`` and the RK4 defects
    ``F(X_k, U_k, t + k Ts) - X_{k+1} = 0``; the box on each ``U_k`` as variable bounds.
    Exact Hessian of the Lagrangian (CasADi's default); warm started from the previous
    primal and dual solution shifted by one ``Ts``.

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem.
    solver : {"ipopt", "sqp"}
        IPOPT, or ``sqpmethod`` with the ``qrqp`` active-set QP solver (ships in the wheel).
    options : SolverOptions
        ``substeps``: RK4 steps per interval, the PMP solver's grid.
    tolerance : float or None
        Convergence tolerance (IPOPT ``tol``; SQP ``tol_pr`` and ``tol_du``); None keeps CasADi's default.
    max_iterations : int or None
        Iteration cap; None keeps CasADi's default.
    name : str
        Method name for messages.
    """

    def __init__(
        self,
        problem: OptimalControlProblem,
        solver: str,
        *,
        options: SolverOptions,
        tolerance: float | None = None,
        max_iterations: int | None = None,
        name: str = "",
    ) -> None:
        if solver not in NLP_SOLVERS:
            raise ProblemError(f"multiple-shooting solver must be one of {tuple(NLP_SOLVERS)}, got {solver!r}")
        self.name = name or f"casadi-{solver}-ms{problem.horizon_steps}"
        self.transcription = tr = Transcription(problem, options)
        nx, nu, n = problem.nx, problem.nu, problem.horizon_steps
        self._nx, self._nu, self._n = nx, nu, n
        X = [ca.SX.sym(f"X{k}", nx) for k in range(n + 1)]
        U = [ca.SX.sym(f"U{k}", nu) for k in range(n)]
        x0, t0 = ca.SX.sym("x_measured", nx), ca.SX.sym("t")
        cost, defects = ca.SX(0.0), [X[0] - x0]
        for k in range(n):
            x_next, c = tr.interval(X[k], U[k], t0 + k * problem.Ts)
            cost, defects = cost + c, defects + [x_next - X[k + 1]]
        cost = cost + tr.terminal(X[n], t0 + problem.Tp)
        w = ca.vertcat(*[v for k in range(n) for v in (X[k], U[k])], X[n])
        nlp = {"x": w, "p": ca.vertcat(x0, t0), "f": cost, "g": ca.vertcat(*defects)}
        self._x_index = np.array([k * (nx + nu) + i for k in range(n + 1) for i in range(nx)]).reshape(n + 1, nx)
        self._u_index = np.array([k * (nx + nu) + nx + i for k in range(n) for i in range(nu)]).reshape(n, nu)
        lb, ub = np.full(w.shape[0], -np.inf), np.full(w.shape[0], np.inf)
        lb[self._u_index], ub[self._u_index] = np.asarray(problem.u_min), np.asarray(problem.u_max)
        self._lbx, self._ubx, self._ng = lb, ub, (n + 1) * nx
        self._solver = ca.nlpsol(f"ms_{solver}", NLP_SOLVERS[solver], nlp, self._options(solver, tolerance, max_iterations))
        lam_g, lam_x = ca.SX.sym("lam_g", self._ng), ca.SX.sym("lam_x", w.shape[0])
        stationarity = ca.gradient(cost, w) + ca.mtimes(ca.jacobian(nlp["g"], w).T, lam_g) + lam_x
        self._kkt = ca.Function("kkt", [w, nlp["p"], lam_g, lam_x], [ca.mmax(ca.fabs(nlp["g"])), ca.mmax(ca.fabs(stationarity))])
        self._predict = tr.shooting(n)[2]
        self.reset()

    @staticmethod
    def _options(solver: str, tolerance: float | None, max_iterations: int | None) -> dict[str, Any]:
        if solver == "ipopt":
            ipopt: dict[str, Any] = {"print_level": 0, "sb": "yes", "warm_start_init_point": "yes"}
            if tolerance is not None:
                ipopt["tol"] = tolerance
            if max_iterations is not None:
                ipopt["max_iter"] = max_iterations
            return {"ipopt": ipopt, "print_time": False}
        options: dict[str, Any] = {
            "qpsol": "qrqp",
            "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False},
            # No convexify_strategy (CasADi's default): on the paper's scenario "regularize" and
            # "eigen-reflect" ran into the iteration cap on the ridge and "eigen-clip" needed
            # more iterations, while the plain exact Hessian converged on every sample.
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "print_time": False,
        }
        if tolerance is not None:
            options["tol_pr"] = options["tol_du"] = tolerance
        if max_iterations is not None:
            options["max_iter"] = max_iterations
        return options

    def reset(self) -> None:
        """Forget the warm start (a new run)."""
        self._w: np.ndarray | None = None
        self._lam_x = np.zeros(self._lbx.shape[0])
        self._lam_g = np.zeros(self._ng)

    def _shift(self, w: np.ndarray, x: np.ndarray) -> np.ndarray:
        X, U = w[self._x_index], w[self._u_index]
        shifted = np.empty_like(w)
        shifted[self._x_index] = np.vstack([x, X[2:], X[-1:]])
        shifted[self._u_index] = np.vstack([U[1:], U[-1:]])
        return shifted

    def _cold(self, t: float, x: np.ndarray) -> np.ndarray:
        U = self.transcription.initial_inputs(t, self._n)
        w = np.zeros(self._lbx.shape[0])
        w[self._u_index] = U
        w[self._x_index] = np.asarray(self._predict(x, t, U.reshape(-1))[0]).T
        return np.where(np.isfinite(w), w, 0.0)

    def _residual(self, w: np.ndarray, p: np.ndarray) -> float:
        """KKT residual: max of the defect and the Lagrangian gradient (CasADi's sign convention)."""
        defect, stationarity = self._kkt(w, p, self._lam_g, self._lam_x)
        return max(float(defect), float(stationarity))

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Solve the NLP at ``(t, x)`` (nx,) and return the first input, see :class:`ControlResult`."""
        tr = self.transcription
        x = tr.measured(x)
        if self._w is None:
            guess, lam_x, lam_g = self._cold(t, x), self._lam_x, self._lam_g
        else:
            guess = self._shift(self._w, x)
            nx = self._nx
            lam_g = np.concatenate([self._lam_g[nx:], self._lam_g[-nx:]])
            lam_x = self._shift(self._lam_x, np.zeros(nx))
        p = np.concatenate([x, [t]])
        start = time.perf_counter_ns()
        solution = self._solver(x0=guess, p=p, lbx=self._lbx, ubx=self._ubx, lbg=0.0, ubg=0.0, lam_x0=lam_x, lam_g0=lam_g)
        elapsed = time.perf_counter_ns() - start
        stats = self._solver.stats()
        w = np.asarray(solution["x"]).reshape(-1)
        cost = float(solution["f"])
        status = _nlp_status(stats)
        message = f"{self.name}: {stats.get('return_status', '')}"
        if status != "failed" and not (np.all(np.isfinite(w)) and np.isfinite(cost)):
            status, message = "non_finite", f"{self.name}: the solution is not finite"
        if status in ("failed", "non_finite"):
            self._lam_x, self._lam_g = lam_x, lam_g
            w = guess
            U = w[self._u_index]
            X, cost = self._predict(x, t, U.reshape(-1))
            X, cost = np.asarray(X).T, float(cost)
            message += "; holding the shifted previous solution"
        else:
            self._lam_x = np.asarray(solution["lam_x"]).reshape(-1)
            self._lam_g = np.asarray(solution["lam_g"]).reshape(-1)
            X, U = w[self._x_index], w[self._u_index]
        self._w = w
        return tr.result(
            t, x, U, X,
            status=status,
            message=message,
            iterations=int(stats.get("iter_count", 0)),
            residual=self._residual(w, p),
            solve_time_ns=elapsed,
            cost=cost,
        )
