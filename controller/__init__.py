"""Things that decide u: the optimal control problem, automatic PMP derivation, the TPBVP
solvers, the receding-horizon controller, a run's metrics, and the direct baselines. A
library: usable without the service above it (whose master, ``cosim.execution``, runs the
closed loop).

The public names below are imported on first use, so ``import controller`` stays cheap::

    from controller import OptimalControlProblem, SolverOptions, make_controller
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controller.options import SolverOptions
    from controller.problem import OptimalControlProblem
    from controller.result import Controller

#: Public name -> the module that defines it.
_EXPORTS = {
    "OptimalControlProblem": "controller.problem",
    "ControlAffineModel": "controller.problem",
    "GaussianPenalty": "controller.problem",
    "QuadraticPenalty": "controller.problem",
    "BarrierPenalty": "controller.problem",
    "KeepOut": "controller.keepout",
    "SolverOptions": "controller.options",
    "ControlResult": "controller.result",
    "Controller": "controller.result",
    "STATUSES": "controller.result",
    "PMPController": "controller.pmp",
    "BVPController": "controller.bvp",
    "derive": "controller.derivation",
    "PMPEquations": "controller.derivation",
    "ExtendedKalmanFilter": "controller.estimator",
    "EKFSpec": "controller.estimator",
    "Estimate": "controller.estimator",
    "EstimationErrors": "controller.estimator",
    "RunMetrics": "controller.metrics",
    "SolveTimeStats": "controller.metrics",
    "check_field": "controller.check",
    "check_costate": "controller.check",
    "predicted_margin": "controller.check",
    "make_direct_controller": "controller.direct",
    "ControllerError": "controller.errors",
    "ProblemError": "controller.errors",
    "ModelError": "controller.errors",
    "StateError": "controller.errors",
    "BuildError": "controller.errors",
}
__all__ = ["make_controller", *_EXPORTS]


def make_controller(problem: OptimalControlProblem, options: SolverOptions | None = None) -> Controller:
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


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'controller' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value
