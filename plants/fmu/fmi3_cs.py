"""FMI 3.0 Co-Simulation: the FMU integrates itself, one ``fmi3DoStep`` per plant step."""
from __future__ import annotations

from ctypes import byref, c_bool, c_double, c_int32
from typing import Any

from fmpy.fmi3 import FMU3Slave

from plants.errors import SimulationError
from plants.fmu.base import FMUPlant


class FMI3CoSimulationPlant(FMUPlant):
    """An FMI 3.0 Co-Simulation FMU (see :class:`plants.fmu.base.FMUPlant` for the parameters)."""

    fmi_version = "3.0"
    interface = "cs"
    STATUS = ("fmi3OK", "fmi3Warning", "fmi3Discard", "fmi3Error", "fmi3Fatal")
    _FMPY_CLASS = FMU3Slave
    _INSTANTIATE = "fmi3InstantiateCoSimulation"
    _RESET = "fmi3Reset"
    _EXIT_INITIALIZATION_MODE = "fmi3ExitInitializationMode"
    _SET_REAL, _GET_REAL = "fmi3SetFloat64", "fmi3GetFloat64"
    _SETTERS = {
        "Float64": ("fmi3SetFloat64", c_double, float),
        "Int32": ("fmi3SetInt32", c_int32, int),
        "Boolean": ("fmi3SetBoolean", c_bool, bool),
    }

    def _log_message(self, env: Any, status: int, category: Any, message: bytes) -> None:
        self._record(message)

    def _instantiate(self) -> None:
        self._fmu.instantiate(logMessage=self._log_message, loggingOn=True)

    def _array_args(self, vr: Any, n: int, values: Any) -> tuple:
        # FMI 3.0 variables may be arrays, so the number of values follows the buffer
        return (self._component, vr, n, values, n)

    def _allocate(self) -> None:
        super()._allocate()
        self._do_step = self._c_functions["fmi3DoStep"]
        # eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime of fmi3DoStep
        self._flags = [c_bool(False) for _ in range(3)]
        self._last_time = c_double(0.0)
        self._flag_refs = [byref(b) for b in self._flags] + [byref(self._last_time)]

    def _setup_experiment(self, t0: float) -> None:
        """Nothing: FMI 3.0 takes tolerance and start time on entering initialization mode."""

    def _enter_initialization_mode(self, t0: float) -> None:
        # tolerance defined, start time t0, no stop time
        self._call("fmi3EnterInitializationMode", self._component, True, self.rtol, t0, False, 0.0)

    def _advance(self, dt: float) -> None:
        t0 = self._t
        self._check("fmi3DoStep", self._do_step(self._component, t0, dt, True, *self._flag_refs))
        if self._flags[1].value or self._flags[2].value:
            raise SimulationError(f"the FMU stopped early (terminate or early return) at t = {self._last_time.value:.9g} s")
        self._t = t0 + dt
