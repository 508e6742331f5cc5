"""Direct single-shooting NMPC with scipy.optimize.minimize: the paper's SQP, IP and NM baselines.

Section 4.2 of the paper: the input over ``Tp = n Ts`` is piecewise constant with ``pieces``
values (1 = "-1", ``n`` = "-10"), the cost is (7) with penalties (19) integrated by RK4 on the
PMP solver's grid, and the box is passed as bounds. SLSQP stands for fmincon's ``sqp``,
trust-constr for its ``interior-point`` and Nelder-Mead for ``fminsearch``; each runs with
scipy's default tolerances (as the paper ran MATLAB's defaults) unless told otherwise.
"""
from __future__ import annotations

import time
import warnings
from collections.abc import Callable

import numpy as np
from scipy.optimize import Bounds, OptimizeResult, minimize

from controller.direct.transcription import Transcription
from controller.errors import ProblemError
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult

#: Paper abbreviation -> scipy.optimize.minimize method.
SCIPY_METHODS = {"SQP": "SLSQP", "IP": "trust-constr", "NM": "Nelder-Mead"}


class ScipyDirectController:
    """Receding-horizon single shooting solved by :func:`scipy.optimize.minimize`.

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem.
    method : {"SLSQP", "trust-constr", "Nelder-Mead"}
        The optimiser. The gradient methods get the exact gradient from one compiled CasADi
        call that returns cost and gradient together; Nelder-Mead calls the cost alone.
    pieces : int
        Number of piecewise-constant input values over the horizon; must divide ``n``.
    options : SolverOptions
        ``substeps``: RK4 steps per sampling interval, the PMP solver's grid.
    tolerance : float or None
        SLSQP ``ftol``; trust-constr ``gtol`` and ``xtol``; Nelder-Mead ``xatol`` and
        ``fatol``. None keeps scipy's default.
    max_iterations : int or None
        ``maxiter``; None keeps scipy's default.
    name : str
        Method name for messages, e.g. ``"SQP-10"``.

    Notes
    -----
    trust-constr runs its interior-point algorithm only when some bound is finite; on an
    unbounded input (the paper's example) scipy switches it to its equality-constrained
    trust-region SQP, which for an unconstrained problem is a trust-region Newton-CG with
    BFGS. Warm start: the previous solution shifted by one ``Ts``.
    """

    def __init__(
        self,
        problem: OptimalControlProblem,
        method: str,
        *,
        pieces: int,
        options: SolverOptions,
        tolerance: float | None = None,
        max_iterations: int | None = None,
        name: str = "",
    ) -> None:
        if method not in SCIPY_METHODS.values():
            raise ProblemError(f"scipy method must be one of {tuple(SCIPY_METHODS.values())}, got {method!r}")
        n = problem.horizon_steps
        if not isinstance(pieces, int) or pieces < 1 or n % pieces:
            raise ProblemError(f"pieces must be a divisor of horizon_steps = {n}, got {pieces!r}")
        self.method, self.pieces, self.name = method, pieces, name or f"{method}-{pieces}"
        self.transcription = tr = Transcription(problem, options)
        self._cost, self._cost_gradient, self._predict = tr.shooting(pieces)
        lb, ub = tr.bounds(pieces)
        self._lb, self._ub = lb, ub
        finite = bool(np.any(np.isfinite(lb)) or np.any(np.isfinite(ub)))
        self._bounds = Bounds(lb, ub) if finite else None
        self._options = _options(method, tolerance, max_iterations)
        self._nu = problem.nu
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (a new run)."""
        self._U: np.ndarray | None = None

    def objective(self, t: float, x: np.ndarray) -> Callable[[np.ndarray], tuple[float, np.ndarray]]:
        """Cost and exact gradient of the flat inputs ``U`` (pieces*nu,) at the sample ``(t, x)``."""
        cost_gradient = self._cost_gradient

        def fun(U: np.ndarray) -> tuple[float, np.ndarray]:
            J, dJ = cost_gradient(x, t, U)
            return float(J), np.asarray(dJ).reshape(-1)

        return fun

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Minimise the horizon cost at ``(t, x)`` (nx,) and return the first input."""
        tr = self.transcription
        x = tr.measured(x)
        guess = tr.initial_inputs(t, self.pieces) if self._U is None else tr.shifted(self._U)
        flat = guess.reshape(-1)
        if self.method == "Nelder-Mead":
            cost = self._cost
            fun, jac = (lambda U: float(cost(x, t, U))), None
        else:
            fun, jac = self.objective(t, x), True
        with warnings.catch_warnings():
            # trust-constr's BFGS warns when a warm start is already optimal (zero step): not news.
            warnings.filterwarnings("ignore", message="delta_grad == 0.0", category=UserWarning)
            start = time.perf_counter_ns()
            res = minimize(fun, flat, jac=jac, method=self.method, bounds=self._bounds, options=self._options)
            elapsed = time.perf_counter_ns() - start
        status, message = _status(self.method, res)
        # A bounded Nelder-Mead may step a hair outside the box; the box is a hard constraint.
        U = np.clip(np.asarray(res.x, dtype=float), self._lb, self._ub)
        X, J = self._predict(x, t, U)
        X, J = np.asarray(X).T, float(J)
        if status != "failed" and not (np.all(np.isfinite(X)) and np.isfinite(J)):
            status, message = "non_finite", "the predicted path or its cost is not finite"
        if status in ("non_finite", "failed"):
            U = flat
            X, J = self._predict(x, t, U)
            X, J = np.asarray(X).T, float(J)
            message += "; holding the shifted previous solution"
        grad = self.objective(t, x)(U)[1]
        self._U = U.reshape(self.pieces, self._nu)
        return tr.result(
            t, x, self._U, X,
            status=status,
            message=f"{self.name}: {message}",
            iterations=int(getattr(res, "nit", 0)),
            residual=float(np.max(np.abs(np.clip(U - grad, self._lb, self._ub) - U))),
            solve_time_ns=elapsed,
            cost=J,
        )


def _options(method: str, tolerance: float | None, max_iterations: int | None) -> dict[str, float | int]:
    options: dict[str, float | int] = {}
    if tolerance is not None:
        keys = {"SLSQP": ("ftol",), "trust-constr": ("gtol", "xtol"), "Nelder-Mead": ("xatol", "fatol")}[method]
        options.update({key: tolerance for key in keys})
    if max_iterations is not None:
        options["maxiter"] = max_iterations
    return options


def _status(method: str, res: OptimizeResult) -> tuple[str, str]:
    """Map a scipy result to a :data:`~controller.result.STATUSES` key and a message."""
    message = str(res.message)
    if res.success:
        return "converged", message
    iteration_limit = {"SLSQP": (9,), "trust-constr": (0,), "Nelder-Mead": (1, 2)}[method]
    if res.status in iteration_limit:
        return "max_iterations", message
    return "failed", message
