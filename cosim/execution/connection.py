"""A :class:`Connection` from one component's output port to another's input port."""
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
