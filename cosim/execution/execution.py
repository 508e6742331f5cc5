"""The :class:`Execution`: the clock, the components, their connections and the observers."""
from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Protocol

from cosim.errors import ConfigError
from cosim.execution.algorithm import Algorithm
from cosim.execution.component import Component
from cosim.execution.connection import Connection, pass_values


class Observer(Protocol):
    """Reads an execution after each of its steps (a recorder, a live view, the metrics)."""

    def observe(self, execution: Execution) -> None:
        """Called after initialization and after every step, at ``execution.t_ns``."""


class Execution:
    """Components stepped by an algorithm, values passed along connections, observed.

    Parameters
    ----------
    components : sequence of Component
        Unique names.
    connections : iterable of Connection
        Each input port is the target of at most one connection; lengths must match.
    algorithm : Algorithm
    t0_ns : int
        Start time [ns].
    observers : iterable of Observer

    Raises
    ------
    ConfigError
        An unknown component or port, a length mismatch, an input connected twice, or an
        algorithm that cannot step these components; before anything runs.
    """

    def __init__(self, components: Sequence[Component], connections: Iterable[Connection], algorithm: Algorithm,
                 t0_ns: int = 0, observers: Iterable[Observer] = ()) -> None:
        self.components: dict[str, Component] = {}
        for component in components:
            if component.name in self.components:
                raise ConfigError(f"two components are named {component.name!r}: names must be unique")
            self.components[component.name] = component
        self.connections = tuple(connections)
        self.algorithm = algorithm
        self.t0_ns = self.t_ns = int(t0_ns)
        self.steps = 0
        self.observers = list(observers)
        self._into: dict[str, list[Connection]] = {name: [] for name in self.components}
        self._check_connections()
        algorithm.check(self)
        # Bound once: the master's per-step Python is the loop's cost (no lookups per port per step).
        self.names = tuple(self.components)
        self.passes: dict[str, tuple] = {
            name: tuple((self.components[name].set_input, c.target[1], self.components[c.source[0]].get_output,
                         c.source[1], None if c.factor == 1.0 and c.offset == 0.0 else c.transform)
                        for c in self._into[name])
            for name in self.components
        }
        self._plans: dict[tuple[str, ...], list[tuple[Callable[[int, int], None], tuple]]] = {}

    def plan(self, names: tuple[str, ...]) -> list[tuple[Callable[[int, int], None], tuple]]:
        """``(do_step, passes)`` of the components ``names``, in that order, bound once: ``passes`` are
        the ``(set_input, port, get_output, source port, transform or None)`` of each connected input."""
        plan = self._plans.get(names)
        if plan is None:
            plan = self._plans[names] = [(self.components[name].do_step, self.passes[name]) for name in names]
        return plan

    def _check_connections(self) -> None:
        fed: dict[tuple[str, str], Connection] = {}
        for c in self.connections:
            (src, out), (dst, port) = c.source, c.target
            for name, role in ((src, "source"), (dst, "target")):
                if name not in self.components:
                    raise ConfigError(f"connection {_show(c)}: no component named {name!r} ({role})")
            if out not in self.components[src].outputs:
                raise ConfigError(f"connection {_show(c)}: {src!r} has no output {out!r}")
            if port not in self.components[dst].inputs:
                raise ConfigError(f"connection {_show(c)}: {dst!r} has no input {port!r}")
            if self.components[src].outputs[out] != self.components[dst].inputs[port]:
                raise ConfigError(f"connection {_show(c)}: lengths differ "
                                  f"({self.components[src].outputs[out]} and {self.components[dst].inputs[port]})")
            if c.target in fed:
                raise ConfigError(f"input {dst}.{port} is connected twice: from {_show(fed[c.target])} and {_show(c)}")
            fed[c.target] = c
            self._into[dst].append(c)

    def pass_inputs(self, name: str) -> None:
        """Set every connected input of component ``name`` from its source's current output."""
        pass_values(self.passes[name])

    def initialize(self) -> None:
        """Initialize every component at ``t0_ns``, then let the observers see the start."""
        self.t_ns, self.steps = self.t0_ns, 0
        for component in self.components.values():
            component.initialize(self.t0_ns)
        for observer in self.observers:
            observer.observe(self)

    def step(self) -> int:
        """One base step of the algorithm; returns the new time [ns]."""
        algorithm = self.algorithm
        algorithm.do_step(self, self.t_ns)
        self.steps = steps = self.steps + 1
        self.t_ns = t_ns = self.t0_ns + steps * algorithm.step_ns
        for observer in self.observers:
            observer.observe(self)
        return t_ns

    def simulate_until(self, t_end_ns: int) -> None:
        """Step until ``t_ns >= t_end_ns``."""
        while self.t_ns < t_end_ns:
            self.step()


def _show(c: Connection) -> str:
    return f"{c.source[0]}.{c.source[1]} -> {c.target[0]}.{c.target[1]}"
