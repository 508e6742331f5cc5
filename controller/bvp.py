"""The TPBVP (20) solved by ``scipy.integrate.solve_bvp``: the independent cross-check.

``solve_bvp`` is adaptive collocation (4th-order Lobatto IIIA with residual control), the
Python analogue of the paper's MATLAB ``bvp5c``. It shares nothing with the compiled
solver but the derived equations, evaluated vectorised over the mesh by CasADi.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_bvp

from controller.derivation import PMPEquations, derive
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult


class BVPController:
    """Receding-horizon PMP control with ``solve_bvp`` on each sample.

    Warm start: the previous solution's interpolant on the shifted horizon; on failure a
    cold restart from a constant guess; if that fails too, the shifted previous input.

    Parameters
    ----------
    problem : OptimalControlProblem
    options : SolverOptions, optional
        ``bvp_tolerance`` and ``bvp_max_nodes`` are used.
    """

    def __init__(self, problem: OptimalControlProblem, options: SolverOptions | None = None) -> None:
        self.problem = problem
        self.options = options or SolverOptions(method="solve_bvp")
        self.equations: PMPEquations = derive(problem, self.options)
        self._grid = problem.Ts * np.arange(problem.horizon_steps + 1)
        self._previous = None  # (t0, scipy solution) of the last converged sample
        self._previous_u: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start."""
        self._previous = None
        self._previous_u = None

    def _field(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.array(self.equations.field(t[None, :], y, 1.0))

    def _field_jac(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        n = y.shape[0]
        blocks = np.array(self.equations.field_jac(t[None, :], y, 1.0))  # (n, n m)
        return blocks.reshape(n, -1, n).transpose(0, 2, 1)

    def _solve(self, x: np.ndarray, mesh: np.ndarray, guess: np.ndarray):
        nx = self.problem.nx
        t_end = mesh[-1]

        def bc(ya: np.ndarray, yb: np.ndarray) -> np.ndarray:
            r = np.array(self.equations.terminal(t_end, yb)[0]).ravel()
            return np.concatenate([ya[:nx] - x, r])

        def bc_jac(ya: np.ndarray, yb: np.ndarray):
            E = np.array(self.equations.terminal(t_end, yb)[1])
            dbc_dya = np.zeros((2 * nx, 2 * nx))
            dbc_dya[:nx, :nx] = np.eye(nx)
            dbc_dyb = np.zeros((2 * nx, 2 * nx))
            dbc_dyb[nx:, :] = E
            return dbc_dya, dbc_dyb

        return solve_bvp(
            self._field, bc, mesh, guess, fun_jac=self._field_jac, bc_jac=bc_jac,
            tol=self.options.bvp_tolerance, max_nodes=self.options.bvp_max_nodes,
        )

    def _cold_guess(self, t: float, x: np.ndarray, mesh: np.ndarray) -> np.ndarray:
        nx = self.problem.nx
        lam = -np.array(self.equations.terminal(mesh[-1], np.concatenate([x, np.zeros(nx)]))[0]).ravel()
        return np.repeat(np.concatenate([x, lam])[:, None], mesh.size, axis=1)

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Control to hold over ``[t, t + Ts)`` for the state ``x`` (nx,) measured at ``t`` [s]."""
        x = np.asarray(x, dtype=float)
        nx, nu = self.problem.nx, self.problem.nu
        grid = t + self._grid
        start = time.perf_counter_ns()
        solution, candidate, iterations = None, "cold", 0
        if self._previous is not None:
            previous_sol = self._previous
            inside = previous_sol.x[(previous_sol.x > t) & (previous_sol.x < grid[-1])]
            mesh = np.unique(np.concatenate([[t], inside, grid[1:]]))
            mesh = mesh[np.concatenate([[True], np.diff(mesh) > 1e-6 * self.problem.Ts])]
            mesh[-1] = grid[-1]
            guess = previous_sol.sol(np.minimum(mesh, previous_sol.x[-1]))
            guess[:nx, 0] = x
            attempt = self._solve(x, mesh, guess)
            iterations += attempt.niter
            if attempt.success:
                solution, candidate = attempt, "warm"
        if solution is None:
            attempt = self._solve(x, grid, self._cold_guess(t, x, grid))
            iterations += attempt.niter
            if attempt.success:
                solution = attempt
        elapsed = time.perf_counter_ns() - start

        x_ref = np.array(self.equations.reference(t)[0]).ravel()
        constraint = np.array(self.equations.constraint(x)).ravel()
        if solution is not None:
            z = solution.sol(grid)
            z[:nx, 0] = x
            u_hat = np.array(self.equations.control(grid[None, :], z)).T.reshape(-1, nu)
            self._previous, self._previous_u = solution, u_hat
            cost = self._cost(solution.x, solution.y)
            return ControlResult(
                u=u_hat[0].copy(), status="converged", message=f"solve_bvp {candidate} start converged, "
                f"{solution.x.size} mesh nodes", iterations=iterations,
                residual=float(np.max(solution.rms_residuals)), solve_time_ns=elapsed, fallback=False,
                cost=cost, candidate=candidate, t=grid, x=z[:nx].T.copy(), lam=z[nx:].T.copy(), u_hat=u_hat,
                x_ref=x_ref, constraint=constraint,
            )
        return self._hold(t, x, grid, elapsed, iterations, x_ref, constraint)

    def _cost(self, mesh: np.ndarray, z: np.ndarray) -> float:
        """Augmented cost (19): trapezoid on the solver's own mesh plus the terminal cost."""
        L = np.array(self.equations.running(mesh[None, :], z)[0]).ravel()
        phi = float(self.equations.terminal(mesh[-1], z[:, -1])[2])
        return float(np.trapezoid(L, mesh) + phi)

    def _hold(self, t, x, grid, elapsed, iterations, x_ref, constraint) -> ControlResult:
        nx, nu = self.problem.nx, self.problem.nu
        if self._previous_u is not None:
            u_hat = np.vstack([self._previous_u[1:], self._previous_u[-1:]])
        else:
            u_hat = np.repeat(np.array(self.equations.reference(t)[1]).reshape(1, nu), grid.size, axis=0)
        self._previous_u = u_hat
        self._previous = None
        return ControlResult(
            u=u_hat[0].copy(), status="fallback", message="solve_bvp failed from the warm and the cold start; "
            "holding the shifted previous input", iterations=iterations, residual=float("nan"),
            solve_time_ns=elapsed, fallback=True, cost=float("nan"), candidate="hold", t=grid,
            x=np.repeat(x[None, :], grid.size, axis=0), lam=np.full((grid.size, nx), np.nan), u_hat=u_hat,
            x_ref=x_ref, constraint=constraint,
        )
