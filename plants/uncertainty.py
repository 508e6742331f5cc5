"""The plant as the controller sees it: measurement noise, disturbances, partial and delayed measurements.

:class:`Uncertainty` is plain data (what is measured, how noisy, what disturbs the plant,
how late the measurement arrives); :class:`UncertainPlant` wraps any :class:`~plants.base.Plant`
and applies it, sample by sample::

    u = Uncertainty(std=(0.5,), seed=3, measurement=Measurement(outputs=("predator",), delay=2),
                    disturbances=(Disturbance("u_prey", "step", 2.0, at=1.0),))
    with open_uncertain_plant(spec, u, Ts=0.001) as plant:
        x = plant.reset(x0)          # the true state (nx,)
        y = plant.measurement        # what the controller receives at this sample (ny,)
        x = plant.step(control, 0.001)

Every random number is drawn here, in the order of the calls, from seeded generators:
one stream for the measurement noise and one per disturbance (``numpy.random.SeedSequence``
with a fixed ``spawn_key`` each), so adding a disturbance leaves the noise draws as they
were, and the plant node and the in-process loop, calling ``reset``/``step`` in the same
order, draw the same numbers: a lockstep run over zenoh stays bit for bit the in-process one.

Conventions (``t_k = t0 + k Ts``, every disturbance held over ``[t_k, t_k + Ts)``):

- measurement ``y_k = h(x_k) + v_k``, ``v_k ~ N(0, diag(std^2))``; the controller receives
  ``y_{k-d}`` (``y_0`` while ``k < d``), ``d = delay`` samples;
- a disturbance on an input adds ``w_k`` to that input as applied (the commanded input is
  what the controller sent); on ``"dx:<state>"`` it adds ``w_k`` to that state's derivative,
  which a Python model takes as an extra held input (an FMU cannot: refused);
- ``w_k`` is ``value`` (``"constant"``), ``value`` from the first sample with ``t_k >= at``
  on (``"step"``), ``value sin(2 pi frequency t_k + phase)`` (``"sine"``), or a fresh
  ``N(0, value^2)`` draw each sample (``"white"``).
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plants.base import Plant, PlantBase
from plants.errors import PlantConfigError
from plants.python_model import model_names, model_rhs

SHAPES = ("constant", "step", "sine", "white")
#: Prefix of a disturbance target that is a state's derivative, e.g. ``"dx:prey"``.
STATE_TARGET = "dx:"
#: ``spawn_key`` roots of the random streams (noise; disturbance i is ``(DISTURBANCE_STREAM, i)``).
NOISE_STREAM, DISTURBANCE_STREAM = 0, 1


@dataclass(frozen=True)
class Disturbance:
    """One disturbance, added to an input or to a state's derivative.

    Attributes
    ----------
    target : str
        An input name, or ``"dx:<state>"``.
    shape : {"constant", "step", "sine", "white"}
    value : float
        Size (constant, step), amplitude (sine) or standard deviation (white), in the
        target's units (per second for a derivative).
    at : float
        Time the step starts [s].
    frequency : float
        Of the sine [Hz].
    phase : float
        Of the sine [rad].
    seed : int or None
        Seed of a white disturbance's stream; None takes the :class:`Uncertainty`'s.
    """

    target: str
    shape: str
    value: float
    at: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise PlantConfigError(f"disturbance shape {self.shape!r} is not known; use one of {', '.join(map(repr, SHAPES))}")
        for name in ("value", "at", "frequency", "phase"):
            if not math.isfinite(getattr(self, name)):
                raise PlantConfigError(f"disturbance {name} must be finite, got {getattr(self, name)!r}")
        if self.shape == "white" and self.value < 0:
            raise PlantConfigError(f"a white disturbance's value is its standard deviation, >= 0; got {self.value!r}")

    @property
    def state(self) -> str | None:
        """The state whose derivative is disturbed, or None for an input."""
        return self.target[len(STATE_TARGET):] if self.target.startswith(STATE_TARGET) else None


@dataclass(frozen=True)
class Measurement:
    """What the controller receives of the plant.

    Attributes
    ----------
    outputs : tuple of str
        State names or expressions of the state, as written; empty: every state, in order.
    functions : tuple of callables
        ``h_i(x) -> float`` per output, ``x`` indexable by state number; empty: each output
        is a state name, taken as it is.
    delay : int
        Samples between a measurement and its arrival at the controller, >= 0.
    """

    outputs: tuple[str, ...] = ()
    functions: tuple[Callable[[Any], Any], ...] = ()
    delay: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise PlantConfigError(f"delay must be an integer number of samples >= 0, got {self.delay!r}")
        if self.functions and len(self.functions) != len(self.outputs):
            raise PlantConfigError(f"{len(self.functions)} measurement functions for {len(self.outputs)} outputs")

    def names(self, state_names: Sequence[str]) -> tuple[str, ...]:
        """The outputs' names: ``outputs``, or the states' when none are given."""
        return tuple(self.outputs) or tuple(state_names)

    def output_functions(self, state_names: Sequence[str]) -> tuple[Callable[[Any], Any], ...]:
        """``h_i(x)`` per output, ``x`` indexable by state number (floats or symbols alike).

        Raises
        ------
        PlantConfigError
            An output without a function is not a state name.
        """
        if self.functions:
            return tuple(self.functions)
        index = {name: i for i, name in enumerate(state_names)}
        unknown = [n for n in self.outputs if n not in index]
        if unknown:
            raise PlantConfigError(f"output {unknown[0]!r} is not a state; the states are {tuple(state_names)}")
        rows = [index[n] for n in self.outputs] if self.outputs else list(range(len(state_names)))
        return tuple((lambda x, i=i: x[i]) for i in rows)

    def function(self, state_names: Sequence[str]) -> Callable[[np.ndarray], np.ndarray]:
        """``h(x)`` (nx,) -> (ny,) on floats (see :meth:`output_functions`)."""
        functions = self.output_functions(state_names)
        return lambda x: np.array([h(x) for h in functions], dtype=float)

    def is_state(self, state_names: Sequence[str]) -> bool:
        """The outputs are the state itself, in order (what a controller without an estimator needs)."""
        return not self.outputs or tuple(self.outputs) == tuple(state_names)


@dataclass(frozen=True)
class Uncertainty:
    """Everything that makes the plant differ from what the controller is told.

    Attributes
    ----------
    std : tuple of float
        Standard deviation of the measurement noise, one per output; empty: no noise.
    seed : int
        Seed of the noise stream, and of every white disturbance without its own.
    disturbances : tuple of Disturbance
    measurement : Measurement
    """

    std: tuple[float, ...] = ()
    seed: int = 0
    disturbances: tuple[Disturbance, ...] = ()
    measurement: Measurement = field(default_factory=Measurement)

    def __post_init__(self) -> None:
        if any(not (math.isfinite(s) and s >= 0) for s in self.std):
            raise PlantConfigError(f"noise std must be finite numbers >= 0, got {list(self.std)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise PlantConfigError(f"seed must be an integer >= 0, got {self.seed!r}")

    @property
    def active(self) -> bool:
        """Anything at all to apply (else the plant is used as it is)."""
        m = self.measurement
        return bool(self.std or self.disturbances or m.outputs or m.delay)

    def check(self, state_names: Sequence[str], input_names: Sequence[str], *, derivatives: bool = True) -> None:
        """Refuse what does not fit a plant of these states and inputs.

        Parameters
        ----------
        derivatives : bool
            Whether the plant takes disturbances on state derivatives (Python models do).

        Raises
        ------
        PlantConfigError
            The first problem: a target that is neither an input nor ``dx:<state>``, a
            derivative target on a plant that cannot take one, an output that is not a
            state (when no functions are given), a ``std`` whose length is not the outputs'.
        """
        for i, d in enumerate(self.disturbances):
            where = f"disturbance number {i + 1}: target {d.target!r}"
            if d.state is None and d.target not in input_names:
                raise PlantConfigError(
                    f"{where} is not an input; use one of {tuple(input_names)} or 'dx:<state>' with a state of {tuple(state_names)}"
                )
            if d.state is not None and d.state not in state_names:
                raise PlantConfigError(f"{where}: {d.state!r} is not a state; the states are {tuple(state_names)}")
            if d.state is not None and not derivatives:
                raise PlantConfigError(
                    f"{where}: an FMU plant takes disturbances on its inputs only {tuple(input_names)}; "
                    "a state's derivative needs a Python plant"
                )
        names = self.measurement.names(state_names)
        self.measurement.output_functions(state_names)  # every output a state, or a function of it
        if self.std and len(self.std) != len(names):
            raise PlantConfigError(
                f"noise std has {len(self.std)} entries; it needs one per measured output {names} ({len(names)})"
            )


def stream(seed: int, *key: int) -> np.random.Generator:
    """The random stream ``key`` of ``seed`` (independent of every other key)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


class _Source:
    """One disturbance's value at each sample, drawn in sample order."""

    def __init__(self, d: Disturbance, index: int, seed: int, Ts: float) -> None:
        self.d = d
        self.Ts = Ts
        self._rng = stream(seed if d.seed is None else d.seed, DISTURBANCE_STREAM, index)
        # The first sample with t_k >= at, decided on k (a rounding of at / Ts would not be).
        self._first = max(0, math.ceil(d.at / Ts - 1e-9))

    def value(self, k: int, t: float) -> float:
        d = self.d
        if d.shape == "constant":
            return d.value
        if d.shape == "step":
            return d.value if k >= self._first else 0.0
        if d.shape == "sine":
            return d.value * math.sin(2.0 * math.pi * d.frequency * t + d.phase)
        return d.value * float(self._rng.standard_normal())


class DisturbedModel:
    """A model with one extra held input per disturbed state derivative: ``x' = F(t, x, u) + E w``.

    Parameters
    ----------
    model : object
        A model for :class:`~plants.python_model.PythonModelPlant`.
    states : sequence of str
        The disturbed states; their disturbances are the inputs ``"dx:<state>"`` after the model's.
    """

    def __init__(self, model: Any, states: Sequence[str]) -> None:
        state_names, input_names = model_names(model)
        self.model = model
        self.state_names = state_names
        self.input_names = (*input_names, *(STATE_TARGET + s for s in states))
        self._rhs = model_rhs(model)
        self._nu = len(input_names)
        self._rows = [state_names.index(s) for s in states]

    def rhs(self, t: float, x: np.ndarray, u: np.ndarray) -> list[float]:
        """``F(t, x, u[:nu]) + E u[nu:]``, shapes (nx,), (nu + nw,) -> (nx,)."""
        dx = list(self._rhs(t, x, u[: self._nu]))
        for row, w in zip(self._rows, u[self._nu:].tolist()):
            dx[row] += w
        return dx


class UncertainPlant(PlantBase):
    """A plant with :class:`Uncertainty` applied (see the module's conventions).

    Parameters
    ----------
    plant : Plant
        The true plant; when the uncertainty disturbs state derivatives, one of
        :class:`DisturbedModel`'s inputs (as :func:`open_uncertain_plant` builds it).
    uncertainty : Uncertainty
    Ts : float
        Sampling period [s]: disturbances are indexed by sample.
    input_names : sequence of str, optional
        The controller's inputs (default: the plant's, minus ``dx:`` ones).

    Attributes
    ----------
    measurement : ndarray, shape (ny,)
        What the controller receives at the current sample.
    """

    def __init__(self, plant: Plant, uncertainty: Uncertainty, Ts: float, input_names: Sequence[str] | None = None) -> None:
        self.plant = plant
        self.uncertainty = uncertainty
        self.Ts = float(Ts)
        self.state_names = tuple(plant.state_names)
        self.input_names = tuple(input_names) if input_names is not None else tuple(
            n for n in plant.input_names if not n.startswith(STATE_TARGET))
        uncertainty.check(self.state_names, self.input_names)
        self.output_names = uncertainty.measurement.names(self.state_names)
        self._h = uncertainty.measurement.function(self.state_names)
        self._std = np.asarray(uncertainty.std, dtype=float)
        self._states = tuple(dict.fromkeys(d.state for d in uncertainty.disturbances if d.state is not None))
        expected = (*self.input_names, *(STATE_TARGET + s for s in self._states))
        if tuple(plant.input_names) != expected:
            raise PlantConfigError(
                f"the plant's inputs {tuple(plant.input_names)} must be {expected} to take the disturbances; "
                "build it with open_uncertain_plant"
            )
        self._nu = len(self.input_names)
        # The column of the plant's input each disturbance adds to.
        self._columns = [self._nu + self._states.index(d.state) if d.state is not None else self.input_names.index(d.target)
                         for d in uncertainty.disturbances]
        self._k = 0
        self._t0 = 0.0
        self.measurement = np.empty(len(self.output_names))
        self._reset_streams()

    @property
    def signals(self) -> np.ndarray:
        """The wrapped plant's outputs beside its state (a system's component outputs), shape (nsignals,)."""
        return getattr(self.plant, "signals", np.empty(0))

    def _reset_streams(self) -> None:
        u = self.uncertainty
        self._noise = stream(u.seed, NOISE_STREAM)
        self._sources = [_Source(d, i, u.seed, self.Ts) for i, d in enumerate(u.disturbances)]
        self._history: deque[np.ndarray] = deque(maxlen=u.measurement.delay + 1)

    @property
    def t(self) -> float:
        """Current time [s]."""
        return self.plant.t

    def _measure(self, x: np.ndarray) -> None:
        y = self._h(x)
        if self._std.size:
            y = y + self._std * self._noise.standard_normal(self._std.size)
        if not self._history:
            self._history.extend([y] * self._history.maxlen)
        else:
            self._history.append(y)
        self.measurement = self._history[0].copy()

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Restart at ``x0`` (nx,), ``t0`` [s], every stream from its seed; the true state (nx,)."""
        self._reset_streams()
        self._k, self._t0 = 0, float(t0)
        x = self.plant.reset(x0, t0)
        self._measure(x)
        return x

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold ``u`` (nu,) plus this sample's disturbances over ``dt`` [s]; the true state (nx,) after."""
        k = self._k
        t = self._t0 + k * self.Ts
        applied = np.zeros(self._nu + len(self._states))
        applied[: self._nu] = u
        for source, column in zip(self._sources, self._columns):
            applied[column] += source.value(k, t)
        x = self.plant.step(applied, dt)
        self._k = k + 1
        self._measure(x)
        return x

    def close(self) -> None:
        """Close the true plant; calling it again does nothing."""
        self.plant.close()


def open_uncertain_plant(spec: Any, uncertainty: Uncertainty, Ts: float, base_dir: str | Path | None = None) -> UncertainPlant:
    """The plant ``spec`` (a :class:`~plants.spec.PlantSpec`) describes, with ``uncertainty`` applied.

    Raises
    ------
    PlantConfigError
        The uncertainty does not fit the plant (e.g. a state derivative of an FMU).
    """
    from plants.spec import open_plant

    states = tuple(dict.fromkeys(d.state for d in uncertainty.disturbances if d.state is not None))
    if not states:
        return UncertainPlant(open_plant(spec, base_dir), uncertainty, Ts)
    if spec.kind != "python":
        raise PlantConfigError(
            f"disturbance on {STATE_TARGET}{states[0]}: an FMU plant takes disturbances on its inputs only; "
            "a state's derivative needs a Python plant"
        )
    from plants.loading import instantiate
    from plants.python_model import PythonModelPlant

    model = instantiate(spec.model, spec.params, base_dir)
    inner = PythonModelPlant(DisturbedModel(model, states), rtol=spec.rtol, atol=spec.atol, method=spec.method)
    return UncertainPlant(inner, uncertainty, Ts, input_names=model_names(model)[1])
