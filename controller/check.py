"""Built-in checks of the derived PMP equations against finite differences.

Usable on any user model: ``cosim check SCENARIO.toml`` runs both at the scenario's x0.

- :func:`check_field`: the canonical field equals ``(dH/dlam, -dH/dx)`` by central
  differences of the Hamiltonian (8), with ``u`` held at ``u*`` — this checks the
  derivation, penalties included, without solving anything.
- :func:`check_costate`: the co-state at the start of the horizon equals the gradient
  of the optimal cost with respect to the measured state, ``lam(t_k) = dJ*/dx_k`` (the
  adjoint gradient), by central differences of re-solved problems.
- :func:`predicted_margin`: the constraint margin of a predicted horizon between its nodes,
  the Python twin of the compiled driver's fine-grid check (``ControlResult.predicted_margin``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from controller.derivation import PMPEquations
from controller.options import SolverOptions
from controller.problem import OptimalControlProblem


@dataclass(frozen=True)
class FieldCheck:
    """Derived field vs finite differences of H at one point.

    Attributes
    ----------
    field : ndarray, shape (2 nx,)
        ``(x', lam')`` from the derived equations.
    finite_difference : ndarray, shape (2 nx,)
        ``(dH/dlam, -dH/dx)`` by central differences.
    relative_error : float
        ``max |field - fd| / (1 + max |fd|)``.
    """

    field: np.ndarray
    finite_difference: np.ndarray
    relative_error: float


@dataclass(frozen=True)
class CostateCheck:
    """Co-state vs the finite-difference gradient of the optimal cost.

    Attributes
    ----------
    lam0 : ndarray, shape (nx,)
        Co-state at the start of the horizon, on the last grid tried.
    gradient : ndarray, shape (nx,)
        Central differences of the optimal cost J*(x_k), on the same grid.
    relative_error : float
        ``max |lam0 - gradient| / max(1, max |gradient|)`` on that grid.
    status : str
        Solver status of the unperturbed solve on that grid.
    substeps : int
        RK4 steps per sampling interval of that grid.
    errors : tuple of (int, float)
        ``(substeps, relative_error)`` of each grid tried, the solver's own first.
    """

    lam0: np.ndarray
    gradient: np.ndarray
    relative_error: float
    status: str
    substeps: int = 0
    errors: tuple[tuple[int, float], ...] = ()


def check_field(equations: PMPEquations, t: float, x: np.ndarray, lam: np.ndarray,
                par: tuple[float, float] = (1.0, 1.0), step: float = 1e-6) -> FieldCheck:
    """Compare the derived field with central differences of the Hamiltonian.

    Parameters
    ----------
    equations : PMPEquations
    t : float
        Time [s].
    x, lam : array_like, shape (nx,)
        State and co-state.
    par : (float, float)
        Continuation level ``(theta, sigma)``; ``(1, 1)`` is the problem as posed.
    step : float
        Relative difference step.
    """
    x, lam = np.asarray(x, dtype=float), np.asarray(lam, dtype=float)
    z = np.concatenate([x, lam])
    field = np.array(equations.field(t, z, par)).ravel()
    u = np.array(equations.control(t, z)).ravel()

    def H(xx: np.ndarray, ll: np.ndarray) -> float:
        return float(equations.hamiltonian(t, xx, u, ll, par))

    n = x.size
    fd = np.empty(2 * n)
    for i in range(n):
        h = step * (1.0 + abs(x[i]))
        e = np.zeros(n)
        e[i] = h
        fd[n + i] = -(H(x + e, lam) - H(x - e, lam)) / (2 * h)
        h = step * (1.0 + abs(lam[i]))
        e = np.zeros(n)
        e[i] = h
        fd[i] = (H(x, lam + e) - H(x, lam - e)) / (2 * h)
    error = float(np.max(np.abs(field - fd)) / (1.0 + np.max(np.abs(fd))))
    return FieldCheck(field=field, finite_difference=fd, relative_error=error)


def check_costate(problem: OptimalControlProblem, t: float, x: np.ndarray, options: SolverOptions | None = None,
                  step: float = 1e-4, target: float = 1e-5, refinements: int = 3) -> CostateCheck:
    """Compare the co-state with finite differences of the optimal cost, refining the grid until they agree.

    Each perturbed problem is solved from a cold start with a tight tolerance, so the
    check does not depend on warm-start history.

    Parameters
    ----------
    problem : OptimalControlProblem
    t : float
        Sample time [s].
    x : array_like, shape (nx,)
        Measured state.
    options : SolverOptions, optional
        Solver settings (the tolerance is tightened to 1e-13).
    step : float
        Relative difference step.
    target : float
        Relative error at which the check stops refining (every solve converged).
    refinements : int
        Most times the grid is refined fourfold after the solver's own.

    Notes
    -----
    Both sides are of the solver's grid (``substeps`` RK4 steps per ``Ts``): the co-state is
    integrated backwards along it and the cost is its quadrature, so they differ by the grid's
    discretisation error even when the derivation is right. That error is largest where an
    input bound saturates (the control law (18) has kinks inside RK4 steps) or ``Ts`` is long:
    1e-5 to 1e-3 on the shipped crane and on a bounded double integrator. It falls as
    ``h^2`` when the grid is refined; an error of the derivation does not, so a check that still
    fails on the finest grid points at the equations.
    """
    from controller.pmp import PMPController

    options = replace(options or SolverOptions(), method="pmp", mode="fast", tolerance=1e-13, max_iterations=200)
    x = np.asarray(x, dtype=float)
    errors: list[tuple[int, float]] = []
    for level in range(refinements + 1):
        controller = PMPController(problem, replace(options, substeps=options.substeps * 4**level))

        statuses = []

        def solve(xx: np.ndarray):
            controller.reset()
            result = controller.step(t, xx)
            statuses.append(result.status)
            return result

        base = solve(x)
        gradient = np.empty(x.size)
        for i in range(x.size):
            h = step * (1.0 + abs(x[i]))
            e = np.zeros(x.size)
            e[i] = h
            gradient[i] = (solve(x + e).cost - solve(x - e).cost) / (2 * h)
        lam0 = base.lam[0]
        error = float(np.max(np.abs(lam0 - gradient)) / max(1.0, np.max(np.abs(gradient))))
        errors.append((options.substeps * 4**level, error))
        if error < target and set(statuses) == {"converged"}:
            break
    return CostateCheck(lam0=lam0, gradient=gradient, relative_error=error, status=base.status,
                        substeps=errors[-1][0], errors=tuple(errors))


def predicted_margin(equations: PMPEquations, t: np.ndarray, x: np.ndarray, lam: np.ndarray,
                     substeps: int = 8) -> float:
    """The constraint margin of a predicted horizon, evaluated finely between its nodes.

    Each interval ``[t_i, t_{i+1}]`` is integrated from the node ``(x_i, lam_i)`` with
    ``substeps`` RK4 steps of the canonical field (as posed), and the constraints are
    evaluated at every RK4 stage point and at the nodes, as the compiled driver does for
    ``ControlResult.predicted_margin``; this is its independent check in Python.

    Parameters
    ----------
    equations : PMPEquations
    t : ndarray, shape (N+1,)
        Node times [s].
    x, lam : ndarray, shape (N+1, nx)
        Predicted state and co-state at the nodes.
    substeps : int
        RK4 steps per interval.

    Returns
    -------
    float
        ``min -max_i C_i`` over the evaluated points [C-units]; ``inf`` without constraints.
    """
    if equations.nc == 0:
        return float("inf")
    par = (1.0, 1.0)
    worst = -np.inf

    def visit(z: np.ndarray) -> None:
        nonlocal worst
        worst = max(worst, float(np.max(np.array(equations.constraint(z[: equations.nx])))))

    def F(tt: float, z: np.ndarray) -> np.ndarray:
        visit(z)
        return np.array(equations.field(tt, z, par)).ravel()

    for i in range(len(t) - 1):
        z = np.concatenate([x[i], lam[i]])
        h = (t[i + 1] - t[i]) / substeps
        for m in range(substeps):
            tm = t[i] + m * h
            k1 = F(tm, z)
            k2 = F(tm + h / 2, z + h / 2 * k1)
            k3 = F(tm + h / 2, z + h / 2 * k2)
            k4 = F(tm + h, z + h * k3)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    visit(np.concatenate([x[-1], lam[-1]]))
    return -worst
