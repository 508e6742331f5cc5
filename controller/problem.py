"""The receding-horizon optimal control problem (paper eqs. 1-7, 19, 24), as frozen data.

A problem is described once, validated once here, and then handed to
:func:`controller.derivation.derive` and the solvers. The problem and the equations derived
from it are written out in docs/derivation.md.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from controller.errors import ProblemError

#: A function of time returning a sequence of expressions (floats or CasADi symbols).
TimeFunction = Callable[[Any], Sequence[Any]]
#: A function of the state returning one scalar expression.
StateFunction = Callable[[Any], Any]


@runtime_checkable
class ControlAffineModel(Protocol):
    """A control-affine model ``x' = f(x) + g(x) u`` (eq. 1).

    ``f`` and ``g`` must use arithmetic and numpy ufuncs only (``np.exp``, ``np.sin``,
    ...), so that the same code evaluates on floats and on CasADi symbols.
    """

    state_names: Sequence[str]
    input_names: Sequence[str]

    def f(self, x: Any) -> Sequence[Any]:
        """Drift, a sequence of ``nx`` expressions."""

    def g(self, x: Any) -> Sequence[Sequence[Any]]:
        """Input matrix, ``nx`` rows of ``nu`` expressions."""


@dataclass(frozen=True)
class GaussianPenalty:
    """Exterior Gaussian penalty ``kappa(x) = a exp(-b C(x)^2)`` for ``C(x) <= 0`` (eq. 24).

    Tall and narrow: it peaks on the boundary ``C = 0`` and decays on both sides, a ridge
    rather than a wall (docs/derivation.md, section "Gaussian penalty (eq. 24)").

    Parameters
    ----------
    constraint : callable
        ``C(x)``; the state is admissible where ``C(x) <= 0``.
    a : float
        Height of the ridge [cost units / s].
    b : float
        Sharpness [1 / C-units^2]; the ridge half-width is about ``1 / sqrt(b)``.
    name : str
        Label used in logs and plots.
    """

    constraint: StateFunction
    a: float
    b: float
    name: str = "constraint"

    def __post_init__(self) -> None:
        _require_positive(f"penalty {self.name!r}: a", self.a)
        _require_positive(f"penalty {self.name!r}: b", self.b)


@dataclass(frozen=True)
class QuadraticPenalty:
    """Monotone exterior penalty ``kappa(x) = w * max(0, C(x) + margin)^2``.

    Unlike the Gaussian ridge it grows monotonically into the forbidden region, so it has
    no "through" root; ``C^1`` as Assumption 3.5 asks.

    Parameters
    ----------
    constraint : callable
        ``C(x)``; admissible where ``C(x) <= 0``.
    weight : float
        ``w`` [cost units / (s C-units^2)].
    margin : float
        The penalty starts ``margin`` C-units before the boundary.
    name : str
        Label used in logs and plots.
    """

    constraint: StateFunction
    weight: float
    margin: float = 0.0
    name: str = "constraint"

    def __post_init__(self) -> None:
        _require_positive(f"penalty {self.name!r}: weight", self.weight)
        if not np.isfinite(self.margin) or self.margin < 0:
            raise ProblemError(f"penalty {self.name!r}: margin must be finite and >= 0, got {self.margin}")


@dataclass(frozen=True)
class BarrierPenalty:
    """Relaxed logarithmic barrier on the slack ``z = -C(x)``, truncated at a cutoff.

    ``kappa = beta(-C(x))`` with (docs/derivation.md, section "Relaxed log barrier")::

        beta(z) = 0                                              z >= c
                  mu (-ln(z / c) + z / c - 1)                    delta <= z <= c
                  beta(delta) + beta'(delta) (z - delta)
                              + beta''(delta) (z - delta)^2 / 2  z < delta

    Zero away from the constraint (``z >= c``), value and slope zero at the cutoff ``c``,
    value, slope and curvature matched at ``delta`` (Feller & Ebenbauer's relaxation;
    Hauser & Saccon): ``C^1``, convex, monotone and finite everywhere, so it is defined in
    the forbidden region too and grows there like a quadratic.

    Parameters
    ----------
    constraint : callable
        ``C(x)``; admissible where ``C(x) <= 0``.
    mu : float
        Barrier weight [cost units / s].
    delta : float
        Relaxation point [C-units], ``0 < delta < cutoff``.
    cutoff : float
        Where the barrier starts [C-units before the boundary].
    name : str
        Label used in logs and plots.
    """

    constraint: StateFunction
    mu: float
    delta: float
    cutoff: float
    name: str = "constraint"

    def __post_init__(self) -> None:
        for key in ("mu", "delta", "cutoff"):
            _require_positive(f"penalty {self.name!r}: {key}", getattr(self, key))
        if self.delta >= self.cutoff:
            raise ProblemError(
                f"penalty {self.name!r}: delta ({self.delta}) must be below the cutoff ({self.cutoff})"
            )

    def value(self, z):
        """``beta(z)`` on floats, numpy arrays or CasADi symbols, with ``z = -C`` [C-units]."""
        mu, delta, c = self.mu, self.delta, self.cutoff
        z_top = np.fmin(z, c)                      # beyond the cutoff: beta(c) = 0, slope 0
        z_log = np.fmax(z_top, delta)              # where the logarithm is evaluated
        step = z_top - z_log                       # < 0 only below delta
        slope = mu * (1.0 / c - 1.0 / delta)       # beta'(delta)
        curvature = mu / delta**2                  # beta''(delta)
        return mu * (-np.log(z_log / c) + z_log / c - 1.0) + slope * step + 0.5 * curvature * step**2


Penalty = GaussianPenalty | QuadraticPenalty | BarrierPenalty


@dataclass(frozen=True)
class OptimalControlProblem:
    """Bolza problem (2)-(7) with penalties (19), solved every ``Ts`` over ``Tp = n Ts``.

    Parameters
    ----------
    model : ControlAffineModel
        The controller's model.
    Q, P : array_like, shape (nx,) or (nx, nx)
        State and terminal weights (a vector means a diagonal matrix), positive semidefinite.
    R : array_like, shape (nu,) or (nu, nu)
        Input weight, positive definite; diagonal when the input is bounded.
    x_ref : callable or array_like
        State reference ``x_ref(t)`` returning ``nx`` expressions of ``t`` [s], or a constant.
    u_ref : callable, array_like, "feedforward" or None
        Input reference. ``None`` is zero; ``"feedforward"`` is the input that holds the
        model on ``x_ref``: ``u_ref = g(x_ref)^+ (x_ref' - f(x_ref))`` (Remark 1;
        docs/derivation.md, section "The input reference").
    u_min, u_max : array_like, shape (nu,)
        Input box (Assumption 3.2); ``-inf`` / ``inf`` for unbounded.
    penalties : sequence of GaussianPenalty, QuadraticPenalty or BarrierPenalty
        Soft state constraints added to the integrand (eq. 19).
    Ts : float
        Sampling period [s].
    horizon_steps : int
        ``n`` in ``Tp = n Ts``.
    """

    model: ControlAffineModel
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    x_ref: TimeFunction | np.ndarray
    Ts: float
    horizon_steps: int
    u_ref: TimeFunction | np.ndarray | str | None = None
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None
    penalties: tuple[Penalty, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not isinstance(self.model, ControlAffineModel):
            raise ProblemError("model must have state_names, input_names, f(x) and g(x)")
        nx, nu = self.nx, self.nu
        if nx == 0 or nu == 0:
            raise ProblemError("model must have at least one state and one input")
        set_ = object.__setattr__
        set_(self, "Q", _weight("Q", self.Q, nx, definite=False))
        set_(self, "R", _weight("R", self.R, nu, definite=True))
        set_(self, "P", _weight("P", self.P, nx, definite=False))
        set_(self, "u_min", _bound("u_min", self.u_min, nu, -np.inf))
        set_(self, "u_max", _bound("u_max", self.u_max, nu, np.inf))
        if np.any(self.u_min >= self.u_max):
            raise ProblemError(f"u_min must be below u_max, got {self.u_min} and {self.u_max}")
        if self.input_bounded and np.count_nonzero(self.R - np.diag(np.diag(self.R))):
            raise ProblemError(
                "R must be diagonal when the input is bounded: the saturated control law (18) "
                "is the box minimiser of H only for a diagonal R"
            )
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise ProblemError(f"Ts must be a positive number of seconds, got {self.Ts}")
        if int(self.horizon_steps) != self.horizon_steps or self.horizon_steps < 1:
            raise ProblemError(f"horizon_steps must be an integer >= 1, got {self.horizon_steps}")
        if isinstance(self.u_ref, str) and self.u_ref != "feedforward":
            raise ProblemError(f"u_ref must be a function, an array, None or 'feedforward', got {self.u_ref!r}")
        set_(self, "penalties", tuple(self.penalties))

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.model.state_names)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.model.input_names)

    @property
    def Tp(self) -> float:
        """Prediction horizon ``n Ts`` [s]."""
        return self.horizon_steps * self.Ts

    @property
    def input_bounded(self) -> bool:
        """Whether any input bound is finite."""
        return bool(np.any(np.isfinite(self.u_min)) or np.any(np.isfinite(self.u_max)))


def _require_positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ProblemError(f"{name} must be a positive finite number, got {value}")


def _weight(name: str, value: Any, n: int, *, definite: bool) -> np.ndarray:
    """A weight as a symmetric (n, n) float matrix, from a diagonal or a full matrix."""
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{name} must be numbers, got {value!r}") from exc
    if w.ndim == 1 and w.shape == (n,):
        w = np.diag(w)
    if w.shape != (n, n):
        raise ProblemError(f"{name} must have shape ({n},) or ({n}, {n}), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ProblemError(f"{name} must be finite, got {w.tolist()}")
    if not np.allclose(w, w.T):
        raise ProblemError(f"{name} must be symmetric, got {w.tolist()}")
    smallest = np.linalg.eigvalsh(w).min()
    if (definite and smallest <= 0) or smallest < -1e-12 * max(1.0, np.abs(w).max()):
        kind = "positive definite" if definite else "positive semidefinite"
        raise ProblemError(f"{name} must be {kind}, its smallest eigenvalue is {smallest:g}")
    return w


def _bound(name: str, value: Any, n: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(n, default)
    b = np.asarray(value, dtype=float).reshape(-1)
    if b.shape == (1,):
        b = np.full(n, b[0])
    if b.shape != (n,):
        raise ProblemError(f"{name} must have {n} entries, got {b.shape[0]}")
    if np.any(np.isnan(b)):
        raise ProblemError(f"{name} must not contain NaN")
    return b
