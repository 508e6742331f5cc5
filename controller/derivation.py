"""Automatic derivation of the PMP equations (paper eqs. 8, 18-20) with CasADi.

From a :class:`~controller.problem.OptimalControlProblem` this module builds, symbolically
(written out, with the paper's errata, in docs/derivation.md):

- the augmented integrand ``L = ||x - x_ref||_Q^2 + ||u - u_ref||_R^2 + kappa(x)`` (eqs. 6, 19),
- the Hamiltonian ``H = L + lam^T (f + g u)`` (eq. 8),
- the control law ``u* = sat(u_ref - 1/2 R^-1 g^T lam)`` (eqs. 16/18 with the sign of ``u_ref``
  corrected: docs/derivation.md, section "Errata of the paper", erratum 2),
- the canonical field ``z' = F(t, z)`` with ``z = (x, lam)``: ``x' = f + g u*``,
  ``lam' = -dH/dx (u = u*)`` including ``-dkappa/dx`` (eq. 20),
- the terminal residual ``lam(T) - dphi/dx`` with ``phi = ||x - x_ref||_P^2`` (eq. 15).

Nothing here is specific to a model: the derivatives come from CasADi's algorithmic
differentiation of the user's ``f`` and ``g``. Two continuation parameters
``par = (theta, sigma)`` enter the penalty: ``theta`` blends each Gaussian penalty with a
monotone one and ``sigma`` scales all penalties,
``kappa = sigma (theta kappa_gauss + (1 - theta) w max(0, C + margin)^2 + kappa_monotone)``
(``kappa_monotone``: the quadratic and barrier penalties, which need no blending);
``par = (1, 1)`` is the problem as posed (a scalar 1 broadcasts to it); docs/derivation.md,
section "Penalty kinds", says why the Gaussian penalty needs them.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.errors import ModelError
from controller.options import SolverOptions
from controller.problem import BarrierPenalty, GaussianPenalty, OptimalControlProblem, QuadraticPenalty

# Model code uses numpy ufuncs (np.exp, np.sin, ...) that dispatch to CasADi on symbols;
# keep CasADi's established behaviour for that and silence its notice about it.
if hasattr(ca.GlobalOptions, "setNumpyMode"):
    ca.GlobalOptions.setNumpyMode(-1)


@dataclass(frozen=True)
class PMPEquations:
    """The derived PMP system as CasADi functions (all dense, column vectors).

    Attributes
    ----------
    nx, nu, nc : int
        Numbers of states, inputs and soft constraints.
    field : casadi.Function
        ``(t, z, par) -> F`` with ``z = (x, lam)`` (2 nx,).
    field_lc : casadi.Function
        ``(t, z, par) -> (F, L, C)``: the field with the running cost and constraints of
        ``running``, for the passes that need no derivatives.
    field_jac : casadi.Function
        ``(t, z, par) -> dF/dz`` (2 nx, 2 nx).
    field_jv : casadi.Function
        ``(t, z, par, V) -> (F, dF/dz V, L, C)``, ``V`` of shape (2 nx, nx + 1); ``L`` and
        ``C`` as in ``running``, so one pass gives the residual, the cost and the margin.
    control : casadi.Function
        ``(t, z) -> u*`` (nu,).
    running : casadi.Function
        ``(t, z) -> (L, C)``: the integrand at ``u*`` with the true penalty, and ``C_i(x)`` (nc,).
    terminal : casadi.Function
        ``(t, z) -> (r, dr/dz, phi)``: residual ``lam - dphi/dx`` (nx,), its Jacobian (nx, 2 nx)
        and the terminal cost.
    reference : casadi.Function
        ``t -> (x_ref, u_ref)``.
    hamiltonian : casadi.Function
        ``(t, x, u, lam, par) -> H``.
    cost_integrand : casadi.Function
        ``(t, x, u, par) -> L`` for any ``u``.
    constraint : casadi.Function
        ``x -> C`` (nc,).
    """

    nx: int
    nu: int
    nc: int
    field: ca.Function
    field_lc: ca.Function
    field_jac: ca.Function
    field_jv: ca.Function
    control: ca.Function
    running: ca.Function
    terminal: ca.Function
    reference: ca.Function
    hamiltonian: ca.Function
    cost_integrand: ca.Function
    constraint: ca.Function

    def generated(self) -> list[ca.Function]:
        """The functions the compiled solver calls, in a fixed order."""
        return [self.field_lc, self.field_jv, self.control, self.running, self.terminal, self.reference]


def _column(values, n: int, what: str) -> ca.SX:
    """A CasADi column from a model's sequence output, checking its length."""
    if isinstance(values, (ca.SX, ca.DM)):
        column = ca.SX(values)
    else:
        items = list(np.asarray(values, dtype=object).reshape(-1))
        column = ca.vertcat(*[ca.SX(v) for v in items]) if items else ca.SX(0, 1)
    if column.shape != (n, 1):
        raise ModelError(f"{what} must have {n} entries, got shape {column.shape}")
    return column


def _reject_nan(expression: ca.SX, what: str) -> None:
    """Refuse constant NaN entries: what ``math.exp`` and friends return on a CasADi symbol."""
    for i in range(expression.numel()):
        entry = expression.nz[i] if expression.nnz() == expression.numel() else expression[i]
        if entry.is_constant() and math.isnan(float(entry)):
            raise ModelError(f"{what} evaluates to NaN on symbols (entry {i}); {SYMBOLIC_ADVICE}")


def _matrix(rows, n: int, m: int, what: str) -> ca.SX:
    if isinstance(rows, (ca.SX, ca.DM)):
        matrix = ca.SX(rows)
    else:
        array = np.asarray(rows, dtype=object)
        if array.shape != (n, m):
            raise ModelError(f"{what} must have shape ({n}, {m}), got {array.shape}")
        matrix = ca.vertcat(*[ca.horzcat(*[ca.SX(v) for v in row]) for row in array])
    if matrix.shape != (n, m):
        raise ModelError(f"{what} must have shape ({n}, {m}), got {matrix.shape}")
    return matrix


#: How to write a model that CasADi can trace; part of every "cannot be evaluated on symbols" message.
SYMBOLIC_ADVICE = (
    "write it with arithmetic and numpy ufuncs (np.sin, np.exp, np.fmax, ...): no `if` on the state "
    "(use np.where(condition, a, b)), no float() or math module"
)


def symbolic_model(model, nx: int, nu: int, name: str = "the model") -> tuple[ca.SX, ca.SX, ca.SX]:
    """A control-affine model's ``f`` and ``g`` traced on CasADi symbols.

    Parameters
    ----------
    model : ControlAffineModel
        Called as ``f(x)`` and ``g(x)`` with ``x`` a list of ``nx`` scalar symbols.
    nx, nu : int
        Numbers of states and inputs.
    name : str
        How messages call the model (``"the controller model"``).

    Returns
    -------
    x : casadi.SX
        The symbols (nx, 1).
    f, g : casadi.SX
        ``f(x)`` (nx, 1) and ``g(x)`` (nx, nu).

    Raises
    ------
    ModelError
        Naming ``f(x)`` or ``g(x)``: if it raises on symbols (``if x[0] > 0:``), returns NaN
        (``math.exp``, ``float(x[0])``) or has the wrong shape.
    """
    x = ca.SX.sym("x", nx)
    xs = ca.vertsplit(x)
    traced = []
    for what, call, shape in (("f(x)", model.f, lambda v: _column(v, nx, "f(x)")),
                              ("g(x)", model.g, lambda v: _matrix(v, nx, nu, "g(x)"))):  # fmt: skip
        try:
            value = shape(call(xs))
        except ModelError as exc:
            raise ModelError(f"{name}'s {exc}") from exc
        except Exception as exc:  # the user's code failed on symbols
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            # CasADi prefixes its messages with a source location (".../casadi/core/sx_elem.cpp:166: ").
            reason = re.sub(r"^\S*\.(?:cpp|hpp):\d+:\s*", "", reason).rstrip(".")
            raise ModelError(
                f"{name}'s {what} cannot be evaluated on symbols: {type(exc).__name__}: {reason}; {SYMBOLIC_ADVICE}"
            ) from exc
        _reject_nan(value, f"{name}'s {what}")
        traced.append(value)
    return x, traced[0], traced[1]


def _reference(problem: OptimalControlProblem, t: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Symbolic ``x_ref(t)`` and ``u_ref(t)``."""
    nx, nu = problem.nx, problem.nu
    x_ref = problem.x_ref(t) if callable(problem.x_ref) else np.asarray(problem.x_ref, dtype=float)
    x_ref = _column(x_ref, nx, "x_ref(t)")
    if problem.u_ref is None:
        u_ref = ca.SX.zeros(nu, 1)
    elif isinstance(problem.u_ref, str):  # "feedforward" (validated by the problem)
        f = _column(problem.model.f(ca.vertsplit(x_ref)), nx, "f(x)")
        g = _matrix(problem.model.g(ca.vertsplit(x_ref)), nx, nu, "g(x)")
        x_ref_dot = ca.jacobian(x_ref, t)
        # Least-squares input that best holds the model on the reference (Remark 1).
        u_ref = ca.solve(g.T @ g, g.T @ (x_ref_dot - f))
    elif callable(problem.u_ref):
        u_ref = _column(problem.u_ref(t), nu, "u_ref(t)")
    else:
        u_ref = _column(np.asarray(problem.u_ref, dtype=float), nu, "u_ref")
    return x_ref, u_ref


def _penalty(problem: OptimalControlProblem, options: SolverOptions, x: ca.SX, theta: ca.SX, sigma: ca.SX):
    """Penalty at continuation level ``(theta, sigma)``, the true penalty, and the constraint values."""
    xs = ca.vertsplit(x)
    blended, true, values = ca.SX(0), ca.SX(0), []
    for penalty in problem.penalties:
        c = ca.SX(penalty.constraint(xs))
        if c.shape != (1, 1):
            raise ModelError(f"constraint {penalty.name!r} must return one scalar, got shape {c.shape}")
        values.append(c)
        if isinstance(penalty, GaussianPenalty):
            gauss = penalty.a * ca.exp(-penalty.b * c**2)
            monotone = options.monotone_weight * ca.fmax(0, c + options.monotone_margin) ** 2
            blended += theta * gauss + (1 - theta) * monotone
            true += gauss
        elif isinstance(penalty, QuadraticPenalty):
            quad = penalty.weight * ca.fmax(0, c + penalty.margin) ** 2
            blended += quad
            true += quad
        elif isinstance(penalty, BarrierPenalty):
            barrier = penalty.value(-c)
            blended += barrier
            true += barrier
        else:  # pragma: no cover - the problem's type excludes it
            raise ModelError(f"unknown penalty type {type(penalty).__name__}")
    constraint = ca.vertcat(*values) if values else ca.SX(0, 1)
    return sigma * blended, true, constraint


def derive(problem: OptimalControlProblem, options: SolverOptions | None = None) -> PMPEquations:
    """Derive the PMP two-point boundary value problem (20) of ``problem``.

    Parameters
    ----------
    problem : OptimalControlProblem
    options : SolverOptions, optional
        Only the monotone-penalty settings of the homotopy are used.

    Returns
    -------
    PMPEquations

    Raises
    ------
    ModelError
        If the model's ``f``/``g`` or a constraint cannot be evaluated on symbols or have the
        wrong shapes.
    """
    options = options or SolverOptions()
    nx, nu = problem.nx, problem.nu
    t = ca.SX.sym("t")
    x, f, g = symbolic_model(problem.model, nx, nu)
    lam = ca.SX.sym("lam", nx)
    u = ca.SX.sym("u", nu)
    par = ca.SX.sym("par", 2)
    theta, sigma = par[0], par[1]
    z = ca.vertcat(x, lam)
    try:
        x_ref, u_ref = _reference(problem, t)
        kappa, kappa_true, constraint = _penalty(problem, options, x, theta, sigma)
        for expression, what in ((x_ref, "x_ref(t)"), (u_ref, "u_ref(t)"), (constraint, "a constraint C(x)")):
            _reject_nan(expression, what)
    except ModelError:
        raise
    except Exception as exc:  # the user's reference or constraint code failed on symbols
        raise ModelError(
            f"the reference or a constraint cannot be evaluated on symbols ({type(exc).__name__}: {exc}); "
            f"{SYMBOLIC_ADVICE}"
        ) from exc

    Q, R, P = (ca.DM(m) for m in (problem.Q, problem.R, problem.P))
    ex, eu = x - x_ref, u - u_ref
    tracking = ex.T @ Q @ ex + eu.T @ R @ eu
    integrand = tracking + kappa
    hamiltonian = integrand + lam.T @ (f + g @ u)

    # Minimiser of H over u: H is quadratic in u with Hessian 2R (eq. 16 with the sign of u_ref
    # corrected, docs/derivation.md, section "Control law").
    u_free = u_ref - 0.5 * ca.solve(R, g.T @ lam)
    u_star = ca.fmin(ca.fmax(u_free, ca.DM(problem.u_min)), ca.DM(problem.u_max)) if problem.input_bounded else u_free

    # dH/dx with u held fixed, then u = u*: equals the total derivative (envelope argument).
    lam_dot = -ca.substitute(ca.gradient(hamiltonian, x), u, u_star)
    x_dot = ca.substitute(f + g @ u, u, u_star)
    field = ca.densify(ca.vertcat(x_dot, lam_dot))
    jac = ca.densify(ca.jacobian(field, z))
    V = ca.SX.sym("V", 2 * nx, nx + 1)

    phi = ex.T @ P @ ex
    residual = ca.densify(lam - ca.gradient(phi, x))
    running = ca.substitute(tracking + kappa_true, u, u_star)

    def fn(name, inputs, outputs, in_names, out_names):
        return ca.Function(name, inputs, [ca.densify(o) for o in outputs], in_names, out_names)

    return PMPEquations(
        nx=nx,
        nu=nu,
        nc=int(constraint.shape[0]),
        field=fn("pmpm_field", [t, z, par], [field], ["t", "z", "par"], ["F"]),
        field_lc=fn("pmpm_field_lc", [t, z, par], [field, running, constraint], ["t", "z", "par"], ["F", "L", "C"]),
        field_jac=fn("pmpm_field_jac", [t, z, par], [jac], ["t", "z", "par"], ["J"]),
        field_jv=fn(
            "pmpm_field_jv", [t, z, par, V], [field, jac @ V, running, constraint],
            ["t", "z", "par", "V"], ["F", "JV", "L", "C"],
        ),
        control=fn("pmpm_control", [t, z], [u_star], ["t", "z"], ["u"]),
        running=fn("pmpm_running", [t, z], [running, constraint], ["t", "z"], ["L", "C"]),
        terminal=fn(
            "pmpm_terminal", [t, z], [residual, ca.jacobian(residual, z), phi], ["t", "z"], ["r", "E", "phi"]
        ),
        reference=fn("pmpm_reference", [t], [x_ref, u_ref], ["t"], ["x_ref", "u_ref"]),
        hamiltonian=fn("pmpm_hamiltonian", [t, x, u, lam, par], [hamiltonian], ["t", "x", "u", "lam", "par"], ["H"]),
        cost_integrand=fn("pmpm_integrand", [t, x, u, par], [integrand], ["t", "x", "u", "par"], ["L"]),
        constraint=fn("pmpm_constraint", [x], [constraint], ["x"], ["C"]),
    )
