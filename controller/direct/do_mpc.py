"""do-mpc, the Python NMPC framework, on the very problem the PMP controller solves.

:class:`DoMPCController` hands do-mpc (``do_mpc.controller.MPC``, PyPI ``do-mpc``) the same
model, cost, penalties, references, input box and horizon, and keeps do-mpc's own defaults for
everything else: orthogonal collocation on one finite element per sampling interval (Radau,
degree 2), IPOPT with its default options (MUMPS, ``tol = 1e-8``), and do-mpc's warm start (the
previous solution, unshifted, as the next initial guess). This is the only module that imports
do-mpc, and only when a controller is built.

How the problem maps onto do-mpc
--------------------------------
- **Model**: ``x' = f(x) + g(x) u``, the problem's control-affine model evaluated on CasADi
  symbols (:attr:`Transcription.dynamics <controller.direct.transcription.Transcription>`).
- **Time**: the one time-varying parameter (tvp) is the time ``t_k = t + k Ts`` of each horizon
  node ``k = 0..n``; the references ``x_ref(t_k)``, ``u_ref(t_k)`` (``"feedforward"`` included) are
  the PMP derivation's own functions of that time, evaluated inside the NLP. A step assigns the
  whole ``(n+1)``-vector of node times at once (filling do-mpc's template field by field costs
  about 1 ms per step).
- **Cost**: do-mpc's objective is ``sum_k lterm(x_k, u_k, tvp_k) + mterm(x_n, tvp_n)`` with
  ``lterm`` evaluated once per interval, at its start, and *not* multiplied by the interval's
  length (``do_mpc.controller.MPC._prepare_nlp``). So ``lterm = Ts L(t_k, x_k, u_k)`` with ``L``
  the PMP integrand (tracking, input and every penalty, eqs. 7, 19), which makes the objective
  the left-rectangle quadrature of the PMP cost integral on the sampling grid, and ``mterm =
  ||x_n - x_ref(t + Tp)||_P^2``, the PMP terminal cost.
- **Input box**: ``u_min``/``u_max`` as do-mpc bounds on the input.

Timing
------
``ControlResult.solve_time_ns`` is the wall time of ``make_step``: what a do-mpc user waits for
(the tvp function, do-mpc's bookkeeping and its data log included). The IPOPT call alone (CasADi's
``nlpsol`` statistic ``t_wall_total``) is the result's ``optimizer_time_ns``.
"""
from __future__ import annotations

import time
import warnings
from typing import Any

import casadi as ca
import numpy as np

from controller.direct.multiple_shooting import _nlp_status
from controller.direct.transcription import Transcription
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem
from controller.result import ControlResult

#: The method name :func:`controller.direct.make_direct_controller` knows it by.
NAME = "do-mpc"



def _import_do_mpc() -> Any:
    """``do_mpc``, without its import-time notices about the optional features it ships without."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r"The (ONNX|opcua|approximateMPC) feature", category=UserWarning, module=r"do_mpc\."
        )
        import do_mpc
    return do_mpc


class DoMPCController:
    """do-mpc's MPC with IPOPT on the PMP controller's problem (module docstring).

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem.
    options : SolverOptions
        ``substeps``: the RK4 grid of the path predicted for a held (fallback) plan only; do-mpc
        solves on its own collocation grid.
    tolerance : float or None
        IPOPT ``tol``; None keeps IPOPT's default (1e-8).
    max_iterations : int or None
        IPOPT ``max_iter``; None keeps IPOPT's default (3000).
    keep_history : bool
        Keep do-mpc's log of every sample in ``mpc.data`` (do-mpc's default). Off by default: the
        log grows by ``np.append``, which copies it whole each sample, so ``make_step`` costs more
        the longer the run: on the paper's scenario the kept log added a median 0.10 ms per step
        in the first quarter of 2 pi s and 0.41 ms in the last (``benchmarks/dompc_peer.txt``),
        and it grows linearly on. Off, the log is cleared before each step (outside the timed
        call) and ``make_step`` logs one sample, as in a run's first steps. The controls are the
        same either way.
    name : str
        Method name for messages.

    Attributes
    ----------
    mpc : do_mpc.controller.MPC
        The do-mpc controller, set up.
    """

    def __init__(
        self,
        problem: OptimalControlProblem,
        *,
        options: SolverOptions,
        tolerance: float | None = None,
        max_iterations: int | None = None,
        keep_history: bool = False,
        name: str = NAME,
    ) -> None:
        do_mpc = _import_do_mpc()
        self.name = name
        self.keep_history = keep_history
        self.problem = problem
        self.transcription = tr = Transcription(problem, options)
        n, Ts = problem.horizon_steps, problem.Ts

        model = do_mpc.model.Model("continuous", "SX")
        x = model.set_variable("_x", "x", shape=(problem.nx, 1))
        u = model.set_variable("_u", "u", shape=(problem.nu, 1))
        t = model.set_variable("_tvp", "t")
        model.set_rhs("x", tr.dynamics(x, u))
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = n
        mpc.settings.t_step = Ts
        mpc.settings.supress_ipopt_output()  # output only: IPOPT's banner and iteration log per step
        mpc.settings.nlpsol_opts["record_time"] = True  # CasADi then reports t_wall_total (no effect on IPOPT)
        if tolerance is not None:
            mpc.settings.nlpsol_opts["ipopt.tol"] = tolerance
        if max_iterations is not None:
            mpc.settings.nlpsol_opts["ipopt.max_iter"] = max_iterations
        mpc.set_objective(lterm=Ts * tr.integrand(t, x, u), mterm=tr.terminal(x, t))
        # Zero: the PMP problem has no input-rate term. Setting it also spares do-mpc's 2 s
        # sleep that warns about an unset rterm at setup.
        mpc.set_rterm(u=np.zeros(problem.nu))
        for side, bound in (("lower", problem.u_min), ("upper", problem.u_max)):
            if np.any(np.isfinite(bound)):
                mpc.bounds[side, "_u", "u"] = bound
        self._tvp = mpc.get_tvp_template()
        self._node_offsets = Ts * np.arange(n + 1)
        mpc.set_tvp_fun(self._node_times)
        mpc.setup()
        self.mpc = mpc

        # Flat indices of the predicted states at the nodes and of the inputs in do-mpc's
        # solution vector, and its objective as a function of solution and parameters.
        self._x_index = np.array([mpc.opt_x.f["_x", k, 0, -1] for k in range(n + 1)])
        self._u_index = np.array([mpc.opt_x.f["_u", k, 0] for k in range(n)])
        self._objective = ca.Function("objective", [mpc.opt_x, mpc.opt_p], [mpc.nlp_obj])
        self._predict = tr.shooting(n)[2]
        self.reset()

    def _node_times(self, t_now: Any) -> Any:
        """do-mpc's tvp function: the times of the horizon nodes from ``t_now`` [s], one assignment."""
        self._tvp.master = ca.DM(float(np.asarray(t_now).reshape(-1)[0]) + self._node_offsets)
        return self._tvp

    def reset(self) -> None:
        """Forget the warm start and do-mpc's history (a new run)."""
        self._previous: np.ndarray | None = None
        self.mpc.reset_history()

    def _cold_start(self, t: float, x: np.ndarray) -> None:
        """do-mpc's initial guess: the measured state and ``u_ref(t)`` (clipped) all along the horizon."""
        self.mpc.x0 = x
        self.mpc.u0 = self.transcription.initial_inputs(t, 1)[0]
        self.mpc.set_initial_guess()

    def step(self, t: float, x: np.ndarray) -> ControlResult:
        """Solve do-mpc's NLP at ``(t, x)`` (nx,) and return the first input, see :class:`ControlResult`."""
        tr, mpc = self.transcription, self.mpc
        x = tr.measured(x)
        if self._previous is None:
            self._cold_start(t, x)
        if not self.keep_history:
            mpc.reset_history()
        guess = mpc.opt_x_num.master
        mpc.t0 = float(t)
        start = time.perf_counter_ns()
        mpc.make_step(x.reshape(-1, 1))
        elapsed = time.perf_counter_ns() - start
        stats = mpc.solver_stats
        w = np.asarray(mpc.opt_x_num_unscaled.cat).reshape(-1)
        cost = float(self._objective(mpc.opt_x_num, mpc.opt_p_num))
        status = _nlp_status(stats)
        message = f"{self.name}: {stats.get('return_status', '')}"
        if status != "failed" and not (np.all(np.isfinite(w)) and np.isfinite(cost)):
            status, message = "non_finite", f"{self.name}: the solution is not finite"
        if status in ("failed", "non_finite"):
            mpc.opt_x_num.master = guess  # else do-mpc starts the next solve from the failed iterate
            U = self._held(t)
            X, cost = self._predict(x, t, U.reshape(-1))
            X, cost = np.asarray(X).T, float(cost)
            message += "; holding the shifted previous solution"
        else:
            U, X = w[self._u_index], w[self._x_index]
        self._previous = U
        # IPOPT's final constraint violation and dual infeasibility (its own convergence measures).
        iterations = stats.get("iterations") or {}
        residual = max(float(iterations[k][-1]) if iterations.get(k) else np.nan for k in ("inf_pr", "inf_du"))
        return tr.result(
            t, x, U, X,
            status=status,
            message=message,
            iterations=int(stats.get("iter_count", 0)),
            residual=residual,
            solve_time_ns=elapsed,
            cost=cost,
            optimizer_time_ns=round(float(stats["t_wall_total"]) * 1e9),
        )

    def _held(self, t: float) -> np.ndarray:
        """The previous inputs (n, nu) shifted by one ``Ts``; before any, ``u_ref`` clipped to the box."""
        if self._previous is None:
            return self.transcription.initial_inputs(t, self.problem.horizon_steps)
        return np.vstack([self._previous[1:], self._previous[-1:]])
