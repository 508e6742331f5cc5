"""What a controller returns each sample: a result with a status and counters."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: Solver status names and what they mean (the ``status`` field of every result).
STATUSES: dict[str, str] = {
    "converged": "the TPBVP residual met the tolerance",
    "max_iterations": "the iteration budget ran out before the tolerance was met; best iterate used",
    "time_budget": "the sample's budget ran out; best iterate used (or, with fallback, the previous plan held)",
    "partial": "the budget stopped the continuation short of the problem as posed; its last root, "
               "whose plan keeps every constraint on the fine grid, is used",
    "fallback": "no acceptable solution this sample; the shifted previous solution is applied",
    "non_finite": "the iterate became NaN/Inf; the shifted previous solution is applied",
    "failed": "the solver reported failure; the shifted previous solution is applied",
}


@dataclass(eq=False, slots=True)
class ControlResult:
    """The control for one sample and the horizon solution behind it.

    Read-only by convention, not frozen: a frozen dataclass of this size costs 2 us more
    per sample to build, on the controller's critical path.

    Attributes
    ----------
    u : ndarray, shape (nu,)
        Input to hold over ``[t, t + Ts)`` (ZOH, eq. 21). Always finite.
    status : str
        A key of :data:`STATUSES`.
    message : str
        Why, in words (which candidate won, what failed).
    iterations : int
        Newton (or optimiser) iterations spent this sample.
    residual : float
        Max-norm of the TPBVP residual (boundary and defects) of the returned solution.
    solve_time_ns : int
        Wall time of the controller's whole step [ns]: from receiving the state to the
        control (solve, selection, checks, building this result).
    fallback : bool
        True if ``u`` comes from the shifted previous solution.
    cost : float
        Augmented cost J~ (eq. 19) of the predicted solution.
    candidate : str
        Which start produced the returned root ("warm", "cold", "homotopy", ...).
    t : ndarray, shape (N+1,)
        Horizon grid [s], ``t[0]`` is the sample time.
    x : ndarray, shape (N+1, nx)
        Predicted state.
    lam : ndarray, shape (N+1, nx)
        Co-state (empty columns for direct methods: shape (N+1, 0)).
    u_hat : ndarray, shape (N+1, nu)
        Predicted input at the grid points.
    x_ref : ndarray, shape (nx,)
        The state reference at the sample time, for the log.
    constraint : ndarray, shape (nc,)
        ``C_i(x)`` of the measured state; ``<= 0`` is admissible.
    optimizer_time_ns : int
        Wall time of the numerical optimizer's call alone [ns] (the compiled PMP solver's
        call, do-mpc's IPOPT inside ``make_step``); -1 where the solve is the whole call.
    predicted_margin : float
        ``min -max_i C_i`` along the predicted path; ``>= 0``: the predicted path keeps out
        too. For the PMP solver, on the fine grid (``eval_substeps``) where ``predicted_fine``,
        i.e. where roots competed or the plan was held, else at the solver grid's stage
        points (``PMPController.check_plan`` re-checks finely, off the critical path; the
        loops that log do: in process once the control is out, over zenoh the recorder from
        the logged plan, ``PMPController.check_logged_plan``).
        ``inf`` without constraints, NaN where the method does not check it.
    predicted_fine : bool
        ``predicted_margin`` is on the fine grid.
    work : float
        Work units the step spent (the compiled solver's budget unit,
        :mod:`controller.budget`); NaN for other methods.
    """

    u: np.ndarray
    status: str
    message: str
    iterations: int
    residual: float
    solve_time_ns: int
    fallback: bool
    cost: float
    candidate: str
    t: np.ndarray
    x: np.ndarray
    lam: np.ndarray
    u_hat: np.ndarray
    x_ref: np.ndarray
    constraint: np.ndarray
    optimizer_time_ns: int = -1
    predicted_margin: float = float("nan")
    predicted_fine: bool = True
    work: float = float("nan")

    @property
    def success(self) -> bool:
        """True if the solve converged (no fallback, tolerance met)."""
        return self.status == "converged"


class Controller(Protocol):
    """Anything that maps a measured sample to a control (PMP or a direct baseline)."""

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Control for ``[t, t + Ts)`` from the state ``x`` (nx,) measured at ``t`` [s]."""

    def reset(self) -> None:
        """Forget the warm start (a new run)."""
