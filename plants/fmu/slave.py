"""One FMU of a system: its Real variables by name, stepped by a master.

A :class:`FMUSlave` is what libcosim calls a slave: an FMI 2.0 or FMI 3.0 Co-Simulation
instance, or an FMI 2.0 Model Exchange one integrated here, whose Real inputs and outputs
are set and read by name, in bulk, on buffers allocated once (one ``SetReal`` before a
step, one ``GetReal`` after it). It shares the instantiation, initialization, stepping (the
integrator and event handling of Model Exchange included) and status checks of the
single-FMU plants (:mod:`plants.fmu.fmi2_cs`, :mod:`plants.fmu.fmi3_cs`,
:mod:`plants.fmu.fmi2_me`); what it does not share is the mapping onto a controller's states
and inputs, which a system makes at its own level.
"""
from __future__ import annotations

from collections.abc import Mapping
from ctypes import c_double, c_uint32
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.model_description import ModelDescription

from plants.fmu.base import FMUPlant
from plants.fmu.description import REAL_TYPES, read_fmu
from plants.fmu.fmi2_cs import FMI2CoSimulationPlant
from plants.fmu.fmi2_me import FMI2ModelExchangePlant
from plants.fmu.fmi3_cs import FMI3CoSimulationPlant


class FMUSlave:
    """An FMU whose Real inputs and outputs are ports; open one with :func:`open_slave`.

    Attributes
    ----------
    path : Path
        The ``.fmu`` file.
    input_names, output_names : tuple of str
        The FMU's Real inputs and outputs, in modelDescription order.
    inputs, outputs : numpy.ndarray
        The value of each input to set at the next step, shape (len(input_names),), and of
        each output as read after the last initialization or step, shape (len(output_names),):
        views of the FMI buffers (write ``inputs`` in place; do not keep ``outputs``).
    variables : dict of str to ScalarVariable
        Every variable of the FMU by name (what parameters and start values may name).
    """

    def __init__(self, path: Path, md: ModelDescription, rtol: float = 1e-10, interface: str = "cs") -> None:
        self.path = Path(path)
        self.variables = {v.name: v for v in md.modelVariables}
        real = [v for v in md.modelVariables if v.type in REAL_TYPES]
        self.input_names = tuple(v.name for v in real if v.causality == "input")
        self.output_names = tuple(v.name for v in real if v.causality == "output")
        flavour = {("2.0", "cs"): _FMI2Instance, ("3.0", "cs"): _FMI3Instance,
                   ("2.0", "me"): _FMI2ModelExchangeInstance}[md.fmiVersion, interface]
        self._instance = instance = flavour(self.path, md, rtol)
        instance.before_initialization_mode = self._set_inputs
        n_in, n_out = len(self.input_names), len(self.output_names)
        vr_in = (c_uint32 * max(n_in, 1))(*(self.variables[n].valueReference for n in self.input_names))
        vr_out = (c_uint32 * max(n_out, 1))(*(self.variables[n].valueReference for n in self.output_names))
        in_buf, out_buf = (c_double * max(n_in, 1))(), (c_double * max(n_out, 1))()
        self.inputs = np.ctypeslib.as_array(in_buf)[:n_in]
        self.outputs = np.ctypeslib.as_array(out_buf)[:n_out]
        self._set_args = instance._array_args(vr_in, n_in, in_buf)
        self._get_args = instance._array_args(vr_out, n_out, out_buf)
        self._n_in = n_in
        for k, name in enumerate(self.input_names):
            start = self.variables[name].start
            self.inputs[k] = float(start) if start is not None else 0.0

    def initialize(self, t0: float, settings: Mapping[str, Any]) -> None:
        """Reset the FMU if it ran, set ``settings`` (variable name -> value) and the inputs, initialize at ``t0`` [s].

        The outputs are read at the end, so :attr:`outputs` holds their values at ``t0``.
        """
        instance = self._instance
        instance._settings = tuple((self.variables[name], value) for name, value in settings.items())
        instance._initialize(None, float(t0))
        self._read_outputs()

    def do_step(self, t: float, dt: float) -> None:
        """Set :attr:`inputs`, advance from ``t`` over ``dt`` [s], read :attr:`outputs`."""
        instance = self._instance
        instance._t = t
        self._set_inputs()
        instance._advance(dt)
        self._read_outputs()

    def refresh(self) -> None:
        """Set :attr:`inputs` and read :attr:`outputs` without a step (an output that feeds through follows)."""
        self._set_inputs()
        self._read_outputs()

    def _set_inputs(self) -> None:
        if self._n_in:
            instance = self._instance
            instance._check(instance._SET_REAL, instance._set_real(*self._set_args))

    def _read_outputs(self) -> None:
        instance = self._instance
        instance._check(instance._GET_REAL, instance._get_real(*self._get_args))

    def close(self) -> None:
        """Terminate and free the instance; idempotent."""
        self._instance.close()

    def __enter__(self) -> FMUSlave:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_slave(path: str | Path, rtol: float = 1e-10, interface: str = "cs") -> FMUSlave:
    """Check the FMU at ``path`` and instantiate it as a :class:`FMUSlave` through ``interface``.

    Parameters
    ----------
    path : str or Path
        An FMI 2.0 or FMI 3.0 ``.fmu`` offering Co-Simulation, or an FMI 2.0 one offering Model Exchange.
    rtol : float
        Tolerance passed to the FMU (and, in Model Exchange, the integrator's relative tolerance).
    interface : {"cs", "me"}
    """
    path = Path(path)
    return FMUSlave(path, read_fmu(path, interface), rtol, interface)


class _Instance(FMUPlant):
    """The single-FMU plant's FMI life without its mapping: no states; the slave's inputs set before initialization."""

    def __init__(self, path: Path, md: ModelDescription, rtol: float) -> None:
        # the integrator's settings (Model Exchange) as a single-FMU plant's defaults (plants.spec.PlantSpec)
        self.path, self.rtol, self.atol, self.method = path, float(rtol), 1e-12, "dop853"
        self._fmu, self._unzipped, self._initialized, self._log, self._md = None, None, False, [], md
        self._state_vars, self._input_vars, self._settings = (), (), ()
        self._t = 0.0
        self.before_initialization_mode: Any = None
        self._open()

    def _before_initialization_mode(self) -> None:
        if self.before_initialization_mode is not None:
            self.before_initialization_mode()


class _FMI2Instance(_Instance, FMI2CoSimulationPlant):
    """An FMI 2.0 Co-Simulation instance of a slave."""


class _FMI3Instance(_Instance, FMI3CoSimulationPlant):
    """An FMI 3.0 Co-Simulation instance of a slave."""


class _FMI2ModelExchangeInstance(_Instance, FMI2ModelExchangePlant):
    """An FMI 2.0 Model Exchange instance of a slave, integrated from step to step."""
