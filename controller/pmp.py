"""The PMP-NMPC controller (Algorithm 1) on the compiled multiple-shooting solver."""
from __future__ import annotations

import logging
from time import perf_counter_ns

import numpy as np

from controller.budget import time_budget, work_budget
from controller.compiled import (CANDIDATE_CODES, CANDIDATES, HOLD, MODE_CODES, REPORT_FIELDS, SCALARS, STATUS_CODES,
                                 CandidateReport, CompiledSolver)
from controller.derivation import PMPEquations, derive
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult

#: Samples in a row on the plan held because the budget ran out, after which the controller says
#: so (once until its next reset): a budget too small for the problem, not one hard sample.
HELD_IN_A_ROW = 20
_log = logging.getLogger(__name__)


class PMPController:
    """Receding-horizon control by solving the TPBVP (20) every sample.

    Derivation and compilation happen here, before the first sample; :meth:`step` is one
    foreign call on a preallocated buffer. Each step is bounded by the options' time budget
    (half of Ts unless set), counted in the solver's work units and, with ``wall_clock``, on
    the wall clock too; the first step after a reset is the unbounded warm-up.

    Parameters
    ----------
    problem : OptimalControlProblem
    options : SolverOptions, optional
    """

    def __init__(self, problem: OptimalControlProblem, options: SolverOptions | None = None) -> None:
        self.problem = problem
        self.options = options or SolverOptions()
        self.equations: PMPEquations = derive(problem, self.options)
        self._solver = CompiledSolver(self.equations, problem.horizon_steps)
        nx, nu, nc, n = problem.nx, problem.nu, self.equations.nc, problem.horizon_steps
        buffer, o = self._solver.buffer, self._solver.layout.offsets
        buffer[o["B_TS"]] = problem.Ts
        buffer[o["B_SUBSTEPS"]] = self.options.substeps
        buffer[o["B_EVAL_SUBSTEPS"]] = self.options.eval_substeps
        buffer[o["B_TOL"]] = self.options.tolerance
        buffer[o["B_MAX_ITER"]] = self.options.max_iterations
        buffer[o["B_MAX_HALV"]] = self.options.max_halvings
        #: The budget of every step but the warm-up [s]; 0: none.
        self.time_budget = time_budget(problem.Ts, self.options.time_budget)
        buffer[o["B_WORK_BUDGET"]] = work_budget(self.time_budget, self.options.ns_per_work, self.options.step_overhead_ns)
        buffer[o["B_NS_PER_WORK"]] = self.options.ns_per_work
        # The wall clock (real time) counts the C call only: the step's fixed cost comes off.
        wall = max(self.time_budget - 1e-9 * self.options.step_overhead_ns, 1e-9) if self.time_budget > 0 else 0.0
        buffer[o["B_TIME_BUDGET"]] = wall if self.options.wall_clock else 0.0
        buffer[o["B_MODE"]] = MODE_CODES.index(self.options.mode)
        buffer[o["B_HOM_STEPS"]] = self.options.homotopy_steps
        buffer[o["B_NEAR"]] = self.options.candidate_margin
        buffer[o["B_RESET"]] = 1.0
        self._held, self._warned, self._warm_up_work = 0, False, 0.0
        self._o = o
        self._scalars = self._solver.buffer[:len(SCALARS)]
        report = self._solver.view("B_CAND_REPORT", len(CANDIDATES) * len(REPORT_FIELDS))
        self._tried = report[REPORT_FIELDS.index("tried")::len(REPORT_FIELDS)]  # (NCAND,) view: 1.0 where run
        self._x_k = self._solver.view("O_XK", nx)
        self._u0 = self._solver.view("O_U0", nu)
        self._nodes = self._solver.view("O_S", (n + 1) * 2 * nx).reshape(n + 1, 2 * nx)
        self._u_nodes = self._solver.view("O_U", (n + 1) * nu).reshape(n + 1, nu)
        self._x_ref = self._solver.view("O_XREF", nx)
        self._constraint = self._solver.view("O_CK", nc)
        self._grid = problem.Ts * np.arange(n + 1)
        self.last: ControlResult | None = None

    def reset(self) -> None:
        """Forget the warm starts; the next sample starts cold."""
        self._solver.buffer[self._o["B_RESET"]] = 1.0
        self.last = None
        self._held, self._warned = 0, False

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Control to hold over ``[t, t + Ts)`` for the state ``x`` (nx,) measured at ``t`` [s].

        ``solve_time_ns`` is the whole step, from the call to the result (Python's clock);
        ``optimizer_time_ns`` the compiled solver's call alone (its own clock).
        """
        start = perf_counter_ns()
        o = self._o
        self._solver.buffer[o["B_T"]] = t
        self._x_k[:] = x
        self._solver.solve()
        b = self._scalars.tolist()  # the scalar slots as Python floats, in one conversion
        status, candidate = STATUS_CODES[int(b[o["B_STATUS"]])], CANDIDATE_CODES[int(b[o["B_CANDIDATE"]])]
        nodes = self._nodes.copy()
        nx = self.problem.nx
        result = ControlResult(
            u=self._u0.copy(),
            status=status,
            message=self._message(status, candidate),
            iterations=int(b[o["B_ITER"]]),
            residual=b[o["B_RESIDUAL"]],
            solve_time_ns=0,
            fallback=b[o["B_FALLBACK"]] != 0.0,
            cost=b[o["B_COST"]],
            candidate=candidate,
            t=t + self._grid,
            x=nodes[:, :nx],
            lam=nodes[:, nx:],
            u_hat=self._u_nodes.copy(),
            x_ref=self._x_ref.copy(),
            constraint=self._constraint.copy(),
            optimizer_time_ns=int(b[o["B_SOLVE_NS"]]),
            predicted_margin=b[o["B_PRED_MARGIN"]],
            predicted_fine=b[o["B_PRED_FINE"]] != 0.0,
            work=b[o["B_WORK"]],
        )
        result.solve_time_ns = perf_counter_ns() - start  # the clock stops once the result exists
        if self.last is None:
            self._warm_up_work = result.work  # the warm-up has no budget: what a cold sample needs
        if candidate == HOLD and status == "time_budget":
            self._held += 1
            if self._held == HELD_IN_A_ROW and not self._warned:
                self._warned = True
                self._say_budget_too_small()
        else:
            self._held = 0
        self.last = result
        return result

    def _say_budget_too_small(self) -> None:
        units = self._solver.buffer[self._o["B_WORK_BUDGET"]]
        _log.warning(
            "the solver's budget ran out on %d samples in a row and it held its previous plan each time: "
            "%.3g ms a sample is %.3g work units at %g ns a unit, and this problem's warm-up took %.3g; "
            "raise [solver] time_budget (0: no budget), or measure this machine's ns_per_work with "
            "cosim bench budget", HELD_IN_A_ROW, 1e3 * self.time_budget, units, self.options.ns_per_work,
            self._warm_up_work)

    def check_plan(self) -> float:
        """The last step's plan checked on the fine grid, off the critical path: its constraint margin.

        ``ControlResult.predicted_margin`` is on the fine grid only where roots competed
        (``predicted_fine``); this re-integrates the applied nodes with ``eval_substeps``
        RK4 steps per interval. ``inf`` without constraints.
        """
        return self._solver.check_plan()

    def check_logged_plan(self, t: float, x: np.ndarray, lam: np.ndarray) -> float:
        """:meth:`check_plan` of a plan another instance of this controller made, from its log.

        Where the log is written (the recorder, a live viewer), off the controller's CPU: the
        plan of sample time ``t`` [s] as its ``HorizonSolution`` holds it, nodes ``x`` and
        ``lam`` (n+1, nx). The same inputs, so the same margin, bit for bit. It overwrites
        this instance's own last plan.
        """
        self._solver.buffer[self._o["B_T"]] = t
        nx = self.problem.nx
        self._nodes[:, :nx] = x
        self._nodes[:, nx:] = lam
        return self._solver.check_plan()

    def candidate_report(self) -> dict[str, CandidateReport]:
        """What the last :meth:`step` did with each candidate start, by name."""
        return self._solver.candidate_report()

    def _message(self, status: str, candidate: str) -> str:
        if candidate == HOLD:
            return f"no usable root ({status}); holding the shifted previous solution"
        if self.options.mode != "feasible" or (candidate == "warm" and sum(self._tried.tolist()) <= 1):
            return f"{candidate} start {status}"  # the warm start alone: the report would say no more
        report = self.candidate_report()
        parts = []
        for name, row in report.items():
            if row.usable:
                parts.append(f"{name}: cost {row.cost:.6g}, margin {row.margin:.3g}, {row.iterations} it")
            elif row.tried:
                parts.append(f"{name}: {row.status} or same root")
        why = "cheapest feasible" if report[candidate].margin >= 0 else "no feasible root; least violation"
        return f"{candidate} won ({why}); " + "; ".join(parts)
