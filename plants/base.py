"""The plant interface: something that advances in time under a zero-order-held input."""
from __future__ import annotations

import math
from types import TracebackType
from typing import Protocol, runtime_checkable

import numpy as np


def all_finite(values: np.ndarray) -> bool:
    """True if every entry of ``values`` (a state's or input's few) is finite: per step, in
    Python floats, about 10x cheaper than ``np.all(np.isfinite(values))`` for a few entries (timeit)."""
    return all(map(math.isfinite, values.ravel().tolist()))


@runtime_checkable
class Plant(Protocol):
    """A plant the co-simulation drives sample by sample.

    Implementations hold the input constant over each step (zero-order hold) and integrate
    with their own error control, independently of any controller grid. A non-finite state
    or an integration failure raises :class:`plants.errors.SimulationError`.

    Attributes
    ----------
    state_names : tuple of str
        Names of the measured states, length ``nx``, in the order of the state vector.
    input_names : tuple of str
        Names of the inputs, length ``nu``, in the order of ``u``.
    t : float
        Current time [s].
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def t(self) -> float:
        """Current time [s]."""
        ...

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Restart at state ``x0`` (nx,) and time ``t0`` [s]; return the state (nx,)."""
        ...

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold ``u`` (nu,) over ``dt`` [s]; return the state (nx,) at ``t + dt``."""
        ...

    def close(self) -> None:
        """Release resources; calling it again does nothing."""
        ...

    def __enter__(self) -> Plant:
        ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        ...


class PlantBase:
    """Context-manager plumbing shared by the plants of this package."""

    def close(self) -> None:
        """Release resources; calling it again does nothing."""

    def __enter__(self) -> PlantBase:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
