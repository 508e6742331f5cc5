"""Things that decide u: the optimal control problem, automatic PMP derivation,
the TPBVP solvers, the receding-horizon controller and the direct baselines."""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.options import SolverOptions
    from controller.problem import OptimalControlProblem
    from controller.result import Controller


def make_controller(problem: "OptimalControlProblem", options: "SolverOptions | None" = None) -> "Controller":
    """The PMP controller for ``problem`` with the solver named by ``options.method``.

    ``"pmp"`` is the compiled multiple-shooting solver; ``"solve_bvp"`` is scipy's
    collocation solver. Derivation and compilation happen here, not in the first sample.
    """
    from controller.options import SolverOptions

    options = options or SolverOptions()
    if options.method == "solve_bvp":
        from controller.bvp import BVPController

        return BVPController(problem, options)
    from controller.pmp import PMPController

    return PMPController(problem, options)
