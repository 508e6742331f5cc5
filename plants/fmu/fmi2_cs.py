"""FMI 2.0 Co-Simulation: the FMU integrates itself, one ``fmi2DoStep`` per plant step."""
from __future__ import annotations

from fmpy.fmi2 import FMU2Slave

from plants.fmu.fmi2 import FMI2Plant


class FMI2CoSimulationPlant(FMI2Plant):
    """An FMI 2.0 Co-Simulation FMU (see :class:`plants.fmu.base.FMUPlant` for the parameters)."""

    interface = "cs"
    _FMPY_CLASS = FMU2Slave

    def _allocate(self) -> None:
        super()._allocate()
        self._do_step = self._c_functions["fmi2DoStep"]

    def _advance(self, dt: float) -> None:
        t0 = self._t
        # noSetFMUStatePriorToCurrentPoint = true: the plant never rolls back
        self._check("fmi2DoStep", self._do_step(self._component, t0, dt, 1))
        self._t = t0 + dt
