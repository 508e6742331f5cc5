"""Keep-out constraints: a penalty chosen from the problem's own scale, with the reasons.

A constraint declared ``hold = "hard"`` is not tuned by hand: :func:`choose` picks a monotone
penalty that starts *before* the boundary (quadratic or relaxed log barrier) and its
parameters from the problem's scale, and says why in words. The rule and its justification
are in docs/derivation.md, section "Keep-out rule"; in short, for each constraint ``C``:

1. **Where the loop meets the constraint.** Boundary points ``b`` (``C(b) = 0``): the
   reference samples and the start projected onto the boundary by Newton steps along
   ``grad C``, and the far side of the forbidden set along the same rays where it has one.
2. **The push to resist.** Near the boundary the terminal co-state ``lam(T) = 2 P (x - x_ref)``
   drives the state toward the reference; a penalty of slope ``kappa'`` adds
   ``int_0^Tp Phi(s)^T ds grad C kappa'`` to ``lam(0)`` (``Phi``: the transition of the model
   linearised at the boundary point). Both reach the input through ``R^-1 g^T``; the slope
   that balances them is the push ``S`` (for a first-order model over a short horizon,
   ``2 lmax(P) e / (Tp |grad C|)``, ``e`` the largest distance from a boundary point to a
   reference sample; twice that for relative degree two). The slope is set to ``SLOPE_FACTOR S``.
3. **How early it starts (the reach).** At a boundary point the state moves at
   ``v = |f(b) + g(b) u|`` with the unconstrained control law at ``lam = Phi(Tp)^T 2 P (b - x_ref)``;
   the zone ``-reach <= C <= 0`` must be several samples deep (``SAMPLES_DEEP v Ts |grad C|``)
   so that the penalty is seen before the boundary is crossed, and must leave the
   reference outside (``<= REACH_CAP`` of the reference's clearance ``min -C(x_ref)``), else
   it biases tracking; it is at least ``REACH_FLOOR`` of the clearance, but that floor is at
   most ``REACH_DEPTH`` of the forbidden set's depth (the largest ``C`` on the chords between
   boundary points and their far sides), so that a slow model's zone stays small beside the
   obstacle it must pass (a driftless unicycle heading at a disk parked in front of a zone as
   deep as the disk's radius).
4. **Selection.** Roots are selected feasible-first (solver mode ``"feasible"``) once the warm
   path comes within two reaches of a constraint.

Quadratic ``w max(0, C + m)^2``: ``m = reach``, ``w = slope / (2 m)``. Barrier: cutoff
``c = reach``, ``delta = c / 2``, ``mu = slope c / 3`` (its slope at the boundary is ``3 mu / c``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controller.errors import ProblemError
from controller.problem import BarrierPenalty, OptimalControlProblem, QuadraticPenalty, StateFunction

#: How a constraint may be held: ``"hard"``, kept out from every start (the rule below).
HOLDS = ("hard",)
#: Formulations a keep-out constraint can take; ``"auto"`` lets the rule pick.
FORMULATIONS = ("auto", "quadratic", "barrier")
#: What ``"auto"`` picks: the barrier (measured: the quadratic let 1 of 20 random starts into the
#: paper's disk, the barrier none of 105; docs/derivation.md, "Keep-out rule").
AUTO = "barrier"
#: Penalty slope at the boundary, in units of the push S (measured band 2-4; 3 let 1 of 40
#: random starts into the paper's disk, 3.5 none of 80: docs/derivation.md, "Keep-out rule").
SLOPE_FACTOR = 3.5
#: The zone is at least this many samples of travel deep.
SAMPLES_DEEP = 2.0
#: The reach leaves the reference out of the zone: at most this fraction of its clearance...
REACH_CAP = 0.6
#: ... and is at least this fraction of it...
REACH_FLOOR = 0.25
#: ... or, if less, this fraction of the forbidden set's depth (measured: on the unicycle passing a
#: disk of radius 1, a zone 1.0 deep parked 3 of 50 starts, 0.4 none of 200: docs/derivation.md).
REACH_DEPTH = 0.4
#: Feasible-first selection starts when the warm path is within this many reaches.
NEAR_REACHES = 2.0
#: Reference samples the rule looks at.
REFERENCE_SAMPLES = 64


@dataclass(frozen=True)
class KeepOut:
    """A state constraint ``C(x) <= 0`` that must hold (``hold = "hard"``).

    Parameters
    ----------
    constraint : callable
        ``C(x)`` on floats, arrays and CasADi symbols.
    name : str
    formulation : {"auto", "quadratic", "barrier"}
    """

    constraint: StateFunction
    name: str = "constraint"
    formulation: str = "auto"

    def __post_init__(self) -> None:
        if self.formulation not in FORMULATIONS:
            raise ProblemError(
                f"constraint {self.name!r}: formulation must be one of {FORMULATIONS}, got {self.formulation!r}"
            )


@dataclass(frozen=True)
class Scale:
    """What the rule measured of one constraint in its problem.

    Attributes
    ----------
    error : float
        ``e``: largest distance from a boundary point to a reference sample [state units].
    speed : float
        ``v``: largest ``|f + g u|`` at a boundary point [state units / s].
    clearance : float
        ``min_j -C(x_ref(t_j))`` [C-units]; <= 0 if the reference enters.
    gradient : float
        Smallest ``|grad C|`` at the boundary points [C-units / state unit].
    depth : float
        Largest ``C`` on the chords from boundary points to their far sides [C-units] (a disk's
        radius for ``C = r - |x - c|``); ``inf`` where the forbidden set has no far side.
    push : float
        ``S``, the penalty slope whose input balances the terminal co-state's at the boundary
        (module docstring, step 2) [cost / (s C-unit)].
    """

    error: float
    speed: float
    clearance: float
    gradient: float
    depth: float
    push: float


@dataclass(frozen=True)
class Choice:
    """The penalty the rule chose for one keep-out constraint, and why.

    Attributes
    ----------
    name : str
    formulation : {"quadratic", "barrier"}
    parameters : dict
        ``{"weight", "margin"}`` or ``{"mu", "delta", "cutoff"}``: the penalty's own keys.
    reach : float
        Where the penalty starts, C-units before the boundary.
    slope : float
        Its slope at the boundary [cost / (s C-unit)].
    scale : Scale or None
        What was measured (``None`` when the parameters were given, e.g. loaded back).
    reasons : tuple of str
        The choice in words.
    """

    name: str
    formulation: str
    parameters: dict[str, float]
    reach: float
    slope: float
    scale: Scale | None
    reasons: tuple[str, ...]

    def penalty(self, constraint: StateFunction) -> QuadraticPenalty | BarrierPenalty:
        """The penalty on ``constraint``."""
        if self.formulation == "quadratic":
            return QuadraticPenalty(constraint, self.parameters["weight"], self.parameters["margin"], self.name)
        return BarrierPenalty(constraint, self.parameters["mu"], self.parameters["delta"], self.parameters["cutoff"],
                              self.name)

    @classmethod
    def given(cls, name: str, formulation: str, parameters: dict[str, float]) -> Choice:
        """A choice made before (a ``chosen`` table loaded back): the same penalty, no measurement."""
        if formulation == "quadratic":
            reach, slope = parameters["margin"], 2 * parameters["weight"] * parameters["margin"]
        else:
            reach, slope = parameters["cutoff"], parameters["mu"] * (2 / parameters["delta"] - 1 / parameters["cutoff"])
        return cls(name, formulation, dict(parameters), float(reach), float(slope), None,
                   ("parameters as chosen before (the scenario's chosen table)",))


def parameters_of(formulation: str, reach: float, slope: float) -> dict[str, float]:
    """The penalty parameters with boundary slope ``slope`` starting ``reach`` C-units before the boundary."""
    if formulation == "quadratic":
        return {"weight": slope / (2 * reach), "margin": reach}
    return {"mu": slope * reach / 3, "delta": reach / 2, "cutoff": reach}


def choose(problem: OptimalControlProblem, keepouts: tuple[KeepOut, ...], x0: np.ndarray,
           span: float) -> tuple[Choice, ...]:
    """Penalties for ``keepouts`` from the scale of ``problem`` (see the module docstring).

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem without the keep-out penalties (its other penalties are ignored here).
    keepouts : tuple of KeepOut
    x0 : ndarray, shape (nx,)
        The start, whose projection onto each boundary is a place the loop may meet it.
    span : float
        The reference is sampled over ``[0, span]`` [s] (the run's duration).

    Returns
    -------
    tuple of Choice
        One per keep-out, in order.
    """
    from controller.derivation import derive

    base = replace(problem, penalties=())
    equations = derive(base)
    times = np.linspace(0.0, max(span, problem.Tp), REFERENCE_SAMPLES)
    refs = [equations.reference(t) for t in times]
    x_ref = np.array([np.asarray(r[0], dtype=float).ravel() for r in refs])
    u_ref = np.array([np.asarray(r[1], dtype=float).ravel() for r in refs])
    x0 = np.asarray(x0, dtype=float)
    path = _rollout(problem, equations, x0, float(times[-1]), [k.constraint for k in keepouts])
    return tuple(_choose_one(problem, k, x_ref, u_ref, x0, path) for k in keepouts)


def _choose_one(problem: OptimalControlProblem, keepout: KeepOut, x_ref: np.ndarray, u_ref: np.ndarray,
                x0: np.ndarray, path: np.ndarray) -> Choice:
    C = keepout.constraint
    clearance = float(min(-float(C(r)) for r in x_ref))
    points = [(_project(C, r), j) for j, r in enumerate(x_ref)] + [(_project(C, x0), None)]
    chords = [(b, _far_side(C, b, x_ref[j]), j) for b, j in points[:-1] if b is not None]
    points += [(far, j) for _, far, j in chords]
    depth = max((_depth(C, b, far) for b, far, _ in chords if far is not None), default=float("inf"))
    boundary, seen = [], set()
    for b, j in points:  # each boundary point once (a box's projections coincide)
        key = None if b is None else tuple(np.round(b, 9))
        if key is not None and key not in seen:
            seen.add(key)
            boundary.append((b, j))
    if not boundary:
        raise ProblemError(f"constraint {keepout.name!r}: no boundary point C(x) = 0 found from the reference or x0; "
                           "is C(x) <= 0 everywhere near them?")
    gradient = min(float(np.linalg.norm(_gradient(C, b))) for b, _ in boundary)
    error, speed, push = 0.0, 0.0, 0.0
    for b, _ in boundary:
        distances = np.linalg.norm(x_ref - b, axis=1)
        j = int(np.argmax(distances))
        error = max(error, float(distances[j]))
        transition, integral, g = _linearised(problem, b, u_ref[j])
        speed = max(speed, _speed(problem, b, x_ref[j], u_ref[j], transition, g))
        # The input the terminal co-state asks for, against what a unit penalty slope over the
        # horizon gives (both through g^T, R^-1): their ratio is the slope that balances them.
        terminal = np.linalg.solve(problem.R, g.T @ transition.T @ (2 * problem.P @ (b - x_ref[j])))
        penalty = np.linalg.solve(problem.R, g.T @ integral.T @ _gradient(C, b))
        push = max(push, float(np.linalg.norm(terminal) / max(np.linalg.norm(penalty), 1e-300)))
    lmax_P = float(np.linalg.eigvalsh(problem.P).max())
    slope = SLOPE_FACTOR * push
    travel = SAMPLES_DEEP * speed * problem.Ts * gradient
    rate, deceleration = _approach(problem, C, path)
    braking = rate**2 / (2 * deceleration) if rate > 0 and np.isfinite(deceleration) and deceleration > 0 else 0.0
    deep = max(travel, braking)
    reasons = [
        f"boundary met up to e = {error:.3g} from the reference; the input the terminal co-state 2 P e asks "
        f"for there, over the input a unit penalty slope gives over Tp = {problem.Tp:.3g} s (linearised): "
        f"push S = {push:.3g} (2 lmax(P) e / (Tp |grad C|) = {2 * lmax_P * error / (problem.Tp * gradient):.3g} "
        f"for a first-order model); slope at the boundary {SLOPE_FACTOR:g} S = {slope:.3g}",
    ]
    if clearance > 0:
        low, high = min(REACH_FLOOR * clearance, REACH_DEPTH * depth), REACH_CAP * clearance
        reach = min(max(deep, low), high)
        what = "the travel" if travel >= braking else "the braking distance"
        floor = (f"{REACH_FLOOR:g} of the clearance" if REACH_FLOOR * clearance <= REACH_DEPTH * depth else
                 f"{REACH_DEPTH:g} of the obstacle's depth {depth:.3g} (less than {REACH_FLOOR:g} of the clearance, "
                 f"{REACH_FLOOR * clearance:.3g}: a deeper zone can hold a slow model in front of the obstacle)")
        why = (what if low <= deep <= high else
               f"{floor} (travel and braking need less)" if deep < low else
               f"capped at {REACH_CAP:g} of the clearance ({what} {deep:.3g} is more: the zone may be crossed "
               "within fewer samples than wanted; feasible-first selection covers the rest)")
        reasons.append(
            f"reach {reach:.3g} C-units = {why}; travel = {SAMPLES_DEEP:g} samples at speed {speed:.3g} "
            f"(|f + g u| at the boundary) = {travel:.3g}; braking = {braking:.3g} (the unconstrained law from x0 "
            f"meets the boundary at dC/dt = {rate:.3g}, the input box changes d2C/dt2 by at most "
            f"{deceleration:.3g}: rate^2 / 2 deceleration; 0 where the input acts on dC/dt itself); "
            f"the reference keeps {clearance:.3g} C-units of clearance"
        )
    else:
        reach = max(deep, 1e-3)
        reasons.append(
            f"reach {reach:.3g} C-units = {SAMPLES_DEEP:g} samples of travel at speed {speed:.3g}; WARNING: the "
            f"reference itself enters the forbidden set (clearance {clearance:.3g}): tracking and keep-out conflict"
        )
    formulation = AUTO if keepout.formulation == "auto" else keepout.formulation
    parameters = parameters_of(formulation, reach, slope)
    reasons.append(
        f"{formulation} ({'the rule picks it: it kept out where the quadratic did not' if keepout.formulation == 'auto' else 'as asked'}): "
        + ", ".join(f"{k} = {v:.4g}" for k, v in parameters.items())
    )
    scale = Scale(error=error, speed=speed, clearance=clearance, gradient=gradient, depth=depth, push=push)
    return Choice(keepout.name, formulation, parameters, reach, slope, scale, tuple(reasons))


def solver_settings(choices: tuple[Choice, ...]) -> dict[str, Any]:
    """The solver options keep-out constraints ask for: feasible-first selection near them."""
    if not choices:
        return {}
    return {"mode": "feasible", "candidate_margin": NEAR_REACHES * max(c.reach for c in choices)}


# --- geometry on floats ----------------------------------------------------------------------


def _gradient(C: StateFunction, x: np.ndarray) -> np.ndarray:
    """``grad C`` (nx,) by central differences."""
    g = np.empty(x.size)
    for i in range(x.size):
        h = 1e-6 * (1.0 + abs(x[i]))
        e = np.zeros(x.size)
        e[i] = h
        g[i] = (float(C(x + e)) - float(C(x - e))) / (2 * h)
    return g


def _project(C: StateFunction, x: np.ndarray, iterations: int = 30) -> np.ndarray | None:
    """A point on ``C = 0`` near ``x`` by Newton steps along ``grad C``; None if none is found."""
    y = np.array(x, dtype=float)
    scale = 1.0 + float(np.abs(y).max())
    for _ in range(iterations):
        c = float(C(y))
        if abs(c) <= 1e-10 * scale:
            return y
        g = _gradient(C, y)
        gg = float(g @ g)
        if not np.isfinite(c) or gg == 0.0:
            return None
        y = y - c * g / gg
    return y if abs(float(C(y))) <= 1e-6 * scale else None


def _far_side(C: StateFunction, b: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """Where the ray from ``r`` through the boundary point ``b`` leaves the forbidden set, if it does."""
    d = b - r
    length = float(np.linalg.norm(d))
    if length == 0.0:
        return None
    inside = b + 1e-6 * d
    if float(C(inside)) <= 0:
        return None
    lo = 1e-6
    for hi in np.geomspace(1e-3, 1e3, 31):
        if float(C(b + hi * d)) <= 0:
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if float(C(b + mid * d)) > 0:
                    lo = mid
                else:
                    hi = mid
            return b + hi * d
        lo = hi
    return None


def _depth(C: StateFunction, b: np.ndarray, far: np.ndarray, samples: int = 65) -> float:
    """The largest ``C`` on the chord from ``b`` to ``far`` (``samples`` points) [C-units]."""
    return max(float(C(b + s * (far - b))) for s in np.linspace(0.0, 1.0, samples))


def _linearised(problem: OptimalControlProblem, b: np.ndarray, u: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At ``b`` with input ``u``: the transition ``Phi(Tp)`` and ``int_0^Tp Phi(s) ds`` of the
    linearised model (nx, nx) each, and ``g(b)`` (nx, nu)."""
    def velocity(x: np.ndarray) -> np.ndarray:
        return np.asarray(problem.model.f(x), dtype=float) + np.asarray(problem.model.g(x), dtype=float) @ u

    nx = b.size
    A = np.empty((nx, nx))
    for i in range(nx):
        h = 1e-6 * (1.0 + abs(b[i]))
        e = np.zeros(nx)
        e[i] = h
        A[:, i] = (velocity(b + e) - velocity(b - e)) / (2 * h)
    block = np.zeros((2 * nx, 2 * nx))
    block[:nx, :nx], block[:nx, nx:] = A, np.eye(nx)
    both = _expm(block * problem.Tp)
    return both[:nx, :nx], both[:nx, nx:], np.asarray(problem.model.g(b), dtype=float)


def _rollout(problem: OptimalControlProblem, equations: Any, x0: np.ndarray, span: float,
             constraints: list[StateFunction]) -> np.ndarray:
    """States (K+1, nx), every Ts over ``span``, of a stand-in for the unconstrained loop from ``x0``,
    until every one of ``constraints`` has been reached (``C >= 0``).

    RK4 steps of ``x' = f + g u`` with ``u`` held over each step at the control law of the
    co-state ``Phi(Tp)^T 2 P (x - x_ref)`` (``Phi`` linearised once, at ``x0``), clipped to the box.
    It stops early where the state stops being finite (a stand-in, not the loop).
    """
    steps = min(int(np.ceil(span / problem.Ts)), 20000)
    u_ref0 = np.asarray(equations.reference(0.0)[1], dtype=float).ravel()
    transition, _, _ = _linearised(problem, x0, u_ref0)
    weight = transition.T @ (2 * problem.P)

    def velocity(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(problem.model.f(x), dtype=float) + np.asarray(problem.model.g(x), dtype=float) @ u

    x, out = x0.copy(), [x0.copy()]
    reached = [float(C(x0)) >= 0 for C in constraints]
    with np.errstate(all="ignore"):
        for k in range(steps):
            r, ur = (np.asarray(v, dtype=float).ravel() for v in equations.reference(k * problem.Ts))
            g = np.asarray(problem.model.g(x), dtype=float)
            u = np.clip(ur - 0.5 * np.linalg.solve(problem.R, g.T @ weight @ (x - r)), problem.u_min, problem.u_max)
            h = problem.Ts
            k1 = velocity(x, u)
            k2 = velocity(x + h / 2 * k1, u)
            k3 = velocity(x + h / 2 * k2, u)
            k4 = velocity(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            if not np.all(np.isfinite(x)):
                break
            out.append(x.copy())
            reached = [done or float(C(x)) >= 0 for done, C in zip(reached, constraints)]
            if all(reached):
                break
    return np.array(out)


def _approach(problem: OptimalControlProblem, C: StateFunction, path: np.ndarray) -> tuple[float, float]:
    """Where ``path`` first reaches ``C = 0``: the rate ``dC/dt`` there and the largest change of
    ``d2C/dt2`` the input box allows when the input does not act on ``dC/dt`` (relative degree
    two); ``(0, inf)`` if the path never reaches the boundary or the input acts on ``dC/dt``."""
    values = np.array([float(C(x)) for x in path])
    crossing = np.flatnonzero(values >= 0)
    if crossing.size == 0 or crossing[0] == 0:
        return 0.0, float("inf")
    b = path[crossing[0] - 1]
    g = np.asarray(problem.model.g(b), dtype=float)
    grad = _gradient(C, b)
    rate = float((path[crossing[0]] - path[crossing[0] - 1]) @ grad / problem.Ts)
    if np.linalg.norm(grad @ g) > 1e-9 * (1.0 + np.linalg.norm(grad) * np.linalg.norm(g)):
        return max(rate, 0.0), float("inf")  # relative degree one: the input stops the approach at once

    def drift_rate(x: np.ndarray) -> float:  # dC/dt along the drift, by a difference along f
        fx = np.asarray(problem.model.f(x), dtype=float)
        eps = 1e-6 / (1.0 + float(np.linalg.norm(fx)))
        return (float(C(x + eps * fx)) - float(C(x - eps * fx))) / (2 * eps)

    w = np.empty(b.size)
    for i in range(b.size):
        h = 1e-4 * (1.0 + abs(b[i]))
        e = np.zeros(b.size)
        e[i] = h
        w[i] = (drift_rate(b + e) - drift_rate(b - e)) / (2 * h)
    effect = w @ g  # (nu,): d2C/dt2 per unit input
    half_range = 0.5 * (problem.u_max - problem.u_min)
    used = np.abs(effect) > 1e-12
    if np.any(~np.isfinite(half_range[used])):
        return max(rate, 0.0), float("inf")
    return max(rate, 0.0), float(np.sum(np.abs(effect[used]) * half_range[used]))


def _expm(M: np.ndarray) -> np.ndarray:
    """``exp(M)`` by scaling and squaring of a Taylor series (small matrices; no BLAS threads)."""
    norm = float(np.abs(M).sum(axis=0).max())
    squarings = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = M / 2.0**squarings
    result, term = np.eye(M.shape[0]), np.eye(M.shape[0])
    for k in range(1, 18):
        term = term @ X / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _speed(problem: OptimalControlProblem, b: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray,
           transition: np.ndarray, g: np.ndarray) -> float:
    """``|f(b) + g(b) u|`` with the control law at the co-state ``Phi(Tp)^T 2 P (b - x_ref)``."""
    f = np.asarray(problem.model.f(b), dtype=float)
    lam = transition.T @ (2 * problem.P @ (b - x_ref))
    u = u_ref - 0.5 * np.linalg.solve(problem.R, g.T @ lam)
    u = np.clip(u, problem.u_min, problem.u_max)
    return float(np.linalg.norm(f + g @ u))
