"""The direct NMPC baselines by name: the paper's scipy methods, CasADi multiple shooting and do-mpc.

``make_direct_controller("SQP-10", problem, options)`` returns a
:class:`~controller.result.Controller` solving the same problem (model, cost, penalties,
box, references) on the same RK4 grid (``options.substeps``) as the PMP controller.

Names
-----
``SQP-<p>``, ``IP-<p>``, ``NM-<p>``
    scipy.optimize.minimize with SLSQP, trust-constr or Nelder-Mead on ``p`` piecewise-constant
    input values over the horizon (Section 4.2); ``p`` divides ``n``: 1 or ``n`` in the paper.
``casadi-ipopt-ms<n>``, ``casadi-sqp-ms<n>``
    CasADi multiple shooting with ``N = n`` intervals, IPOPT or ``sqpmethod``.
``do-mpc``
    The do-mpc framework's MPC (orthogonal collocation, IPOPT) on the same problem, model,
    horizon and references; its own grid, not the RK4 one (:mod:`controller.direct.do_mpc`).
    A peer rather than one of the paper's baselines: :func:`peer_method_names`, not
    :func:`direct_method_names`, lists it.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import dataclass

from controller.direct import do_mpc
from controller.direct.multiple_shooting import NLP_SOLVERS, MultipleShootingController
from controller.direct.single_shooting import SCIPY_METHODS, ScipyDirectController
from controller.errors import ProblemError
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import Controller


@dataclass(frozen=True)
class DirectOptions:
    """Optimiser settings of the direct baselines; None keeps each library's default.

    Parameters
    ----------
    tolerance : float or None
        Convergence tolerance in the optimiser's own sense (see each controller).
    max_iterations : int or None
        Iteration cap per sample.
    """

    tolerance: float | None = None
    max_iterations: int | None = None

    def __post_init__(self) -> None:
        if self.tolerance is not None and not (isinstance(self.tolerance, (int, float)) and self.tolerance > 0):
            raise ProblemError(f"direct tolerance must be a positive number or None, got {self.tolerance!r}")
        if self.max_iterations is not None and (
            not isinstance(self.max_iterations, int) or isinstance(self.max_iterations, bool) or self.max_iterations < 1
        ):
            raise ProblemError(f"direct max_iterations must be an integer >= 1 or None, got {self.max_iterations!r}")


def direct_method_names(horizon_steps: int) -> tuple[str, ...]:
    """The direct baselines for a horizon of ``horizon_steps`` intervals, in Table 3's order, then CasADi's."""
    n = horizon_steps
    return (
        "SQP-1", "IP-1", "NM-1", f"SQP-{n}", f"IP-{n}", f"NM-{n}", f"casadi-ipopt-ms{n}", f"casadi-sqp-ms{n}",
    )


def peer_method_names() -> tuple[str, ...]:
    """The NMPC frameworks a user might pick instead of ours, measured beside the baselines: do-mpc."""
    return (do_mpc.NAME,)


def make_direct_controller(
    name: str,
    problem: OptimalControlProblem,
    options: SolverOptions | None = None,
    direct: DirectOptions | None = None,
) -> Controller:
    """Build a direct baseline by name (see the module docstring).

    Parameters
    ----------
    name : str
        E.g. ``"SQP-10"``, ``"casadi-sqp-ms10"`` or ``"do-mpc"``.
    problem : OptimalControlProblem
        The problem the PMP controller solves.
    options : SolverOptions, optional
        ``substeps``: the RK4 grid shared with the PMP solver (the rest is the PMP solver's).
    direct : DirectOptions, optional
        Optimiser tolerance and iteration cap.

    Returns
    -------
    Controller
        Compiled and ready: the first ``step`` pays no build cost.
    """
    options = options or SolverOptions()
    direct = direct or DirectOptions()
    n = problem.horizon_steps
    settings = {"options": options, "tolerance": direct.tolerance, "max_iterations": direct.max_iterations}
    scipy_match = re.fullmatch(r"(SQP|IP|NM)-(\d+)", name)
    if scipy_match:
        pieces = int(scipy_match.group(2))
        if pieces < 1 or n % pieces:
            raise ProblemError(
                f"{name!r}: the number of input pieces must divide horizon_steps = {n}; use e.g. "
                f"'{scipy_match.group(1)}-1' or '{scipy_match.group(1)}-{n}'"
            )
        return ScipyDirectController(problem, SCIPY_METHODS[scipy_match.group(1)], pieces=pieces, name=name, **settings)
    casadi_match = re.fullmatch(r"casadi-(ipopt|sqp)-ms(\d+)", name)
    if casadi_match and casadi_match.group(1) in NLP_SOLVERS:
        if int(casadi_match.group(2)) != n:
            raise ProblemError(
                f"{name!r}: multiple shooting uses one interval per sampling period, N = horizon_steps = {n}; "
                f"use 'casadi-{casadi_match.group(1)}-ms{n}'"
            )
        return MultipleShootingController(problem, casadi_match.group(1), name=name, **settings)
    if name == do_mpc.NAME:
        return do_mpc.DoMPCController(problem, **settings)
    known = direct_method_names(n) + peer_method_names()
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ProblemError(f"unknown direct method {name!r}: choose one of {', '.join(known)}{hint}")
