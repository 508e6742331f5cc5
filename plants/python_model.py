"""A plant from any Python model ``x' = F(t, x, u)``, integrated with error control."""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from plants.base import PlantBase, all_finite
from plants.errors import ModelError, SimulationError

#: Explicit Runge-Kutta codes kept alive across steps (scipy's ``ode``): ~10-20 us a step.
PERSISTENT_METHODS = ("dop853", "dopri5")
#: ``solve_ivp`` methods, one call per step: slower (~0.2-1 ms) but they include stiff solvers.
IVP_METHODS = ("RK45", "DOP853", "Radau", "BDF", "LSODA")
METHODS = PERSISTENT_METHODS + IVP_METHODS


def model_rhs(model: Any) -> Callable[[float, np.ndarray, np.ndarray], Sequence[float]]:
    """The right-hand side ``F(t, x, u)`` of a model, shapes (nx,), (nu,) -> (nx,).

    Parameters
    ----------
    model : object
        Either has ``rhs(t, x, u)``, or is control-affine with ``f(x)`` (nx,) and
        ``g(x)`` (nx, nu), so that ``F = f(x) + g(x) u``.
    """
    if callable(getattr(model, "rhs", None)):
        return model.rhs
    if _control_affine(model):
        f, g = model.f, model.g
        return lambda t, x, u: _affine(f, g, x.tolist(), u.tolist())
    raise ModelError(
        f"model {type(model).__name__} has neither rhs(t, x, u) nor both f(x) and g(x); "
        "define one of them"
    )


def held_input_rhs(model: Any, u: np.ndarray, u_floats: list[float]) -> Callable[[float, np.ndarray], Sequence[float]]:
    """``F(t, x)`` of a model (:func:`model_rhs`) under a held input, what an integrator calls.

    The caller holds the input in ``u`` (nu,) and, as Python floats, in the list ``u_floats``,
    both overwritten in place for each new input: an ``rhs(t, x, u)`` gets the array, a
    control-affine model the floats (converted once per input, not once per call).
    """
    rhs = model_rhs(model)  # or the ModelError of a model that has neither form
    if callable(getattr(model, "rhs", None)):
        return lambda t, x: rhs(t, x, u)
    f, g = model.f, model.g
    return lambda t, x: _affine(f, g, x.tolist(), u_floats)


def _control_affine(model: Any) -> bool:
    """True if ``model`` has callable ``f(x)`` and ``g(x)``."""
    return callable(getattr(model, "f", None)) and callable(getattr(model, "g", None))


def _affine(f: Callable, g: Callable, x: list[float], u: Sequence[float]) -> list[float]:
    """``f(x) + g(x) u`` on Python floats, row ``i`` as ``f_i + (0 + g_i0 u_0 + g_i1 u_1 + ...)``.

    Floats: arithmetic on numpy scalars costs ~3x more per operation, and ``f``, ``g`` are plain
    arithmetic (the controller differentiates them symbolically). Loops, not ``sum`` over a
    generator: 1.7 against 2.4 us a call at ``paper`` (timeit), and a dop853 step makes 14.
    """
    dx = []
    for fi, gi in zip(f(x), g(x)):
        acc = 0
        for gij, uj in zip(gi, u):
            acc += gij * uj
        dx.append(fi + acc)
    return dx


def model_names(model: Any) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(state_names, input_names)`` of a model, checked to be non-empty tuples of str."""
    names = []
    for attr in ("state_names", "input_names"):
        value = getattr(model, attr, None)
        if (
            value is None
            or isinstance(value, str)
            or not all(isinstance(n, str) for n in value)
            or len(value) == 0
        ):
            raise ModelError(
                f"model {type(model).__name__} needs {attr} as a non-empty tuple of str, got {value!r}"
            )
        names.append(tuple(value))
    return names[0], names[1]


class PythonModelPlant(PlantBase):
    """A plant integrating a Python model under zero-order-held inputs.

    Each step restarts the integrator at the sample instant, because the held input jumps
    there: carrying step-size history over the jump would spoil the error control.

    Parameters
    ----------
    model : object
        A model with ``state_names``, ``input_names`` and either ``rhs(t, x, u)`` or
        control-affine ``f(x)``, ``g(x)`` (see :func:`model_rhs`).
    rtol, atol : float
        Relative and absolute local error tolerances of the integrator.
    method : str
        One of :data:`METHODS`; ``"dop853"`` (default) and ``"dopri5"`` are fastest.
    max_steps : int
        Most internal steps allowed within one call to :meth:`step`.
    """

    def __init__(
        self,
        model: Any,
        rtol: float = 1e-10,
        atol: float = 1e-12,
        method: str = "dop853",
        max_steps: int = 100_000,
    ) -> None:
        if method not in METHODS:
            raise ModelError(f"unknown integration method {method!r}; use one of {', '.join(METHODS)}")
        if not (rtol > 0 and atol > 0):
            raise ModelError(f"rtol and atol must be positive, got rtol={rtol}, atol={atol}")
        self.model = model
        self.state_names, self.input_names = model_names(model)
        self.rtol, self.atol, self.method = float(rtol), float(atol), method
        self._nx, self._nu = len(self.state_names), len(self.input_names)
        self._u = np.zeros(self._nu)  # the held input, and as Python floats:
        self._u_floats = [0.0] * self._nu
        self._field = held_input_rhs(model, self._u, self._u_floats)
        self._x = np.full(self._nx, np.nan)
        self._t = 0.0
        self._solver = None
        if method in PERSISTENT_METHODS:
            from scipy.integrate import ode  # here: ~1 s of imports that only a plant needs

            self._solver = ode(self._field).set_integrator(
                method, rtol=self.rtol, atol=self.atol, nsteps=max_steps
            )
            # scipy 1.17's C Runge-Kutta runner leaks ~64 B each time it is handed new work
            # arrays, which set_initial_value allocates: 61 MiB in a 10^6-sample soak. Each
            # step restarts the integrator by restoring the arrays' initial content instead
            # (the same restart, bit for bit: tests/test_plants_accuracy.py).
            self._solver.set_initial_value(np.zeros(self._nx), 0.0)
            integrator = self._solver._integrator
            self._fresh_work = (integrator.work.copy(), integrator.iwork.copy())

    @property
    def t(self) -> float:
        """Current time [s]."""
        return self._t

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Restart at ``x0`` (nx,) and time ``t0`` [s]; return a copy of the state (nx,)."""
        x = np.array(x0, dtype=float).reshape(-1)
        if x.shape != (self._nx,):
            raise SimulationError(f"x0 has {x.size} entries, the plant has {self._nx} states {self.state_names}")
        if not np.all(np.isfinite(x)):
            raise SimulationError(f"x0 = {x.tolist()} is not finite")
        dx = np.asarray(self._field(float(t0), x), dtype=float)  # under the held input
        if dx.shape != (self._nx,):
            raise ModelError(
                f"model {type(self.model).__name__} returns a derivative of shape {dx.shape}, "
                f"expected ({self._nx},)"
            )
        self._x, self._t = x, float(t0)
        return x.copy()

    def _restart(self, t0: float) -> None:
        """``self._solver.set_initial_value(self._x, t0)`` on the integrator's own work arrays."""
        solver, (work, iwork) = self._solver, self._fresh_work
        integrator = solver._integrator
        solver._y = np.array(self._x, dtype=float)  # the runner overwrites y in place
        solver.t = t0
        integrator.work[:] = work
        integrator.iwork[:] = iwork
        integrator.success = 1

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold ``u`` (nu,) over ``dt`` [s]; return the state (nx,) at ``t + dt``."""
        self._u[:] = u
        self._u_floats[:] = self._u.tolist()
        t0, t1 = self._t, self._t + dt
        if self._solver is not None:
            solver = self._solver
            self._restart(t0)
            x = solver.integrate(t1)
            if not solver.successful():
                raise SimulationError(
                    f"{self.method} failed on [{t0:.9g}, {t1:.9g}] s (code {solver.get_return_code()}) "
                    f"from x = {self._x.tolist()}, u = {self._u.tolist()}"
                )
        else:
            from scipy.integrate import solve_ivp

            sol = solve_ivp(
                self._field, (t0, t1), self._x,
                method=self.method, rtol=self.rtol, atol=self.atol,
            )
            if not sol.success:
                raise SimulationError(f"{self.method} failed on [{t0:.9g}, {t1:.9g}] s: {sol.message}")
            x = sol.y[:, -1]
        if not all_finite(x):
            raise SimulationError(f"the state became non-finite at t = {t1:.9g} s: {x.tolist()}")
        self._x, self._t = np.array(x), t1
        return self._x.copy()
