"""The FMU plant every FMI flavour shares: one instance of an FMU binary behind the Plant protocol.

Its life: check the mapping (:func:`plants.fmu.description.fit_mapping`), unpack and load
the binary, instantiate it, resolve the C functions and value references once into
preallocated buffers, initialize (parameters, start values, ``x0``), then step (set the
inputs, advance, read the states) until :meth:`FMUPlant.close`. What differs between FMI
2.0 Co-Simulation, FMI 2.0 Model Exchange and FMI 3.0 Co-Simulation - how to instantiate,
which calls open the initialization, how to advance - is left to the subclasses.
"""
from __future__ import annotations

import shutil
from abc import ABC, abstractmethod
from collections.abc import Mapping
from ctypes import c_double, c_uint32, c_void_p
from pathlib import Path
from typing import Any, ClassVar

import fmpy
import numpy as np
from fmpy.model_description import ModelDescription, ScalarVariable

from plants.base import PlantBase, all_finite
from plants.errors import FMICallError, FMUError, SimulationError
from plants.fmu.description import fit_mapping
from plants.fmu.raw import c_functions

#: integrators a Model Exchange FMU can be driven by (scipy's explicit Runge-Kutta codes)
METHODS = ("dop853", "dopri5")


class FMUPlant(PlantBase, ABC):
    """A plant simulated by an FMU; open one with :func:`plants.fmu.open_fmu`.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    md : ModelDescription
        Its description, already checked by :func:`plants.fmu.read_fmu` for this flavour.
    states : mapping of str to str
        Controller state name -> FMU variable (Real, output or local), in state order.
    inputs : mapping of str to str
        Controller input name -> FMU variable of causality ``input``, in input order.
    parameters : mapping of str to number, optional
        FMU parameter -> value, set before each initialization.
    start_values : mapping of str to number, optional
        FMU variable -> start value, set before each initialization.
    rtol, atol : float
        Tolerances: ``rtol`` is passed to the FMU; both drive the Model Exchange integrator.
    method : {"dop853", "dopri5"}
        Model Exchange integrator.

    Attributes
    ----------
    fmi_version : {"2.0", "3.0"}
    interface : {"cs", "me"}
        Co-Simulation (the FMU integrates) or Model Exchange (integrated here).
    """

    fmi_version: ClassVar[str]
    interface: ClassVar[str]
    #: status names by FMI status code
    STATUS: ClassVar[tuple[str, ...]]
    #: the fmpy class that loads the binary
    _FMPY_CLASS: ClassVar[type]
    #: names of the FMI functions the shared code calls
    _INSTANTIATE: ClassVar[str]
    _RESET: ClassVar[str]
    _EXIT_INITIALIZATION_MODE: ClassVar[str]
    _SET_REAL: ClassVar[str]
    _GET_REAL: ClassVar[str]
    #: variable type -> (FMI setter, ctypes element type, conversion of the value)
    _SETTERS: ClassVar[dict[str, tuple[str, type, Any]]]

    def __init__(
        self,
        path: Path,
        md: ModelDescription,
        states: Mapping[str, str],
        inputs: Mapping[str, str],
        parameters: Mapping[str, Any] | None = None,
        start_values: Mapping[str, Any] | None = None,
        rtol: float = 1e-10,
        atol: float = 1e-12,
        method: str = "dop853",
    ) -> None:
        self.path = Path(path)
        self.rtol, self.atol, self.method = float(rtol), float(atol), method
        self._fmu: Any = None
        self._unzipped: str | None = None
        self._initialized = False
        self._log: list[str] = []
        self._md = md
        mapping = fit_mapping(md, self.path, states, inputs, parameters, start_values)
        self.state_names, self.input_names = mapping.state_names, mapping.input_names
        self._state_vars, self._input_vars, self._settings = mapping.states, mapping.inputs, mapping.settings
        if method not in METHODS:
            raise FMUError(f"Model Exchange method {method!r} is not known; use 'dop853' or 'dopri5'")
        self._open()
        # A first initialization at the FMU's own start values surfaces bad parameters and
        # failing FMI calls now, at load, rather than at the first sample of a run.
        self._x = np.zeros(len(self.state_names))
        self._t = 0.0
        self._initialize(None, 0.0)

    # ---- what each flavour supplies ---------------------------------------------------

    @abstractmethod
    def _instantiate(self) -> None:
        """Create the instance through ``self._fmu``, routing its log messages to :meth:`_record`."""

    @abstractmethod
    def _array_args(self, vr: Any, n: int, values: Any) -> tuple:
        """Arguments of an FMI get/set call on ``n`` value references ``vr`` and buffer ``values``."""

    @abstractmethod
    def _setup_experiment(self, t0: float) -> None:
        """FMI calls before the parameters and start values are set (at start time ``t0`` [s])."""

    @abstractmethod
    def _enter_initialization_mode(self, t0: float) -> None:
        """Enter initialization mode at start time ``t0`` [s]."""

    def _before_initialization_mode(self) -> None:
        """FMI calls once the parameters and start values are set; none by default."""

    def _after_initialization(self) -> None:
        """FMI calls once initialization mode is left; none by default."""

    @abstractmethod
    def _advance(self, dt: float) -> None:
        """Advance the FMU by ``dt`` [s] under the inputs already set, updating ``self._t``."""

    # ---- FMI calls ------------------------------------------------------------------

    def _record(self, message: bytes) -> None:
        """Keep a message the FMU logged; the last ones explain a failing call."""
        self._log.append(message.decode("utf-8", "replace"))

    def _check(self, function: str, status: int) -> None:
        if status > 1:  # OK and Warning go on; Discard, Error, Fatal stop the plant
            names = self.STATUS
            label = names[status] if 0 <= status < len(names) else f"status {status}"
            detail = "; ".join(self._log[-3:])
            raise FMICallError(function, label, detail)

    def _call(self, function: str, *args: Any) -> None:
        """Call the FMI function named ``function`` on ``args`` and check its status."""
        self._check(function, self._c_functions[function](*args))

    def _open(self) -> None:
        md = self._md
        self._unzipped = fmpy.extract(str(self.path))
        identifier = (md.coSimulation if self.interface == "cs" else md.modelExchange).modelIdentifier
        try:
            self._fmu = self._FMPY_CLASS(
                guid=md.guid, unzipDirectory=self._unzipped, modelIdentifier=identifier, instanceName="plant"
            )
        except Exception as exc:  # fmpy raises bare Exceptions when the library is missing or fails to load
            self.close()
            raise FMUError(f"{self.path.name}: the binary cannot be loaded: {exc}") from exc
        try:
            self._instantiate()
        except Exception as exc:
            detail = "; ".join(self._log[-3:])
            self._fmu.component = None
            self.close()
            raise FMICallError(self._INSTANTIATE, "NULL", detail or str(exc)) from exc
        self._c_functions = c_functions(self._fmu)
        self._component = c_void_p(self._fmu.component)
        self._allocate()

    def _allocate(self) -> None:
        """Resolve the per-step calls and their buffers once; flavours add their own."""
        self._set_real, self._get_real = self._c_functions[self._SET_REAL], self._c_functions[self._GET_REAL]
        nx, self._nu = len(self._state_vars), len(self._input_vars)
        vr_x = (c_uint32 * nx)(*(v.valueReference for v in self._state_vars))
        vr_u = (c_uint32 * max(self._nu, 1))(*(v.valueReference for v in self._input_vars))
        x_buf, u_buf = (c_double * nx)(), (c_double * max(self._nu, 1))()
        self._x_view = np.ctypeslib.as_array(x_buf)
        self._u_view = np.ctypeslib.as_array(u_buf)[: self._nu]
        self._get_states_args = self._array_args(vr_x, nx, x_buf)
        self._set_inputs_args = self._array_args(vr_u, self._nu, u_buf)

    def _set(self, var: ScalarVariable, value: Any) -> None:
        function, ctype, convert = self._SETTERS[var.type]
        vr, values = (c_uint32 * 1)(var.valueReference), (ctype * 1)(convert(value))
        self._call(function, *self._array_args(vr, 1, values))

    def _initialize(self, x0: np.ndarray | None, t0: float) -> None:
        c = self._component
        if self._initialized:
            self._call(self._RESET, c)
            self._initialized = False
        self._setup_experiment(t0)
        for var, value in self._settings:
            self._set(var, value)
        if x0 is not None:
            for var, value in zip(self._state_vars, x0):
                self._set(var, value)
        self._before_initialization_mode()
        self._enter_initialization_mode(t0)
        self._call(self._EXIT_INITIALIZATION_MODE, c)
        self._initialized = True
        self._t = float(t0)
        self._after_initialization()
        self._x = self._read_states()

    def _read_states(self) -> np.ndarray:
        self._check(self._GET_REAL, self._get_real(*self._get_states_args))
        x = self._x_view.copy()
        if not all_finite(x):
            raise SimulationError(f"the FMU state became non-finite at t = {self._t:.9g} s: {x.tolist()}")
        return x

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
        self._u_view[:] = u
        if self._nu:
            self._check(self._SET_REAL, self._set_real(*self._set_inputs_args))
        self._advance(dt)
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
