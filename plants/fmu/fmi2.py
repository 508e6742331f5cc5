"""What FMI 2.0 Co-Simulation and Model Exchange share: instantiation, setters, initialization calls."""
from __future__ import annotations

from ctypes import byref, c_double, c_int32
from typing import Any

import fmpy
from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.logging import addLoggerProxy

from plants.fmu.base import FMUPlant


class FMI2Plant(FMUPlant):
    """An FMI 2.0 FMU; the subclasses say how it advances (see :class:`FMUPlant` for the parameters)."""

    fmi_version = "2.0"
    STATUS = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
    _INSTANTIATE = "fmi2Instantiate"
    _RESET = "fmi2Reset"
    _EXIT_INITIALIZATION_MODE = "fmi2ExitInitializationMode"
    _SET_REAL, _GET_REAL = "fmi2SetReal", "fmi2GetReal"
    _SETTERS = {
        "Real": ("fmi2SetReal", c_double, float),
        "Integer": ("fmi2SetInteger", c_int32, int),
        "Boolean": ("fmi2SetBoolean", c_int32, lambda value: int(bool(value))),
    }

    def _logger(self, env: Any, instance: Any, status: int, category: Any, message: bytes) -> None:
        self._record(message)

    def _instantiate(self) -> None:
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
        self._callbacks.allocateMemory = type(self._callbacks.allocateMemory)(fmpy.calloc)
        self._callbacks.freeMemory = type(self._callbacks.freeMemory)(fmpy.free)
        # the FMU's logger is variadic; fmpy's C proxy formats the message for Python
        addLoggerProxy(byref(self._callbacks))
        self._fmu.instantiate(callbacks=self._callbacks, loggingOn=True)

    def _array_args(self, vr: Any, n: int, values: Any) -> tuple:
        return (self._component, vr, n, values)

    def _setup_experiment(self, t0: float) -> None:
        # tolerance defined, start time t0, no stop time
        self._call("fmi2SetupExperiment", self._component, 1, self.rtol, t0, 0, 0.0)

    def _enter_initialization_mode(self, t0: float) -> None:
        self._call("fmi2EnterInitializationMode", self._component)
