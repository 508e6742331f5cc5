"""Options of the TPBVP solvers, as frozen data validated once."""
from __future__ import annotations

from dataclasses import dataclass

from controller.errors import ProblemError

METHODS = ("pmp", "solve_bvp")
MODES = ("fast", "feasible")


@dataclass(frozen=True)
class SolverOptions:
    """How each receding-horizon TPBVP is solved.

    Parameters
    ----------
    method : {"pmp", "solve_bvp"}
        ``"pmp"``: the compiled multiple-shooting Newton solver (generated C, one call
        per sample). ``"solve_bvp"``: ``scipy.integrate.solve_bvp`` (the paper's bvp5c
        analogue), the independent cross-check and baseline.
    substeps : int
        RK4 steps per sampling interval on the solver grid.
    max_iterations : int
        Work budget per sample, all candidates together, in Newton iterations; each
        backtracking halving counts as one (it costs as much). Caps the worst case.
    max_halvings : int
        Backtracking halvings per Newton iteration.
    tolerance : float
        Residual max-norm at which a solve has converged.
    time_budget : float
        Wall-clock budget per sample [s]; 0 disables it, which keeps runs deterministic.
    mode : {"fast", "feasible"}
        ``"fast"``: keep the warm-started root. ``"feasible"``: among candidate roots
        (warm, cold, homotopy from the monotone penalty), pick the cheapest whose finely
        evaluated predicted path keeps every constraint; the status says which won.
    candidate_margin : float
        "feasible" mode generates further candidates only when the warm root's predicted path
        comes within this margin [C-units] of a constraint (elsewhere the roots coincide).
    eval_substeps : int
        RK4 steps per sampling interval when competing candidates are evaluated.
    homotopy_steps : int
        Continuation steps from the monotone to the Gaussian penalty ("feasible" mode).
    monotone_weight : float
        Weight of the monotone penalty ``w max(0, C + margin)^2`` the homotopy starts from.
    monotone_margin : float
        Its margin [C-units].
    bvp_tolerance : float
        ``tol`` of ``solve_bvp``.
    bvp_max_nodes : int
        ``max_nodes`` of ``solve_bvp``.
    """

    method: str = "pmp"
    substeps: int = 2
    max_iterations: int = 120
    max_halvings: int = 10
    tolerance: float = 1e-9
    time_budget: float = 0.0
    mode: str = "fast"
    candidate_margin: float = 10.0
    eval_substeps: int = 8
    homotopy_steps: int = 4
    monotone_weight: float = 1e5
    monotone_margin: float = 1.0
    bvp_tolerance: float = 1e-6
    bvp_max_nodes: int = 5000

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ProblemError(f"solver method must be one of {METHODS}, got {self.method!r}")
        if self.mode not in MODES:
            raise ProblemError(f"solver mode must be one of {MODES}, got {self.mode!r}")
        for name in ("substeps", "max_iterations", "eval_substeps", "homotopy_steps", "bvp_max_nodes"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ProblemError(f"solver option {name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.max_halvings, int) or self.max_halvings < 0:
            raise ProblemError(f"solver option max_halvings must be an integer >= 0, got {self.max_halvings!r}")
        for name in ("tolerance", "monotone_weight", "bvp_tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ProblemError(f"solver option {name} must be a positive number, got {value!r}")
        for name in ("time_budget", "monotone_margin", "candidate_margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ProblemError(f"solver option {name} must be a number >= 0, got {value!r}")

