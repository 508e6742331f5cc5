"""A plant made of several FMUs: an SSP system stepped by the master, seen by the controller by name.

The controller's states and inputs map onto system-level names: a connector of the system
itself (an output fed by a component's output, an input feeding components' inputs), or
``component.variable``. ``reset(x0)`` sets the start values of the FMU variables behind the
states and initializes every FMU; ``step(u, Ts)`` sets the inputs, then runs the system's
:class:`~cosim.execution.Execution` (:class:`~cosim.execution.FixedStep`, Jacobi or
Gauss-Seidel) for ``Ts / step`` communication steps.
"""
from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import ConfigError
from cosim.execution import Connection, Execution, FixedStep
from cosim.execution.loops import algebraic_loop
from cosim.system.build import system_path
from cosim.system.component import NS_PER_S, FMUComponent, initialize_system
from cosim.system.ssp import SystemDescription, read_system, unpack
from plants.base import PlantBase
from plants.errors import SimulationError

ALGORITHMS = ("jacobi", "gauss-seidel")


@dataclass(frozen=True)
class Port:
    """A component's variable behind a system-level name: ``system = factor * variable + offset``."""

    component: str
    variable: str
    factor: float = 1.0
    offset: float = 0.0


def to_ns(seconds: float, what: str) -> int:
    """``seconds`` as an integer number of ns, refused unless a whole, positive number of ns."""
    ns = round(seconds * NS_PER_S)
    if ns <= 0 or abs(ns - seconds * NS_PER_S) > 1e-6 * max(1.0, abs(seconds * NS_PER_S)):
        raise ConfigError(f"{what} = {seconds!r} s is not a positive whole number of nanoseconds")
    return ns


def check_step(step: float, Ts: float) -> None:
    """Refuse a communication ``step`` [s] that does not divide the sampling period ``Ts`` [s]."""
    step_ns, ts_ns = to_ns(step, "step"), to_ns(Ts, "Ts")
    if ts_ns % step_ns:
        raise ConfigError(f"the system's step {step!r} s does not divide Ts = {Ts!r} s ({ts_ns / step_ns:.6g} steps); "
                          f"choose a step of Ts / n, e.g. {Ts / max(1, round(ts_ns / step_ns))!r}")


def readable(d: SystemDescription) -> list[str]:
    """The names a state of ``d`` can map to: the system's outputs, then every component's Real output."""
    system = [n for n, c in d.connectors.items() if c.kind == "output"]
    return system + [f"{n}.{v}" for n, c in d.components.items() for v, var in c.variables.items()
                     if var.causality == "output" and var.type in ("Real", "Float64")]


def split(d: SystemDescription, dotted: str, role: str) -> tuple[str, str]:
    """``"component.variable"`` of ``d`` as (component, variable), refused unless the component is one of ``d``."""
    component, _, variable = dotted.partition(".")
    if not variable or component not in d.components:
        raise ConfigError(f"{role} {dotted!r} names no component of the system; use 'component.variable' with a "
                          f"component among {', '.join(d.components)}")
    return component, variable


def state_port(d: SystemDescription, name: str, target: str) -> Port:
    """The component output behind state ``name`` mapped to ``target`` (a system output or ``component.variable``)."""
    if target in d.connectors and d.connectors[target].kind == "output":
        feeding = [c for c in d.connections if c.end == (None, target)]
        if not feeding:
            raise ConfigError(f"state {name!r} maps to the system output {target!r}, which no connection feeds")
        c = feeding[0]
        if c.factor == 0.0:
            raise ConfigError(f"state {name!r}: the connection {c} has factor 0, so reset(x0) cannot set it")
        port = Port(c.start[0], c.start[1], c.factor, c.offset)
    elif "." in target and target.partition(".")[0] in d.components:
        port = Port(*split(d, target, f"state {name!r} maps to"))
    else:
        raise ConfigError(f"state {name!r} maps to {target!r}, which is not a system output or component.variable; "
                          f"readable: {', '.join(readable(d))}. Map it in [plant] states")
    var = d.components[port.component].variables.get(port.variable)
    if var is None or var.causality != "output" or var.type not in ("Real", "Float64"):
        raise ConfigError(f"state {name!r} maps to {port.component}.{port.variable}, which is not a Real output; "
                          f"readable: {', '.join(readable(d))}")
    return port


def signal_ports(d: SystemDescription, states: list[Port]) -> list[Port]:
    """Every component's Real output that is behind no state, in the SSD's order: what a run of
    the system logs beside its states (``signals``), so each component's outputs are all seen."""
    behind = {(p.component, p.variable) for p in states}
    return [Port(n, v) for n, c in d.components.items() for v, var in c.variables.items()
            if var.causality == "output" and var.type in ("Real", "Float64") and (n, v) not in behind]


class SystemPlant(PlantBase):
    """A :class:`plants.base.Plant` made of the FMUs of an SSP system; open one with :func:`open_system_plant`.

    Parameters
    ----------
    description : SystemDescription
        The system, read and checked by :func:`cosim.system.ssp.read_system`.
    states : mapping of str to str
        Controller state name -> system-level name, in state order.
    inputs : mapping of str to str
        Controller input name -> system-level name, in input order.
    step : float
        Communication step [s]; every ``step(u, dt)`` is a whole number of them.
    algorithm : {"jacobi", "gauss-seidel"}
        Jacobi: every input set from the outputs of the last step, then all FMUs step
        (libcosim's fixed-step algorithm). Gauss-Seidel: the FMUs step in the SSD's order,
        each seeing the outputs of those before it in the same step.
    parameters : mapping of str to number, optional
        ``component.variable`` -> value, over the SSD's parameter bindings.
    rtol : float
        Tolerance passed to every FMU.
    workdir : TemporaryDirectory, optional
        Where the archive was unpacked; removed on :meth:`close`.

    Attributes
    ----------
    signal_names : tuple of str
        ``component.variable`` of each of :attr:`signals` (:func:`signal_ports`).
    """

    def __init__(self, description: SystemDescription, states: Mapping[str, str], inputs: Mapping[str, str],
                 step: float, algorithm: str = "jacobi", parameters: Mapping[str, Any] | None = None,
                 rtol: float = 1e-10, workdir: tempfile.TemporaryDirectory | None = None) -> None:
        self._workdir = workdir
        self._components: dict[str, FMUComponent] = {}
        self.description = description
        if algorithm not in ALGORITHMS:
            raise ConfigError(f"algorithm {algorithm!r} is not known; use 'jacobi' or 'gauss-seidel'")
        self.step_ns = to_ns(step, "step")
        if not states:
            raise ConfigError(f"the system plant maps no states; map each controller state to one of "
                              f"{', '.join(readable(self.description))}")
        self.state_names, self.input_names = tuple(states), tuple(inputs)
        self._states = [state_port(description, name, target) for name, target in states.items()]
        self._inputs = [self._input_ports(name, target) for name, target in inputs.items()]
        self._signals = signal_ports(description, self._states)
        self.signal_names = tuple(f"{p.component}.{p.variable}" for p in self._signals)
        settings = {name: dict(c.parameters) for name, c in description.components.items()}
        for dotted, value in (parameters or {}).items():
            component, variable = split(self.description, dotted, "parameter")
            if variable not in description.components[component].variables:
                raise ConfigError(f"parameter {dotted!r}: {variable!r} is not a variable of component {component!r}")
            settings[component][variable] = value
        connections = [Connection(c.start, c.end, c.factor, c.offset) for c in description.connections
                       if c.start[0] is not None and c.end[0] is not None]
        if algorithm == "gauss-seidel":
            loop = algebraic_loop({n: c.feedthrough for n, c in description.components.items()}, connections)
            if loop:
                raise ConfigError(f"{description.source.name}: an algebraic loop that no Gauss-Seidel order breaks: "
                                  f"{' -> '.join(loop)}; every component on it feeds its input straight through. Put "
                                  "a component with a state on the loop, or use algorithm = \"jacobi\"")
        from plants.fmu.slave import open_slave

        try:
            for name, c in description.components.items():
                self._components[name] = FMUComponent(name, open_slave(c.fmu, rtol, c.interface), settings[name])
            self.execution = Execution(list(self._components.values()), connections,
                                       FixedStep(self.step_ns, "gauss-seidel" if algorithm == "gauss-seidel" else "jacobi"))
            self._x = np.zeros(len(self._states))
            self.reset(None)
        except BaseException:
            self.close()
            raise

    # ---- mapping ------------------------------------------------------------------

    def _settable(self) -> list[str]:
        d = self.description
        fed = {c.end for c in d.connections}
        system = [n for n, c in d.connectors.items() if c.kind == "input"]
        return system + [f"{n}.{v}" for n, c in d.components.items() for v, var in c.variables.items()
                         if var.causality == "input" and (n, v) not in fed]

    def _settable_start(self, port: Port) -> bool:
        var = self.description.components[port.component].variables[port.variable]
        return var.start is not None and var.initial in ("exact", "approx", None)

    def _input_ports(self, name: str, target: str) -> list[Port]:
        d = self.description
        if target in d.connectors and d.connectors[target].kind == "input":
            ports = [Port(c.end[0], c.end[1], c.factor, c.offset) for c in d.connections if c.start == (None, target)]
            if not ports:
                raise ConfigError(f"input {name!r} maps to the system input {target!r}, which feeds no component")
            return ports
        if "." in target and target.partition(".")[0] in d.components and target in self._settable():
            return [Port(*split(self.description, target, f"input {name!r} maps to"))]
        raise ConfigError(f"input {name!r} maps to {target!r}, which is not a system input or an unconnected "
                          f"component input; settable: {', '.join(self._settable())}. Map it in [plant] inputs")

    # ---- Plant interface ------------------------------------------------------------

    @property
    def t(self) -> float:
        """Current time [s]."""
        return self.execution.t_ns / NS_PER_S

    def reset(self, x0: np.ndarray | None, t0: float = 0.0) -> np.ndarray:
        """Initialize every FMU, the states' variables at ``x0`` (nx,), at time ``t0`` [s]; return the state (nx,).

        A state the FMU computes (an output without a settable start, e.g. a gain's) cannot
        be set: its entry of ``x0`` must be the value the system starts from. ``x0 = None``
        starts every state at the system's own start values.
        """
        x = None if x0 is None else np.array(x0, dtype=float).reshape(-1)
        if x is not None:
            if x.shape != (len(self._states),):
                raise SimulationError(f"x0 has {x.size} entries, the plant has {len(self._states)} states {self.state_names}")
            if not np.all(np.isfinite(x)):
                raise SimulationError(f"x0 = {x.tolist()} is not finite")
            for port, value in zip(self._states, x):
                if self._settable_start(port):
                    self._components[port.component].settings[port.variable] = (value - port.offset) / port.factor
        self.execution.t0_ns = round(t0 * NS_PER_S)
        initialize_system(self.execution)
        state = self._read()
        if x is not None:
            for k, port in enumerate(self._states):
                if not self._settable_start(port) and abs(state[k] - x[k]) > 1e-9 * max(1.0, abs(x[k])):
                    raise SimulationError(f"state {self.state_names[k]!r} is {port.component}.{port.variable}, which "
                                          f"the FMU computes: the system starts at {float(state[k])!r}, x0 asks {float(x[k])!r}")
        return state

    def step(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Hold ``u`` (nu,) over ``dt`` [s], a whole number of communication steps; return the state (nx,)."""
        dt_ns = round(dt * NS_PER_S)
        if dt_ns <= 0 or dt_ns % self.step_ns:
            raise SimulationError(f"dt = {dt!r} s is not a whole number of the system's steps of {self.step_ns / NS_PER_S!r} s")
        for ports, value in zip(self._inputs, u):
            for p in ports:
                self._components[p.component].set_input(p.variable, np.array([p.factor * value + p.offset]))
        self.execution.simulate_until(self.execution.t_ns + dt_ns)
        return self._read()

    @property
    def signals(self) -> np.ndarray:
        """The components' outputs behind no state (:attr:`signal_names`) now, shape (nsignals,)."""
        return np.array([self._components[p.component].get_output(p.variable)[0] for p in self._signals])

    def _read(self) -> np.ndarray:
        for k, p in enumerate(self._states):
            self._x[k] = p.factor * self._components[p.component].get_output(p.variable)[0] + p.offset
        if not np.all(np.isfinite(self._x)):
            raise SimulationError(f"the system's state became non-finite at t = {self.t:.9g} s: {self._x.tolist()}")
        return self._x.copy()

    def close(self) -> None:
        """Free every FMU and remove the unpacked archive; idempotent."""
        components, self._components = self._components, {}
        for component in components.values():
            component.close()
        workdir, self._workdir = self._workdir, None
        if workdir is not None:
            with contextlib.suppress(OSError):
                workdir.cleanup()


def open_system_plant(path: str | Path, states: Mapping[str, str] | None = None, inputs: Mapping[str, str] | None = None,
                      step: float | None = None, algorithm: str = "jacobi", parameters: Mapping[str, Any] | None = None,
                      rtol: float = 1e-10) -> SystemPlant:
    """Read, check and open the SSP system at ``path`` (an ``.ssp`` archive or a folder with SystemStructure.ssd).

    Parameters
    ----------
    path : str or Path
    states, inputs : mapping of str to str, optional
        Controller name -> system-level name (see :class:`SystemPlant`); by default the
        system's own output and input connectors under their names.
    step : float
        Communication step [s].
    algorithm, parameters, rtol
        See :class:`SystemPlant`.
    """
    if step is None:
        raise ConfigError("a system plant needs its communication step: step = <seconds>, dividing Ts")
    workdir = tempfile.TemporaryDirectory(prefix="cosim-ssp-")
    try:
        description = read_system(unpack(path, workdir.name), path)
        states = states or {n: n for n, c in description.connectors.items() if c.kind == "output"}
        inputs = inputs if inputs is not None else {n: n for n, c in description.connectors.items() if c.kind == "input"}
        return SystemPlant(description, states, inputs, step, algorithm, parameters, rtol, workdir)
    except BaseException:
        workdir.cleanup()
        raise


def signal_names(path: str | Path, states: Mapping[str, str]) -> tuple[str, ...]:
    """The :attr:`SystemPlant.signal_names` of the system at ``path`` with ``states`` mapped as
    given (see :func:`state_sources`), read from its SSD (no FMU instantiated)."""
    with tempfile.TemporaryDirectory(prefix="cosim-ssp-") as workdir:
        where = system_path(str(path))
        description = read_system(unpack(where, workdir), where)
        ports = [state_port(description, name, target) for name, target in states.items()]
        return tuple(f"{p.component}.{p.variable}" for p in signal_ports(description, ports))


def state_sources(path: str | Path, states: Mapping[str, str]) -> dict[str, Port]:
    """The component output behind each state of a system plant, read from its SSD (no FMU instantiated).

    Parameters
    ----------
    path : str or Path
        The ``[plant] path`` (``builtin:<name>``, an ``.ssp`` archive or a folder).
    states : mapping of str to str
        Controller state name -> system-level name, as the resolved ``[plant] states``.

    Returns
    -------
    dict of str to Port
        State name -> its component, variable and the connection's ``factor`` and ``offset``
        (``state = factor * variable + offset``), in state order.
    """
    with tempfile.TemporaryDirectory(prefix="cosim-ssp-") as workdir:
        where = system_path(str(path))
        description = read_system(unpack(where, workdir), where)
        return {name: state_port(description, name, target) for name, target in states.items()}
