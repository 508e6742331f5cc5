"""A :class:`Connection` from one component's output port to another's input port, and passing values along."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Connection:
    """``target = factor * source + offset``, element-wise (SSP's linear transformation).

    Parameters
    ----------
    source : tuple of (str, str)
        (component, output port).
    target : tuple of (str, str)
        (component, input port), of the same length.
    factor, offset : float
        The linear transformation; the identity by default.
    """

    source: tuple[str, str]
    target: tuple[str, str]
    factor: float = 1.0
    offset: float = 0.0

    def transform(self, value: np.ndarray) -> np.ndarray:
        """The value the target receives for the source's ``value`` (``value`` itself for the identity)."""
        if self.factor == 1.0 and self.offset == 0.0:
            return value
        return self.factor * value + self.offset


def pass_values(passes: tuple) -> None:
    """Set each input of ``passes`` (:meth:`~cosim.execution.Execution.plan`: ``(set_input, port,
    get_output, source port, transform or None)``) from its source's current output."""
    for set_input, port, get_output, out, transform in passes:
        value = get_output(out)
        set_input(port, value if transform is None else transform(value))
