"""The FMU's C functions as raw ctypes pointers: the one place that uses fmpy's private API.

fmpy binds every FMI function of the loaded binary to a ctypes pointer with its argument
and result types declared, and keeps them in the private dict ``_FMU._functions``. Its
public API offers two wrappers over these, and both cost too much on the per-step path:

- ``setReal``/``doStep``/``getReal`` (``setFloat64``/... for FMI 3.0) build new ctypes
  arrays from Python lists on every call;
- ``fmi2SetReal``/``fmi2DoStep``/... go through ``_FMU._call``, a Python layer that looks
  the pointer up and checks the status (raising fmpy's own exception, which would then
  have to be translated into :class:`plants.errors.FMICallError`).

Measured on the built-in Lotka-Volterra FMU, one step (set 2 inputs, do a 1 ms step, get
2 states; median of 20 000 steps, 2-core x86_64, Python 3.11, fmpy 0.3.32, load average
under 1.2):

==================  ===========  =====================  ===========================
                    raw pointer  public ``fmi*`` calls  public ``setReal``/``doStep``
==================  ===========  =====================  ===========================
FMI 2.0 CS [us]     2.5          3.1                    5.8
FMI 3.0 CS [us]     3.7          4.4                    7.6
==================  ===========  =====================  ===========================

The plant's whole step costs about 5.5 us (FMI 2.0) and 6.7 us (FMI 3.0), so the public
``fmi*`` calls would make it about 10 % slower and ``setReal``/``doStep``/``getReal``
about 60 %. The plants therefore call the pointers directly, on buffers allocated once,
and check the status themselves.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fmpy.fmi1 import _FMU


def c_functions(fmu: _FMU) -> Mapping[str, Callable[..., Any]]:
    """FMI function name (e.g. ``"fmi2DoStep"``) -> ctypes pointer of the loaded ``fmu``.

    Each pointer takes the FMI C arguments (the instance first) and returns the raw
    status code (an int) for functions that return ``fmi2Status``/``fmi3Status``.
    """
    return fmu._functions
