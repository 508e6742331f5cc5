"""One FMU of a system as a component of the master: a port per Real input and output, length 1."""
from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.execution import Execution

if TYPE_CHECKING:  # fmpy loads with the first FMU, not with the scenario's plant opener
    from plants.fmu.slave import FMUSlave

NS_PER_S = 1_000_000_000


class FMUComponent:
    """An :class:`~plants.fmu.slave.FMUSlave` behind the :class:`~cosim.execution.Component` protocol.

    Outputs are read right after each step (and after initialization) and held, as libcosim
    does: :meth:`get_output` returns the value of the last step, not one recomputed from
    inputs set since.

    Parameters
    ----------
    name : str
        The component's name in the system.
    slave : FMUSlave
    settings : mapping of str to number
        Variable -> value (parameters, start values) set before each initialization;
        :attr:`settings` may be changed between initializations.
    """

    def __init__(self, name: str, slave: FMUSlave, settings: Mapping[str, Any]) -> None:
        self.name, self.slave = name, slave
        self.settings = dict(settings)
        self.inputs = {port: 1 for port in slave.input_names}
        self.outputs = {port: 1 for port in slave.output_names}
        self._input_index = {port: k for k, port in enumerate(slave.input_names)}
        self._output_slices = {port: slice(k, k + 1) for k, port in enumerate(slave.output_names)}
        self._input_starts = slave.inputs.copy()

    def initialize(self, t0_ns: int) -> None:
        """Re-initialize at ``t0_ns`` [ns] with the inputs at their start values and :attr:`settings` set."""
        self.slave.inputs[:] = self._input_starts
        self.slave.initialize(t0_ns / NS_PER_S, self.settings)

    def set_input(self, port: str, value: np.ndarray) -> None:
        """Set input ``port`` to ``value``, shape (1,); the FMU receives it at the next step."""
        self.slave.inputs[self._input_index[port]] = value[0]

    def get_output(self, port: str) -> np.ndarray:
        """Output ``port`` after the last step, shape (1,) (a view: the caller does not keep it)."""
        return self.slave.outputs[self._output_slices[port]]

    def refresh(self) -> None:
        """Pass the inputs as set to the FMU and re-read its outputs, without a step."""
        self.slave.refresh()

    def do_step(self, t_ns: int, dt_ns: int) -> None:
        """Advance the FMU from ``t_ns`` over ``dt_ns`` [ns] (as seconds t_ns / 1e9, as libcosim converts them)."""
        self.slave.do_step(t_ns / NS_PER_S, dt_ns / NS_PER_S)

    def close(self) -> None:
        """Free the FMU; idempotent."""
        self.slave.close()


def initialize_system(execution: Execution) -> None:
    """Initialize ``execution``'s FMUs, then pass the values along its connections as libcosim does.

    libcosim's fixed-step algorithm, once every FMU is initialized, passes every connection
    once per component (so a value reaches the end of any chain of outputs that feed through
    from inputs) and lets each FMU recompute its outputs; a system whose outputs at ``t0``
    depend on its inputs then starts from the same outputs as under libcosim.
    """
    execution.initialize()
    for _ in execution.components:
        for name in execution.components:
            execution.pass_inputs(name)
        for component in execution.components.values():
            component.refresh()
