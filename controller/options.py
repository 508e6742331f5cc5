"""Options of the TPBVP solvers, as frozen data validated once."""
from __future__ import annotations

from dataclasses import dataclass

from controller.budget import NS_PER_WORK, STEP_OVERHEAD_NS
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
    time_budget : float or None
        Budget per sample [s], for the whole step (solve, selection, checks); ``None``: half
        the sampling period; 0: none. It is enforced inside the compiled solver as a work
        budget (model evaluations weighed by their generated code,
        :func:`controller.budget.work_budget`), which keeps lockstep runs deterministic;
        with ``wall_clock`` the wall clock bounds it too. When it is spent the best root so
        far is returned (feasible first), else the previous plan is held; the first sample
        after a reset has none (the warm-up).
    ns_per_work : float
        Wall time of one work unit [ns] that turns ``time_budget`` into work units: the
        machine's slow phase as ``cosim bench budget`` measured it (default
        :data:`controller.budget.NS_PER_WORK`); re-measure on another machine.
    step_overhead_ns : float
        Wall time of a step outside the counted work [ns], taken off ``time_budget`` first
        (default :data:`controller.budget.STEP_OVERHEAD_NS`; ``cosim bench budget`` measures it).
    wall_clock : bool
        Also stop on the wall clock (real-time runs); not deterministic.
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
    time_budget: float | None = None
    ns_per_work: float = NS_PER_WORK
    step_overhead_ns: float = STEP_OVERHEAD_NS
    wall_clock: bool = False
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
        if self.time_budget is not None and not (isinstance(self.time_budget, (int, float)) and self.time_budget >= 0):
            raise ProblemError(f"solver option time_budget must be a number >= 0 [s] (0: none), got {self.time_budget!r}")
        if not (isinstance(self.ns_per_work, (int, float)) and self.ns_per_work > 0):
            raise ProblemError(f"solver option ns_per_work must be a positive number [ns], got {self.ns_per_work!r}")
        if not (isinstance(self.step_overhead_ns, (int, float)) and self.step_overhead_ns >= 0):
            raise ProblemError(f"solver option step_overhead_ns must be a number >= 0 [ns], got {self.step_overhead_ns!r}")
        if not isinstance(self.wall_clock, bool):
            raise ProblemError(f"solver option wall_clock must be true or false, got {self.wall_clock!r}")
        for name in ("monotone_margin", "candidate_margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ProblemError(f"solver option {name} must be a number >= 0, got {value!r}")

