"""The problem on the direct methods' grid, as compiled CasADi Functions.

:class:`Transcription` discretises an :class:`~controller.problem.OptimalControlProblem`
exactly as the PMP solver's grid does (``n`` sampling intervals of ``Ts``, ``substeps`` RK4
steps each) and compiles the pieces every direct baseline needs: one RK4 interval with its
cost quadrature, the terminal cost, the references, the constraints, and a single-shooting
cost with its exact gradient; and the dynamics and the integrand themselves, for a baseline
that discretises them its own way (do-mpc's collocation).
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from controller.derivation import derive
from controller.errors import StateError
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult


class Transcription:
    """The problem discretised on the solver grid, as compiled CasADi Functions.

    Parameters
    ----------
    problem : OptimalControlProblem
        Model, weights, references, box and penalties.
    options : SolverOptions
        ``substeps``: RK4 steps per sampling interval, the PMP solver's grid.

    Notes
    -----
    The integrand, the references and the constraints are those the PMP controller derives
    (:func:`controller.derivation.derive`, true penalty ``theta = 1``), and the dynamics are
    ``x' = dH/dlam = f(x) + g(x) u`` of the same Hamiltonian, so both families solve the
    very same problem: ``l = ||x - x_ref(t)||_Q^2 + ||u - u_ref(t)||_R^2 + sum_i kappa_i(x)``
    (eqs. 7, 19), integrated with the state as an extra RK4 component, plus the terminal
    cost ``||x(t+Tp) - x_ref(t+Tp)||_P^2``.
    """

    def __init__(self, problem: OptimalControlProblem, options: SolverOptions) -> None:
        self.problem = problem
        self.substeps = options.substeps
        nx, nu = problem.nx, problem.nu
        equations = derive(problem, options)
        t, x, u, lam = ca.SX.sym("t"), ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("lam", nx)
        dynamics = ca.gradient(equations.hamiltonian(t, x, u, lam, 1.0), lam)
        integrand = equations.cost_integrand(t, x, u, 1.0)
        x_ref = equations.reference(t)[0]
        self.dynamics = ca.Function("dynamics", [x, u], [dynamics], ["x", "u"], ["x_dot"])
        self.integrand = ca.Function("integrand", [t, x, u], [integrand], ["t", "x", "u"], ["L"])
        self.references = equations.reference
        self.constraints = equations.constraint
        self.terminal = ca.Function("terminal", [x, t], [ca.bilin(ca.DM(problem.P), x - x_ref, x - x_ref)])
        self.interval = self._rk4_interval(ca.Function("ode", [x, u, t], [dynamics, integrand]))
        self._box = (np.asarray(problem.u_min, dtype=float), np.asarray(problem.u_max, dtype=float))

    def _rk4_interval(self, ode: ca.Function) -> ca.Function:
        nx, nu = self.problem.nx, self.problem.nu
        x0, u, t0 = ca.SX.sym("x0", nx), ca.SX.sym("u", nu), ca.SX.sym("t0")
        h = self.problem.Ts / self.substeps
        x, cost = x0, ca.SX(0.0)
        for j in range(self.substeps):
            tj = t0 + j * h
            k1, q1 = ode(x, u, tj)
            k2, q2 = ode(x + 0.5 * h * k1, u, tj + 0.5 * h)
            k3, q3 = ode(x + 0.5 * h * k2, u, tj + 0.5 * h)
            k4, q4 = ode(x + h * k3, u, tj + h)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            cost = cost + h / 6 * (q1 + 2 * q2 + 2 * q3 + q4)
        return ca.Function("interval", [x0, u, t0], [x, cost], ["x0", "u", "t0"], ["x1", "cost"])

    # -- single shooting ---------------------------------------------------------------

    def piece_of_interval(self, pieces: int) -> np.ndarray:
        """Index of the input piece held on each sampling interval, shape (n,)."""
        n = self.problem.horizon_steps
        return np.arange(n) * pieces // n

    def shooting(self, pieces: int) -> tuple[ca.Function, ca.Function, ca.Function]:
        """Single-shooting functions of ``(x0 (nx,), t0, U (pieces*nu,))``, ``U`` time-major.

        Returns
        -------
        cost : casadi.Function
            ``J``.
        cost_gradient : casadi.Function
            ``(J, dJ/dU)``, one call for both.
        predict : casadi.Function
            ``(X, J)`` with ``X`` shape (nx, n+1) on the sampling grid.
        """
        problem, nx, nu = self.problem, self.problem.nx, self.problem.nu
        x0, t0, U = ca.SX.sym("x0", nx), ca.SX.sym("t0"), ca.SX.sym("U", pieces * nu)
        columns = ca.reshape(U, nu, pieces)
        x, cost, states = x0, ca.SX(0.0), [x0]
        for i, k in enumerate(self.piece_of_interval(pieces)):
            x, c = self.interval(x, columns[:, int(k)], t0 + i * problem.Ts)
            cost, states = cost + c, states + [x]
        cost = cost + self.terminal(x, t0 + problem.Tp)
        args = [x0, t0, U]
        return (
            ca.Function("cost", args, [cost]),
            ca.Function("cost_gradient", args, [cost, ca.gradient(cost, U)]),
            ca.Function("predict", args, [ca.horzcat(*states), cost]),
        )

    # -- what every direct controller shares ------------------------------------------

    def measured(self, x: Any) -> np.ndarray:
        """The measured state as a finite float array (nx,), or a plain error."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.problem.nx,):
            raise StateError(f"the measured state must have {self.problem.nx} entries, got {x.shape[0]}")
        if not np.all(np.isfinite(x)):
            raise StateError(f"the measured state is not finite: {x.tolist()}; the plant diverged")
        return x

    def initial_inputs(self, t: float, pieces: int) -> np.ndarray:
        """A cold start: ``u_ref`` at each piece's start clipped to the box, shape (pieces, nu)."""
        Ts = self.problem.Ts
        starts = [int(np.argmax(self.piece_of_interval(pieces) == k)) for k in range(pieces)]
        u = np.array([np.asarray(self.references(t + i * Ts)[1]).reshape(-1) for i in starts])
        return np.clip(np.where(np.isfinite(u), u, 0.0), *self._box)

    def shifted(self, U: np.ndarray) -> np.ndarray:
        """Inputs (pieces, nu) shifted by one ``Ts``: each piece takes the old input one interval later."""
        pieces, n = U.shape[0], self.problem.horizon_steps
        later = np.minimum(np.arange(pieces) * (n // pieces) + 1, n - 1)
        return U[self.piece_of_interval(pieces)[later]]

    def bounds(self, pieces: int) -> tuple[np.ndarray, np.ndarray]:
        """Box on the flat decision vector (pieces*nu,)."""
        return np.tile(self._box[0], pieces), np.tile(self._box[1], pieces)

    def result(
        self,
        t: float,
        x: np.ndarray,
        U: np.ndarray,
        X: np.ndarray,
        *,
        status: str,
        message: str,
        iterations: int,
        residual: float,
        solve_time_ns: int,
        cost: float,
        optimizer_time_ns: int = -1,
    ) -> ControlResult:
        """Assemble the :class:`ControlResult` for inputs ``U`` (pieces, nu) and states ``X`` (n+1, nx)."""
        n, Ts = self.problem.horizon_steps, self.problem.Ts
        per_interval = U[self.piece_of_interval(U.shape[0])]
        return ControlResult(
            u=per_interval[0].copy(),
            status=status,
            message=message,
            iterations=int(iterations),
            residual=float(residual),
            solve_time_ns=int(solve_time_ns),
            fallback=status in ("fallback", "non_finite", "failed"),
            cost=float(cost),
            candidate="",
            t=t + Ts * np.arange(n + 1),
            x=np.asarray(X, dtype=float),
            lam=np.zeros((n + 1, 0)),
            u_hat=np.vstack([per_interval, per_interval[-1:]]),
            x_ref=np.asarray(self.references(t)[0], dtype=float).reshape(-1),
            constraint=np.asarray(self.constraints(x), dtype=float).reshape(-1),
            optimizer_time_ns=int(optimizer_time_ns),
        )
