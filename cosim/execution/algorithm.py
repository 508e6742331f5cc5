"""Who steps when: :class:`FixedStep` (Jacobi or Gauss-Seidel), libcosim's fixed-step algorithm."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

from cosim.errors import ConfigError
from cosim.execution.connection import pass_values

if TYPE_CHECKING:
    from cosim.execution.execution import Execution


class Algorithm(Protocol):
    """Advances an execution by one base step."""

    step_ns: int

    def check(self, execution: Execution) -> None:
        """Raise :class:`~cosim.errors.ConfigError` if this algorithm cannot step ``execution``."""

    def do_step(self, execution: Execution, t_ns: int) -> None:
        """Step every component due at ``t_ns`` and pass the values its connections carry."""


@dataclass(frozen=True)
class FixedStep:
    """A fixed base step; each component steps every ``multiple[name]`` base steps (default 1).

    Parameters
    ----------
    step_ns : int
        The base communication step [ns], > 0.
    order : {"gauss-seidel", "jacobi"}
        Gauss-Seidel: the components due step one after the other in ``sequence``, each
        with its inputs set from the outputs as they are at that moment (so a component
        later in the sequence sees the new outputs of one earlier). Jacobi: every input is
        set from the outputs as they were at ``t``, then all step (libcosim's algorithm:
        outputs are read right after each step).
    sequence : tuple of str, optional
        The Gauss-Seidel order; default the execution's order of components.
    multiple : Mapping[str, int]
        A component's step as a multiple of ``step_ns`` (a controller sampled at Ts over
        FMUs stepped at Ts / n). A component is due when its step divides the elapsed time.
    """

    step_ns: int
    order: Literal["gauss-seidel", "jacobi"] = "gauss-seidel"
    sequence: tuple[str, ...] | None = None
    multiple: Mapping[str, int] = field(default_factory=dict)

    def check(self, execution: Execution) -> None:
        if not isinstance(self.step_ns, int) or self.step_ns <= 0:
            raise ConfigError(f"the algorithm's step must be a positive number of ns, not {self.step_ns!r}")
        if self.order not in ("gauss-seidel", "jacobi"):
            raise ConfigError(f"unknown algorithm order {self.order!r}: use 'gauss-seidel' or 'jacobi'")
        names = list(execution.components)
        unknown = sorted(set(self.sequence or ()) - set(names)) + sorted(set(self.multiple) - set(names))
        if unknown:
            raise ConfigError(f"the algorithm names components the execution does not have: {', '.join(unknown)}")
        if self.sequence is not None and sorted(self.sequence) != sorted(names):
            raise ConfigError(f"the Gauss-Seidel sequence {list(self.sequence)} must name each of {names} once")
        bad = {name: n for name, n in self.multiple.items() if not isinstance(n, int) or n < 1}
        if bad:
            raise ConfigError(f"step multiples must be positive integers: {bad}")

    def do_step(self, execution: Execution, t_ns: int) -> None:
        step_ns, multiple = self.step_ns, self.multiple
        if not multiple:  # every component every step: the bound plan alone
            plan = execution.plan(self.sequence or execution.names)
            if self.order == "jacobi":
                for _, passes in plan:
                    pass_values(passes)
                for do_step, _ in plan:
                    do_step(t_ns, step_ns)
            else:
                for do_step, passes in plan:
                    pass_values(passes)
                    do_step(t_ns, step_ns)
            return
        elapsed = t_ns - execution.t0_ns
        due = []
        for name in self.sequence or execution.names:
            dt = step_ns * multiple.get(name, 1)
            if elapsed % dt == 0:
                due.append((name, dt))
        if self.order == "jacobi":
            for name, _ in due:
                execution.pass_inputs(name)
            for name, dt in due:
                execution.components[name].do_step(t_ns, dt)
        else:
            for name, dt in due:
                execution.pass_inputs(name)
                execution.components[name].do_step(t_ns, dt)

