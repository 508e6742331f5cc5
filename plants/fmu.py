"""FMU plants through fmpy (the only module that imports fmpy).

FMI 2.0 Co-Simulation and Model Exchange, FMI 3.0 Co-Simulation. Everything the scenario
asks of the FMU is checked when it is opened, before a run starts; the per-step path calls
the FMI functions directly through ctypes on preallocated buffers and value references
resolved once.
"""
from __future__ import annotations

import difflib
import shutil
import zipfile
from collections.abc import Mapping
from ctypes import byref, c_bool, c_double, c_int32, c_uint32, c_void_p
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2EventInfo
from fmpy.fmi3 import FMU3Slave
from fmpy.model_description import ModelDescription, ScalarVariable, read_model_description
from scipy.integrate import ode

from plants.base import PlantBase
from plants.errors import FMICallError, FMUError, SimulationError

INTERFACES = ("cs", "me")
STATUS = {
    "2.0": ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending"),
    "3.0": ("fmi3OK", "fmi3Warning", "fmi3Discard", "fmi3Error", "fmi3Fatal"),
}
REAL_TYPES = ("Real", "Float64")
#: variable types a parameter or start value may have, per FMI version
SETTABLE_TYPES = {"2.0": ("Real", "Integer", "Boolean"), "3.0": ("Float64", "Int32", "Boolean")}
#: an input must be settable during the run, a state readable
READABLE = ("output", "local")
#: most event iterations (fmi2NewDiscreteStates) before giving up
MAX_EVENT_ITERATIONS = 100


def _nearest(name: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(name, candidates, n=3, cutoff=0.5)
    return f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""


def _names_of(variables: list[ScalarVariable]) -> str:
    return ", ".join(v.name for v in variables) if variables else "none"


def read_fmu(path: str | Path, interface: str) -> ModelDescription:
    """Check that ``path`` is an FMU this adapter can run through ``interface``.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    interface : {"cs", "me"}
        Co-Simulation or Model Exchange.

    Returns
    -------
    ModelDescription
        fmpy's parsed ``modelDescription.xml``.
    """
    path = Path(path)
    if interface not in INTERFACES:
        raise FMUError(f"interface {interface!r} is not known; use 'cs' (Co-Simulation) or 'me' (Model Exchange)")
    if not path.is_file():
        raise FMUError(f"FMU file {path} does not exist; check the plant path in the scenario")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path} is not a zip archive, so not an FMU; export the model as an .fmu")
    with zipfile.ZipFile(path) as archive:
        if "modelDescription.xml" not in archive.namelist():
            raise FMUError(f"{path} is a zip archive without modelDescription.xml, so not an FMU")
        try:
            version = ElementTree.fromstring(archive.read("modelDescription.xml")).get("fmiVersion")
        except ElementTree.ParseError as exc:
            raise FMUError(f"{path}: modelDescription.xml is not well-formed XML: {exc}") from exc
    # checked before fmpy parses, so that an FMI 1.0 FMU is refused by its version, not its layout
    if version not in STATUS:
        raise FMUError(
            f"{path.name} is an FMI {version} FMU; supported are FMI 2.0 (Co-Simulation, Model Exchange) "
            "and FMI 3.0 (Co-Simulation)"
        )
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions for malformed descriptions
        raise FMUError(f"{path}: modelDescription.xml cannot be read: {exc}") from exc
    kinds = [k for k, present in (("cs", md.coSimulation), ("me", md.modelExchange)) if present is not None]
    if interface not in kinds:
        offered = " and ".join({"cs": "Co-Simulation", "me": "Model Exchange"}[k] for k in kinds) or "no interface"
        raise FMUError(
            f"{path.name} does not offer {'Co-Simulation' if interface == 'cs' else 'Model Exchange'} "
            f"(it offers {offered}); set interface = {kinds[0]!r}" if kinds else f"{path.name} offers no interface"
        )
    if md.fmiVersion == "3.0" and interface == "me":
        raise FMUError(f"{path.name}: FMI 3.0 Model Exchange is not supported; use interface = 'cs'")
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform not in platforms:
        raise FMUError(
            f"{path.name} has no binary for this platform ({fmpy.platform}); it has "
            f"{', '.join(platforms) or 'no binaries'}. Export it for {fmpy.platform}"
        )
    return md


class FMUPlant(PlantBase):
    """A plant simulated by an FMU.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    states : mapping of str to str
        Controller state name -> FMU variable (Real, output or local), in state order.
    inputs : mapping of str to str
        Controller input name -> FMU variable of causality ``input``, in input order.
    parameters : mapping of str to float
        FMU parameter -> value, set before initialization.
    start_values : mapping of str to float
        FMU variable -> start value, set before initialization.
    interface : {"cs", "me"}
        Co-Simulation (the FMU integrates) or Model Exchange (integrated here).
    rtol, atol : float
        Tolerances: ``rtol`` is passed to the FMU (``setupExperiment``); both drive the
        Model Exchange integrator.
    method : {"dop853", "dopri5"}
        Model Exchange integrator (scipy's explicit Runge-Kutta codes).
    """

    def __init__(
        self,
        path: str | Path,
        states: Mapping[str, str],
        inputs: Mapping[str, str],
        parameters: Mapping[str, float] | None = None,
        start_values: Mapping[str, float] | None = None,
        interface: str = "cs",
        rtol: float = 1e-10,
        atol: float = 1e-12,
        method: str = "dop853",
    ) -> None:
        self.path = Path(path)
        self.interface = interface
        self.rtol, self.atol, self.method = float(rtol), float(atol), method
        self._fmu: Any = None
        self._unzipped: str | None = None
        self._initialized = False
        self._log: list[str] = []
        md = read_fmu(self.path, interface)
        self._md = md
        self._version = md.fmiVersion
        self.state_names = tuple(states)
        self.input_names = tuple(inputs)
        if not self.state_names:
            raise FMUError("the plant maps no states; map each controller state to an FMU variable")
        variables = {v.name: v for v in md.modelVariables}
        self._state_vars = [self._lookup(variables, "state", s, fmu_name) for s, fmu_name in states.items()]
        self._input_vars = [self._lookup(variables, "input", i, fmu_name) for i, fmu_name in inputs.items()]
        for name, var in zip(self.state_names, self._state_vars):
            self._check_state(name, var)
        for name, var in zip(self.input_names, self._input_vars):
            self._check_input(name, var, md)
        self._settings = [
            *(self._check_setting("parameter", variables, n, v) for n, v in (parameters or {}).items()),
            *(self._check_setting("start value", variables, n, v) for n, v in (start_values or {}).items()),
        ]
        if method not in ("dop853", "dopri5"):
            raise FMUError(f"Model Exchange method {method!r} is not known; use 'dop853' or 'dopri5'")
        self._open()
        # A first initialization at the FMU's own start values surfaces bad parameters and
        # failing FMI calls now, at load, rather than at the first sample of a run.
        self._x = np.zeros(len(self.state_names))
        self._t = 0.0
        self._initialize(None, 0.0)

    # ---- checks at load -------------------------------------------------------------

    def _lookup(self, variables: dict[str, ScalarVariable], role: str, name: str, fmu_name: str) -> ScalarVariable:
        if not isinstance(fmu_name, str) or fmu_name not in variables:
            raise FMUError(
                f"{role} {name!r} maps to {fmu_name!r}, which is not a variable of {self.path.name}"
                f"{_nearest(str(fmu_name), list(variables))}"
            )
        return variables[fmu_name]

    def _check_state(self, name: str, var: ScalarVariable) -> None:
        if var.type not in REAL_TYPES:
            raise FMUError(f"state {name!r} maps to {var.name!r} of type {var.type}; a state must be a Real variable")
        if var.causality not in READABLE:
            raise FMUError(
                f"state {name!r} maps to {var.name!r} whose causality is {var.causality!r}; a state must be an "
                f"output or local variable of {self.path.name}"
            )
        if var.initial not in ("exact", "approx", None) or var.start is None:
            raise FMUError(
                f"state {name!r} maps to {var.name!r}, which has no settable start value (initial = "
                f"{var.initial!r}), so reset(x0) cannot set it"
            )

    def _check_input(self, name: str, var: ScalarVariable, md: ModelDescription) -> None:
        if var.causality != "input":
            inputs = [v for v in md.modelVariables if v.causality == "input"]
            raise FMUError(
                f"input {name!r} maps to {var.name!r} whose causality is {var.causality!r}, not 'input'; "
                f"the inputs of {self.path.name} are: {_names_of(inputs)}"
            )
        if var.type not in REAL_TYPES:
            raise FMUError(f"input {name!r} maps to {var.name!r} of type {var.type}; an input must be Real")

    def _check_setting(
        self, role: str, variables: dict[str, ScalarVariable], name: str, value: Any
    ) -> tuple[ScalarVariable, Any]:
        var = self._lookup(variables, role, name, name)
        if role == "parameter" and var.causality not in ("parameter", "structuralParameter"):
            params = [v for v in variables.values() if v.causality == "parameter"]
            raise FMUError(
                f"parameter {name!r} has causality {var.causality!r} in {self.path.name}, not 'parameter'; its "
                f"parameters are: {_names_of(params)} (use start_values for other variables)"
            )
        if role == "start value" and (
            var.variability == "constant" or (var.causality not in ("input", "parameter") and var.initial not in ("exact", "approx"))
        ):
            raise FMUError(
                f"start value for {name!r}: the variable (causality {var.causality!r}, initial {var.initial!r}) "
                "has no start value that can be set"
            )
        if var.type not in SETTABLE_TYPES[self._version]:
            raise FMUError(f"{role} {name!r} is of type {var.type}; only {', '.join(SETTABLE_TYPES[self._version])} can be set")
        if isinstance(value, bool) != (var.type == "Boolean") or not isinstance(value, (int, float)):
            raise FMUError(f"{role} {name!r} is of type {var.type}; got {value!r}")
        if var.type in ("Integer", "Int32") and float(value) != int(value):
            raise FMUError(f"{role} {name!r} is an integer variable; got {value!r}")
        return var, value

    # ---- FMI calls ------------------------------------------------------------------

    def _logger(self, env: Any, instance: Any, status: int, category: Any, message: bytes) -> None:
        self._log.append(message.decode("utf-8", "replace"))

    def _log3(self, env: Any, status: int, category: Any, message: bytes) -> None:
        self._log.append(message.decode("utf-8", "replace"))

    def _check(self, function: str, status: int) -> None:
        if status > 1:  # OK and Warning go on; Discard, Error, Fatal stop the plant
            names = STATUS[self._version]
            label = names[status] if 0 <= status < len(names) else f"status {status}"
            detail = "; ".join(self._log[-3:])
            raise FMICallError(function, label, detail)

    def _open(self) -> None:
        md = self._md
        self._unzipped = fmpy.extract(str(self.path))
        kind = {("2.0", "cs"): FMU2Slave, ("2.0", "me"): FMU2Model, ("3.0", "cs"): FMU3Slave}[(self._version, self.interface)]
        identifier = (md.coSimulation if self.interface == "cs" else md.modelExchange).modelIdentifier
        try:
            self._fmu = kind(guid=md.guid, unzipDirectory=self._unzipped, modelIdentifier=identifier, instanceName="plant")
        except Exception as exc:  # fmpy raises bare Exceptions when the library is missing or fails to load
            self.close()
            raise FMUError(f"{self.path.name}: the binary cannot be loaded: {exc}") from exc
        try:
            if self._version == "2.0":
                from fmpy.logging import addLoggerProxy

                self._callbacks = fmi2CallbackFunctions()
                self._callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
                self._callbacks.allocateMemory = type(self._callbacks.allocateMemory)(fmpy.calloc)
                self._callbacks.freeMemory = type(self._callbacks.freeMemory)(fmpy.free)
                # the FMU's logger is variadic; fmpy's C proxy formats the message for Python
                addLoggerProxy(byref(self._callbacks))
                self._fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
            else:
                self._fmu.instantiate(logMessage=self._log3, loggingOn=True)
        except Exception as exc:
            detail = "; ".join(self._log[-3:])
            self._fmu.component = None
            self.close()
            name = "fmi2Instantiate" if self._version == "2.0" else "fmi3InstantiateCoSimulation"
            raise FMICallError(name, "NULL", detail or str(exc)) from exc
        f = self._fmu._functions
        prefix = "fmi2" if self._version == "2.0" else "fmi3"
        real = "Real" if self._version == "2.0" else "Float64"
        self._set_real, self._get_real = f[f"{prefix}Set{real}"], f[f"{prefix}Get{real}"]
        nx, nu = len(self._state_vars), len(self._input_vars)
        self._vr_x = (c_uint32 * nx)(*(v.valueReference for v in self._state_vars))
        self._vr_u = (c_uint32 * max(nu, 1))(*(v.valueReference for v in self._input_vars))
        self._x_buf = (c_double * nx)()
        self._u_buf = (c_double * max(nu, 1))()
        self._x_view = np.ctypeslib.as_array(self._x_buf)
        self._u_view = np.ctypeslib.as_array(self._u_buf)[:nu]
        self._component = c_void_p(self._fmu.component)
        if self._version == "3.0":
            # eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime of fmi3DoStep
            self._flags = [c_bool(False) for _ in range(3)]
            self._last_time = c_double(0.0)
            self._flag_refs = [byref(b) for b in self._flags] + [byref(self._last_time)]
        if self.interface == "me":
            self._nz = md.numberOfEventIndicators or 0
            self._ncs = len(md.derivatives)
            self._cs_buf = (c_double * max(self._ncs, 1))()
            self._dx_buf = (c_double * max(self._ncs, 1))()
            self._z_buf = (c_double * max(self._nz, 1))()
            self._cs_view = np.ctypeslib.as_array(self._cs_buf)[: self._ncs]
            self._dx_view = np.ctypeslib.as_array(self._dx_buf)[: self._ncs]
            self._z_view = np.ctypeslib.as_array(self._z_buf)[: self._nz]
            self._solver = ode(self._derivatives).set_integrator(
                self.method, rtol=self.rtol, atol=self.atol, nsteps=100_000
            )

    def _set(self, var: ScalarVariable, value: Any) -> None:
        v2 = self._version == "2.0"
        kind = {"Real": "Real", "Float64": "Float64", "Integer": "Integer", "Int32": "Int32", "Boolean": "Boolean"}[var.type]
        function = f"{'fmi2' if v2 else 'fmi3'}Set{kind}"
        vr = (c_uint32 * 1)(var.valueReference)
        if kind in ("Real", "Float64"):
            values: Any = (c_double * 1)(float(value))
        elif kind in ("Integer", "Int32"):
            values = (c_int32 * 1)(int(value))
        else:
            values = (c_int32 * 1)(int(bool(value))) if v2 else (c_bool * 1)(bool(value))
        args = (self._fmu.component, vr, 1, values) + (() if v2 else (1,))
        self._check(function, self._fmu._functions[function](*args))

    def _initialize(self, x0: np.ndarray | None, t0: float) -> None:
        fmu, f = self._fmu, self._fmu._functions
        c = fmu.component
        v2 = self._version == "2.0"
        p = "fmi2" if v2 else "fmi3"
        if self._initialized:
            self._check(f"{p}Reset", f[f"{p}Reset"](c))
            self._initialized = False
        if v2:
            self._check("fmi2SetupExperiment", f["fmi2SetupExperiment"](c, 1, self.rtol, t0, 0, 0.0))
        for var, value in self._settings:
            self._set(var, value)
        if x0 is not None:
            for var, value in zip(self._state_vars, x0):
                self._set(var, value)
        if v2:
            self._check("fmi2EnterInitializationMode", f["fmi2EnterInitializationMode"](c))
        else:
            self._check("fmi3EnterInitializationMode", f["fmi3EnterInitializationMode"](c, True, self.rtol, t0, False, 0.0))
        self._check(f"{p}ExitInitializationMode", f[f"{p}ExitInitializationMode"](c))
        self._initialized = True
        self._t = float(t0)
        if self.interface == "me":
            self._next_event = np.inf
            self._event_iteration()
            self._check("fmi2EnterContinuousTimeMode", f["fmi2EnterContinuousTimeMode"](c))
            self._check("fmi2GetContinuousStates", f["fmi2GetContinuousStates"](c, self._cs_buf, self._ncs))
            if self._nz:
                self._check("fmi2GetEventIndicators", f["fmi2GetEventIndicators"](c, self._z_buf, self._nz))
        self._x = self._read_states()

    def _read_states(self) -> np.ndarray:
        function = "fmi2GetReal" if self._version == "2.0" else "fmi3GetFloat64"
        nx = len(self._state_vars)
        args = (self._component, self._vr_x, nx, self._x_buf) + (() if self._version == "2.0" else (nx,))
        self._check(function, self._get_real(*args))
        x = self._x_view.copy()
        if not np.all(np.isfinite(x)):
            raise SimulationError(f"the FMU state became non-finite at t = {self._t:.9g} s: {x.tolist()}")
        return x

    # ---- Model Exchange ---------------------------------------------------------------

    def _event_iteration(self) -> None:
        f, c = self._fmu._functions, self._fmu.component
        info = fmi2EventInfo()
        info.newDiscreteStatesNeeded = 1
        for _ in range(MAX_EVENT_ITERATIONS):
            self._check("fmi2NewDiscreteStates", f["fmi2NewDiscreteStates"](c, byref(info)))
            if info.terminateSimulation:
                raise SimulationError(f"the FMU asked to terminate the simulation at t = {self._t:.9g} s")
            if not info.newDiscreteStatesNeeded:
                break
        else:
            raise SimulationError(f"the FMU's event iteration did not settle at t = {self._t:.9g} s")
        self._next_event = info.nextEventTime if info.nextEventTimeDefined else np.inf

    def _derivatives(self, t: float, x: np.ndarray) -> np.ndarray:
        f, c = self._fmu._functions, self._component
        self._check("fmi2SetTime", f["fmi2SetTime"](c, t))
        self._cs_view[:] = x
        self._check("fmi2SetContinuousStates", f["fmi2SetContinuousStates"](c, self._cs_buf, self._ncs))
        self._check("fmi2GetDerivatives", f["fmi2GetDerivatives"](c, self._dx_buf, self._ncs))
        return self._dx_view.copy()

    def _me_advance(self, t1: float) -> None:
        """Integrate the continuous states to ``t1``, handling time and step-end state events."""
        f, c = self._fmu._functions, self._component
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
                self._check("fmi2SetTime", f["fmi2SetTime"](c, t_stop))
            self._t = t_stop
            enter, terminate = c_int32(0), c_int32(0)
            self._check(
                "fmi2CompletedIntegratorStep",
                f["fmi2CompletedIntegratorStep"](c, 1, byref(enter), byref(terminate)),
            )
            if terminate.value:
                raise SimulationError(f"the FMU asked to terminate the simulation at t = {self._t:.9g} s")
            state_event = False
            if self._nz:
                z_before = self._z_view.copy()
                self._check("fmi2GetEventIndicators", f["fmi2GetEventIndicators"](c, self._z_buf, self._nz))
                state_event = bool(np.any(np.signbit(z_before) != np.signbit(self._z_view)))
            if enter.value or state_event or t_stop >= self._next_event:
                # state events are handled at the end of the step in which they occur
                self._check("fmi2EnterEventMode", f["fmi2EnterEventMode"](c))
                self._event_iteration()
                self._check("fmi2EnterContinuousTimeMode", f["fmi2EnterContinuousTimeMode"](c))
                self._check("fmi2GetContinuousStates", f["fmi2GetContinuousStates"](c, self._cs_buf, self._ncs))
                if self._nz:
                    self._check("fmi2GetEventIndicators", f["fmi2GetEventIndicators"](c, self._z_buf, self._nz))

    # ---- Plant interface ------------------------------------------------------------

    @property
    def t(self) -> float:
        """Current time [s]."""
        return self._t

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Re-initialize the FMU at state ``x0`` (nx,) and time ``t0`` [s]; return the state (nx,)."""
        if self._fmu is None:
            raise SimulationError("the FMU plant is closed")
        x = np.array(x0, dtype=float).reshape(-1)
        if x.shape != (len(self.state_names),):
            raise SimulationError(f"x0 has {x.size} entries, the plant has {len(self.state_names)} states {self.state_names}")
        if not np.all(np.isfinite(x)):
            raise SimulationError(f"x0 = {x.tolist()} is not finite")
        self._initialize(x, float(t0))
        return self._x.copy()

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold ``u`` (nu,) over ``dt`` [s]; return the state (nx,) at ``t + dt``."""
        nu = len(self._input_vars)
        self._u_view[:] = u
        t0 = self._t
        if self._version == "2.0":
            if nu:
                self._check("fmi2SetReal", self._set_real(self._component, self._vr_u, nu, self._u_buf))
            if self.interface == "cs":
                self._check("fmi2DoStep", self._fmu._functions["fmi2DoStep"](self._component, t0, dt, 1))
                self._t = t0 + dt
            else:
                self._me_advance(t0 + dt)
        else:
            if nu:
                self._check("fmi3SetFloat64", self._set_real(self._component, self._vr_u, nu, self._u_buf, nu))
            self._check(
                "fmi3DoStep", self._fmu._functions["fmi3DoStep"](self._component, t0, dt, True, *self._flag_refs)
            )
            if self._flags[1].value or self._flags[2].value:
                raise SimulationError(f"the FMU stopped early (terminate or early return) at t = {self._last_time.value:.9g} s")
            self._t = t0 + dt
        self._x = self._read_states()
        return self._x.copy()

    def close(self) -> None:
        """Terminate and free the FMU instance and delete its unpacked files; idempotent."""
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if fmu.component is not None:
                    if self._initialized:
                        fmu.terminate()
                    fmu.freeInstance()
                else:
                    fmu.freeLibrary()
            except Exception:  # freeing a failed FMU must not hide the error that brought us here
                pass
        if self._unzipped is not None:
            shutil.rmtree(self._unzipped, ignore_errors=True)
            self._unzipped = None

    def __del__(self) -> None:
        self.close()


def default_mapping(path: str | Path, interface: str) -> tuple[dict[str, str], dict[str, str]]:
    """The mapping used when a scenario gives none: the FMU's Real outputs and inputs by name.

    Returns
    -------
    states, inputs : dict of str to str
        Identity maps over the output and input variable names, in modelDescription order.
    """
    md = read_fmu(path, interface)
    outputs = {v.name: v.name for v in md.modelVariables if v.causality == "output" and v.type in REAL_TYPES}
    inputs = {v.name: v.name for v in md.modelVariables if v.causality == "input" and v.type in REAL_TYPES}
    return outputs, inputs
