"""FMI 2.0 Model Exchange: the FMU gives derivatives, scipy's ``ode`` integrates them here.

Within one plant step the continuous states are integrated up to the next time event (or
the end of the step). After each integrator step the FMU is told
(``fmi2CompletedIntegratorStep``) and the event indicators are compared with their values
before it; a sign change, a time event or the FMU's request enters event mode, where the
discrete states are iterated to a fixed point before continuous time resumes.
"""
from __future__ import annotations

from ctypes import byref, c_double, c_int32

import numpy as np
from fmpy.fmi2 import FMU2Model, fmi2EventInfo

from plants.errors import SimulationError
from plants.fmu.fmi2 import FMI2Plant

#: most event iterations (fmi2NewDiscreteStates) before giving up
MAX_EVENT_ITERATIONS = 100


class FMI2ModelExchangePlant(FMI2Plant):
    """An FMI 2.0 Model Exchange FMU (see :class:`plants.fmu.base.FMUPlant` for the parameters)."""

    interface = "me"
    _FMPY_CLASS = FMU2Model

    def _allocate(self) -> None:
        super()._allocate()
        f = self._c_functions
        self._set_time, self._set_states = f["fmi2SetTime"], f["fmi2SetContinuousStates"]
        self._get_derivatives = f["fmi2GetDerivatives"]
        md = self._md
        self._nz = md.numberOfEventIndicators or 0
        self._ncs = len(md.derivatives)
        # continuous states (ncs,), their derivatives (ncs,) and the event indicators (nz,)
        self._cs_buf = (c_double * max(self._ncs, 1))()
        self._dx_buf = (c_double * max(self._ncs, 1))()
        self._z_buf = (c_double * max(self._nz, 1))()
        self._cs_view = np.ctypeslib.as_array(self._cs_buf)[: self._ncs]
        self._dx_view = np.ctypeslib.as_array(self._dx_buf)[: self._ncs]
        self._z_view = np.ctypeslib.as_array(self._z_buf)[: self._nz]
        from scipy.integrate import ode  # here: ~1 s of imports that only this plant needs

        self._solver = ode(self._derivatives).set_integrator(self.method, rtol=self.rtol, atol=self.atol, nsteps=100_000)

    def _after_initialization(self) -> None:
        self._next_event = np.inf
        self._event_iteration()
        self._enter_continuous_time_mode()

    def _enter_continuous_time_mode(self) -> None:
        c = self._component
        self._call("fmi2EnterContinuousTimeMode", c)
        self._call("fmi2GetContinuousStates", c, self._cs_buf, self._ncs)
        if self._nz:
            self._call("fmi2GetEventIndicators", c, self._z_buf, self._nz)

    def _event_iteration(self) -> None:
        info = fmi2EventInfo()
        info.newDiscreteStatesNeeded = 1
        for _ in range(MAX_EVENT_ITERATIONS):
            self._call("fmi2NewDiscreteStates", self._component, byref(info))
            if info.terminateSimulation:
                raise SimulationError(f"the FMU asked to terminate the simulation at t = {self._t:.9g} s")
            if not info.newDiscreteStatesNeeded:
                break
        else:
            raise SimulationError(f"the FMU's event iteration did not settle at t = {self._t:.9g} s")
        self._next_event = info.nextEventTime if info.nextEventTimeDefined else np.inf

    def _derivatives(self, t: float, x: np.ndarray) -> np.ndarray:
        """The FMU's state derivatives (ncs,) at time ``t`` [s] and continuous states ``x`` (ncs,)."""
        c = self._component
        self._check("fmi2SetTime", self._set_time(c, t))
        self._cs_view[:] = x
        self._check("fmi2SetContinuousStates", self._set_states(c, self._cs_buf, self._ncs))
        self._check("fmi2GetDerivatives", self._get_derivatives(c, self._dx_buf, self._ncs))
        return self._dx_view.copy()

    def _advance(self, dt: float) -> None:
        """Integrate the continuous states to ``t + dt``, handling time and step-end state events."""
        c = self._component
        t1 = self._t + dt
        while self._t < t1:
            t_stop = min(t1, self._next_event)
            if self._ncs:
                solver = self._solver
                solver.set_initial_value(self._cs_view.copy(), self._t)
                x = solver.integrate(t_stop)
                if not solver.successful():
                    raise SimulationError(
                        f"{self.method} failed on [{self._t:.9g}, {t_stop:.9g}] s (code {solver.get_return_code()})"
                    )
                self._derivatives(t_stop, x)  # leaves time and states of the FMU at t_stop
            else:
                self._call("fmi2SetTime", c, t_stop)
            self._t = t_stop
            enter, terminate = c_int32(0), c_int32(0)
            self._call("fmi2CompletedIntegratorStep", c, 1, byref(enter), byref(terminate))
            if terminate.value:
                raise SimulationError(f"the FMU asked to terminate the simulation at t = {self._t:.9g} s")
            state_event = False
            if self._nz:
                z_before = self._z_view.copy()
                self._call("fmi2GetEventIndicators", c, self._z_buf, self._nz)
                state_event = bool(np.any(np.signbit(z_before) != np.signbit(self._z_view)))
            if enter.value or state_event or t_stop >= self._next_event:
                # state events are handled at the end of the step in which they occur
                self._call("fmi2EnterEventMode", c)
                self._event_iteration()
                self._enter_continuous_time_mode()
