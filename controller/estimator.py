"""State estimation from the measurements: an extended Kalman filter derived from the model.

Like the PMP equations (:mod:`controller.derivation`), nothing here is specific to a model.
The filter's discrete model is the controller's own integrator step: ``substeps`` RK4 steps
over ``Ts`` of ``x' = f(x) + g(x) u`` with ``u`` held (the grid the solver predicts on), and
its Jacobian ``A = dPhi/dx`` comes from CasADi's algorithmic differentiation of that step;
the measurement Jacobian ``H = dh/dx`` likewise from the outputs ``h(x)``. One sample is one
call of one CasADi function (predict and update together)::

    ekf = ExtendedKalmanFilter(problem, EKFSpec(Qw, Rv, x0, P0), outputs, substeps=2)
    estimate = ekf.step(y, u_previous)      # u_previous None at the first sample
    controller.step(t, estimate.x)

Notes
-----
Sample ``k`` (``u_{k-1}`` the control sent at the previous sample):

- predict (``k >= 1``): ``x- = Phi(x_{k-1}, u_{k-1})``, ``P- = A P A^T + Qw``;
  at ``k = 0``: ``x- = x0``, ``P- = P0``;
- update: ``e = y_k - h(x-)``, ``S = H P- H^T + Rv``, ``K = P- H^T S^-1``, ``x = x- + K e``,
  ``P = (I - K H) P- (I - K H)^T + K Rv K^T`` (Joseph's form: symmetric and positive
  semidefinite in floating point).

``Qw`` is the covariance of the process noise per sample (discrete time), ``Rv`` that of
the measurement noise. On a linear model this is the Kalman filter of the RK4 transition
matrices (``tests/test_estimator.py`` checks it against one written out in numpy, and its
gain against the steady state of the discrete algebraic Riccati equation).

Which evaluation: CasADi's virtual machine called from Python, or the same function
generated as C, compiled with gcc (cached by hash, as the solver) and called through ctypes
on one preallocated buffer. Measured by ``benchmarks/estimator.py``
(``benchmarks/estimator.txt``): from Python a CasADi call pays for converting its arguments,
and the compiled call was ~10x cheaper at nx = 2 and ~3x at nx = 16 on the same states, with
identical results; :data:`DEFAULT_IMPLEMENTATION` is the compiled one.
"""
from __future__ import annotations

import ctypes
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from controller.errors import BuildError, ProblemError
from controller.problem import OptimalControlProblem

KINDS = ("none", "ekf")
IMPLEMENTATIONS = ("casadi", "compiled")
#: The faster evaluation for nx <= 16 on the benchmark's machine (benchmarks/estimator.txt).
DEFAULT_IMPLEMENTATION = "compiled"


@dataclass(frozen=True, eq=False)
class EKFSpec:
    """The filter's tuning, checked: covariances symmetric positive (semi)definite.

    Parameters
    ----------
    Qw : array_like, shape (nx, nx) or (nx,)
        Process noise covariance per sample (a vector is the diagonal); positive semidefinite.
    Rv : array_like, shape (ny, ny) or (ny,)
        Measurement noise covariance; positive definite.
    x0 : array_like, shape (nx,)
        Initial estimate.
    P0 : array_like, shape (nx, nx) or (nx,)
        Its covariance; positive semidefinite.
    implementation : {"compiled", "casadi"}
        How the filter's function is evaluated (see the module).
    """

    Qw: np.ndarray
    Rv: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    implementation: str = DEFAULT_IMPLEMENTATION

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0", np.array(self.x0, dtype=float).reshape(-1))
        if not np.all(np.isfinite(self.x0)):
            raise ProblemError(f"x0 must be finite, got {self.x0.tolist()}")
        for name, definite in (("Qw", False), ("Rv", True), ("P0", False)):
            object.__setattr__(self, name, covariance(getattr(self, name), name, definite=definite))
        if self.implementation not in IMPLEMENTATIONS:
            raise ProblemError(f"implementation {self.implementation!r} is not known; use one of {IMPLEMENTATIONS}")

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.x0.size


def covariance(value: Any, name: str, *, definite: bool = False) -> np.ndarray:
    """``value`` as a covariance matrix (a vector is its diagonal), checked.

    Raises
    ------
    ProblemError
        Not square, not finite, not symmetric, or not positive semidefinite (``definite``:
        positive definite); the message names ``name`` and its smallest eigenvalue.
    """
    m = np.array(value, dtype=float)
    if m.ndim == 1:
        m = np.diag(m)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or m.size == 0:
        raise ProblemError(f"{name} must be a vector (the diagonal) or a square matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ProblemError(f"{name} must be finite")
    scale = max(1.0, float(np.max(np.abs(m))))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * scale):
        raise ProblemError(f"{name} must be symmetric (a covariance)")
    smallest = float(np.linalg.eigvalsh(m)[0])
    if smallest < -1e-12 * scale or (definite and smallest <= 0.0):
        need = "positive definite (every eigenvalue > 0)" if definite else "positive semidefinite (no negative eigenvalue)"
        raise ProblemError(f"{name} must be {need}; its smallest eigenvalue is {smallest:.6g}")
    return m


@dataclass(frozen=True, eq=False)
class Estimate:
    """The filter's result at one sample.

    Attributes
    ----------
    x : ndarray, shape (nx,)
        The estimate (what the controller solves from).
    P : ndarray, shape (nx, nx)
        Its covariance.
    innovation : ndarray, shape (ny,)
        ``y - h(x-)``.
    gain : ndarray, shape (nx, ny)
        The Kalman gain used.
    time_ns : int
        Wall time of the step [ns].
    """

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    gain: np.ndarray
    time_ns: int = 0

    @property
    def p_diag(self) -> np.ndarray:
        """The variances of the estimate, shape (nx,)."""
        return np.diag(self.P).copy()


def discrete_step(problem: OptimalControlProblem, substeps: int) -> ca.Function:
    """``(x, u) -> x+``: ``substeps`` RK4 steps over ``Ts`` of ``f(x) + g(x) u``, u held (SX)."""
    nx, nu = problem.nx, problem.nu
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    model = problem.model

    def field(z: ca.SX) -> ca.SX:
        f = ca.vertcat(*model.f(ca.vertsplit(z)))
        g = ca.vertcat(*[ca.horzcat(*row) for row in model.g(ca.vertsplit(z))])
        return f + g @ u

    h = problem.Ts / substeps
    z = x
    for _ in range(substeps):
        k1 = field(z)
        k2 = field(z + 0.5 * h * k1)
        k3 = field(z + 0.5 * h * k2)
        k4 = field(z + h * k3)
        z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("ekf_phi", [x, u], [ca.densify(z)], ["x", "u"], ["x_next"])


class ExtendedKalmanFilter:
    """The EKF of ``problem``'s model with outputs ``h`` (see the module's Notes).

    Parameters
    ----------
    problem : OptimalControlProblem
        Its model, ``Ts``.
    spec : EKFSpec
    outputs : sequence of callables
        ``h_i(x)`` per measured output, ``x`` indexable by state number and a CasADi
        column among what it takes (e.g. :class:`cosim.scenario.expressions.StateExpression`).
    substeps : int
        RK4 steps per ``Ts``: the controller's (``SolverOptions.substeps``).
    """

    def __init__(
        self,
        problem: OptimalControlProblem,
        spec: EKFSpec,
        outputs: Sequence[Callable[[Any], Any]],
        substeps: int = 2,
    ) -> None:
        nx, nu = problem.nx, problem.nu
        ny = len(outputs)
        implementation = spec.implementation
        if spec.nx != nx or spec.Qw.shape != (nx, nx) or spec.P0.shape != (nx, nx):
            raise ProblemError(f"x0 must have {nx} entries and Qw, P0 shape ({nx}, {nx}) (one per state)")
        if ny == 0 or spec.Rv.shape != (ny, ny):
            raise ProblemError(f"Rv must have shape ({ny}, {ny}), one per measured output; got {spec.Rv.shape}")
        self.spec, self.nx, self.ny = spec, nx, ny
        phi = discrete_step(problem, substeps)
        x, u, y = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("y", ny)
        P = ca.SX.sym("P", nx, nx)
        try:
            h = ca.vertcat(*[hi(x) for hi in outputs])
        except Exception as exc:  # the user's expression failed on symbols
            raise ProblemError(f"a measured output cannot be evaluated on symbols: {exc}") from exc
        h_of = ca.Function("ekf_h", [x], [h])
        x_next = phi(x, u)
        A = ca.jacobian(x_next, x)
        H = ca.jacobian(h, x)
        Qw, Rv = ca.DM(spec.Qw), ca.DM(spec.Rv)

        def update(x_prior: ca.SX, P_prior: ca.SX) -> list[ca.SX]:
            Hp = ca.substitute(H, x, x_prior)
            e = y - h_of(x_prior)
            S = Hp @ P_prior @ Hp.T + Rv
            K = ca.solve(S, Hp @ P_prior).T  # P- H^T S^-1, S symmetric
            IKH = ca.DM.eye(nx) - K @ Hp
            return [x_prior + K @ e, IKH @ P_prior @ IKH.T + K @ Rv @ K.T, e, K]

        self._jacobians = ca.Function("ekf_jacobians", [x, u], [x_next, A, h, H], ["x", "u"], ["x_next", "A", "h", "H"])
        P_prior = A @ P @ A.T + Qw
        names_out = ["x_post", "P_post", "e", "K"]
        step = ca.Function("ekf_step", [x, P, u, y], [ca.densify(o) for o in update(x_next, P_prior)],
                           ["x", "P", "u", "y"], names_out)
        # Sample 0 has no prediction: the same function with u unused would still predict, so its own.
        first = ca.Function("ekf_first", [x, P, u, y], [ca.densify(o) for o in update(x, P)],
                            ["x", "P", "u", "y"], names_out)
        self.implementation = implementation
        self._call = (_Compiled if implementation == "compiled" else _Virtual)(step, first, nx, nu, ny)
        self.reset()

    def linearization(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(Phi(x, u), A, h(x), H)`` at ``x`` (nx,), ``u`` (nu,): shapes (nx,), (nx, nx), (ny,), (ny, nx)."""
        x_next, A, h, H = self._jacobians(np.asarray(x, dtype=float), np.asarray(u, dtype=float))
        return (np.array(x_next, dtype=float).ravel(), np.array(A, dtype=float), np.array(h, dtype=float).ravel(),
                np.array(H, dtype=float).reshape(self.ny, self.nx))

    def check_jacobians(self, x: np.ndarray, u: np.ndarray, step: float = 1e-6) -> float:
        """Relative error of the derived ``A = dPhi/dx`` and ``H = dh/dx`` at ``x`` (nx,), ``u`` (nu,)
        against central differences of ``Phi`` and ``h`` (``step`` relative to ``max(1, |x_i|)``)."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        _, A, _, H = self.linearization(x, u)
        A_fd, H_fd = np.empty_like(A), np.empty_like(H)
        for i in range(self.nx):
            dx = np.zeros(self.nx)
            dx[i] = step * max(1.0, abs(x[i]))
            plus, minus = self.linearization(x + dx, u), self.linearization(x - dx, u)
            A_fd[:, i] = (plus[0] - minus[0]) / (2 * dx[i])
            H_fd[:, i] = (plus[2] - minus[2]) / (2 * dx[i])
        derived, differences = np.concatenate([A.ravel(), H.ravel()]), np.concatenate([A_fd.ravel(), H_fd.ravel()])
        return float(np.max(np.abs(derived - differences)) / max(1.0, float(np.max(np.abs(derived)))))

    def reset(self) -> None:
        """Back to ``x0``, ``P0``: the next :meth:`step` is sample 0."""
        self._call.load(self.spec.x0, self.spec.P0)
        self._started = False

    def step(self, y: np.ndarray, u_previous: np.ndarray | None) -> Estimate:
        """Take the measurement ``y`` (ny,) of this sample; ``u_previous`` (nu,) held since the last.

        The first call after :meth:`reset` only updates ``x0``, ``P0`` with ``y``
        (``u_previous`` is ignored); later ones predict over ``Ts`` first.
        """
        start = time.perf_counter_ns()
        x, P, e, K = self._call(np.asarray(y, dtype=float), None if not self._started else np.asarray(u_previous, dtype=float))
        self._started = True
        return Estimate(x, P, e, K, time.perf_counter_ns() - start)


class _Virtual:
    """The filter's functions called through CasADi (its virtual machine)."""

    def __init__(self, step: ca.Function, first: ca.Function, nx: int, nu: int, ny: int) -> None:
        self._step, self._first, self.nx, self.ny = step, first, nx, ny
        self._u0 = np.zeros(nu)

    def load(self, x: np.ndarray, P: np.ndarray) -> None:
        self._x, self._P = x.copy(), P.copy()

    def __call__(self, y: np.ndarray, u: np.ndarray | None) -> tuple[np.ndarray, ...]:
        x, P, e, K = (self._first if u is None else self._step)(self._x, self._P, self._u0 if u is None else u, y)
        self._x = np.array(x, dtype=float).reshape(self.nx)
        self._P = np.array(P, dtype=float)
        return self._x.copy(), self._P.copy(), np.array(e, dtype=float).reshape(self.ny), np.array(K, dtype=float)


CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")  # never -ffast-math (see controller.compiled)


def _build(functions: Sequence[ca.Function]) -> Path:
    """Generate the functions as C, compile and cache the library (by a hash of its source); its path."""
    import hashlib
    import shutil
    import subprocess
    import tempfile

    from controller.compiled import cache_root, install  # here: every node validates scenarios, one builds

    compiler = os.environ.get("CC", "gcc")
    if shutil.which(compiler) is None:
        raise BuildError(f"C compiler {compiler!r} not found; install gcc or set CC, or use implementation='casadi'")
    with tempfile.TemporaryDirectory(prefix="cosim-ekf-") as tmp:
        generator = ca.CodeGenerator("ekf.c", {"with_header": False, "casadi_int": "long long int"})
        for function in functions:
            generator.add(function)
        generator.generate(tmp + os.sep)
        source = Path(tmp) / "ekf.c"
        digest = hashlib.sha256("\0".join([source.read_text(), compiler, *CFLAGS]).encode()).hexdigest()[:20]
        target = cache_root() / "estimators" / digest / "libekf.so"
        if target.exists():
            return target
        out = Path(tmp) / "libekf.so"
        done = subprocess.run([compiler, *CFLAGS, "-o", str(out), str(source), "-lm"], capture_output=True, text=True)
        if done.returncode != 0:
            raise BuildError(f"compiling the EKF failed:\n{done.stderr.strip()}")
        install(out, target)
    return target


class _Compiled:
    """The filter's functions generated as C, compiled, and called with ctypes on fixed buffers.

    Inputs and outputs live in one float64 buffer (dense, column-major as CasADi lays them
    out); a call passes the same pointer arrays every time, then copies the posterior onto
    the prior's slots.
    """

    def __init__(self, step: ca.Function, first: ca.Function, nx: int, nu: int, ny: int) -> None:
        self.nx, self.ny = nx, ny
        lib = ctypes.CDLL(str(_build([step, first])))
        sizes = [("x", nx), ("P", nx * nx), ("u", nu), ("y", ny), ("x_post", nx), ("P_post", nx * nx), ("e", ny), ("K", nx * ny)]
        work = max(step.sz_w(), first.sz_w())
        self._buffer = np.zeros(sum(n for _, n in sizes) + work)
        self._iw = np.zeros(max(step.sz_iw(), first.sz_iw(), 1), dtype=np.int64)
        views, position = {}, 0
        for name, n in sizes:
            views[name] = self._buffer[position:position + n]
            position += n
        self._v = views
        double_p = ctypes.POINTER(ctypes.c_double)
        address = self._buffer.ctypes.data

        def pointers(names: tuple[str, ...], size: int):
            return (double_p * max(size, len(names)))(*[ctypes.cast(views[n].ctypes.data, double_p) for n in names])

        # (function, arg, res, iw, w, and the pointer arrays kept alive) for sample 0, then the rest
        self._calls = []
        for function in (first, step):
            arg = pointers(("x", "P", "u", "y"), function.sz_arg())
            res = pointers(("x_post", "P_post", "e", "K"), function.sz_res())
            c_function = getattr(lib, function.name())
            c_function.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
            c_function.restype = ctypes.c_int
            w = ctypes.c_void_p(address + 8 * position)
            self._calls.append((c_function, ctypes.cast(arg, ctypes.c_void_p), ctypes.cast(res, ctypes.c_void_p),
                                ctypes.c_void_p(self._iw.ctypes.data), w, arg, res))

    def load(self, x: np.ndarray, P: np.ndarray) -> None:
        self._v["x"][:] = x
        self._v["P"][:] = P.ravel(order="F")

    def __call__(self, y: np.ndarray, u: np.ndarray | None) -> tuple[np.ndarray, ...]:
        v = self._v
        v["y"][:] = y
        if u is not None:
            v["u"][:] = u
        c_function, arg, res, iw, w, _, _ = self._calls[u is not None]
        if c_function(arg, res, iw, w, 0) != 0:
            raise BuildError("the compiled EKF step returned an error")
        v["x"][:] = v["x_post"]
        v["P"][:] = v["P_post"]
        nx = self.nx
        return (v["x_post"].copy(), v["P_post"].reshape(nx, nx, order="F").copy(), v["e"].copy(),
                v["K"].reshape(nx, self.ny, order="F").copy())


@dataclass(frozen=True)
class EstimationErrors:
    """How far the estimates were from the true state, per state, over the estimated samples.

    Attributes
    ----------
    state_names : tuple of str
    samples : int
        Samples with an estimate.
    rms, bias, max_abs : tuple of float
        Of ``x_est - x`` per state: root mean square, mean, largest magnitude.
    within_2_sigma : tuple of float
        Fraction of samples with ``|x_est - x| <= 2 sqrt(P_ii)``: about 0.95 for a
        consistent filter with Gaussian errors; much less means it is overconfident.
    """

    state_names: tuple[str, ...]
    samples: int
    rms: tuple[float, ...]
    bias: tuple[float, ...]
    max_abs: tuple[float, ...]
    within_2_sigma: tuple[float, ...]

    @classmethod
    def of(cls, x: np.ndarray, x_est: np.ndarray, p_diag: np.ndarray, state_names: Sequence[str]) -> EstimationErrors:
        """From the true states ``x``, estimates ``x_est`` and variances ``p_diag``, each (K, nx); rows with NaN are skipped."""
        rows = np.all(np.isfinite(x_est), axis=1) & np.all(np.isfinite(x), axis=1)
        e, var = x_est[rows] - x[rows], p_diag[rows]
        if not e.size:
            nan = tuple(float("nan") for _ in state_names)
            return cls(tuple(state_names), 0, nan, nan, nan, nan)

        def per_state(values: np.ndarray) -> tuple[float, ...]:
            return tuple(float(v) for v in values)

        return cls(
            tuple(state_names), int(rows.sum()), per_state(np.sqrt(np.mean(e**2, axis=0))), per_state(e.mean(axis=0)),
            per_state(np.abs(e).max(axis=0)), per_state(np.mean(np.abs(e) <= 2.0 * np.sqrt(np.maximum(var, 0.0)), axis=0)),
        )
