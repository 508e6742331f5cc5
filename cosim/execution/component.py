"""What the master steps: a :class:`Component` (a plant, a controller, one FMU of a system)."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np


class Component(Protocol):
    """A participant of an :class:`~cosim.execution.Execution` (libcosim's *slave*).

    Ports are named vectors: ``inputs`` and ``outputs`` map each port to its length. A value
    set on an input holds until it is set again (zero-order hold between steps).

    Attributes
    ----------
    name : str
        Unique within the execution.
    inputs, outputs : Mapping[str, int]
        Port name -> length.
    """

    name: str
    inputs: Mapping[str, int]
    outputs: Mapping[str, int]

    def initialize(self, t0_ns: int) -> None:
        """Reset to the start at ``t0_ns`` [ns]; the outputs then hold their values at ``t0``."""

    def set_input(self, port: str, value: np.ndarray) -> None:
        """Set input ``port`` to ``value``, shape (inputs[port],)."""

    def get_output(self, port: str) -> np.ndarray:
        """The current value of output ``port``, shape (outputs[port],); the caller does not keep it."""

    def do_step(self, t_ns: int, dt_ns: int) -> None:
        """Advance from ``t_ns`` to ``t_ns + dt_ns`` [ns] with the inputs as set."""
