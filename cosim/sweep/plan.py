"""A sweep expanded into runs: stable run ids, the varied values, every run validated first.

Every run's scenario is built in the driver (the base scenario with the run's dotted
overrides, :meth:`Scenario.with_overrides`) before any task starts, so an unknown key or a
value of the wrong shape is refused with the scenario's own message, as ``cosim run --set``
words it. A value written in ``[grid]`` is the user's: if validation refuses it, the sweep
is refused. A value drawn by ``[random]`` is data: a draw validation refuses (say a
negative weight from a normal) becomes a row with status ``invalid`` and the message, and
is not run; only when every draw is refused is the sweep refused.

Run ids are the run's position, zero-padded (``0007``): the same sweep file gives the same
ids and values, which is what ``--resume`` matches.
"""
from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.errors import ConfigError
from cosim.scenario import Scenario, format_override, load_scenario
from cosim.scenario.overrides import override_items
from cosim.sweep.spec import SweepSpec


@dataclass(frozen=True)
class PlannedRun:
    """One run of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (grid points in file order, each with every random sample).
    run_id : str
        ``index`` zero-padded; the run's log is ``runs/<run_id>.mcap``.
    values : dict of str to value
        The varied dotted keys and this run's values (plain TOML data).
    overrides : tuple of (str, value)
        Everything applied to the shipped or given scenario, as ``load_scenario`` takes it
        (the execution's duration, then ``values``; files absolute).
    invalid : str
        Why validation refused this run's drawn values; ``""`` for a run to make.
    """

    index: int
    run_id: str
    values: Mapping[str, Any]
    overrides: tuple[tuple[str, Any], ...]
    invalid: str = ""

    def command(self, source: str) -> str:
        """The ``cosim run`` command that makes this run alone (as three zenoh processes)."""
        settings = " ".join(f"--set '{format_override(k, v)}'" for k, v in self.overrides)
        return f"cosim run {source} {settings}".rstrip()


@dataclass(frozen=True, eq=False)
class Plan:
    """A validated sweep.

    Attributes
    ----------
    spec : SweepSpec
    base : Scenario
        The scenario every run starts from (the execution's duration applied).
    runs : tuple of PlannedRun
    """

    spec: SweepSpec
    base: Scenario
    runs: tuple[PlannedRun, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        """The varied dotted keys, grid first, in file order."""
        random = tuple(self.spec.random.keys) if self.spec.random is not None else ()
        return (*self.spec.grid, *random)


def make_plan(spec: SweepSpec) -> Plan:
    """Expand ``spec`` into its runs and validate each.

    Raises
    ------
    ConfigError
        The base scenario, a grid value or every random draw of a key is refused by the
        scenario's validation; a key is both in ``[grid]`` and ``[random]``.
    """
    base_overrides = {"run.duration": spec.execution.duration} if spec.execution.duration is not None else {}
    base = load_scenario(spec.scenario, base_overrides)
    random = spec.random
    both = sorted(set(spec.grid) & set(random.keys if random is not None else {}))
    if both:
        raise ConfigError(f"{both[0]!r} is both in [grid] and in [random]; vary each key in one table")
    points = [dict(zip(spec.grid, values)) for values in itertools.product(*spec.grid.values())]
    draws: list[dict[str, Any]] = [{}]
    if random is not None:
        for point in points:  # a grid point alone (with every draw, each run is checked below)
            _check(base, point, "[grid]")
        rng = np.random.default_rng(random.seed)
        columns = {key: dist.draw(rng, random.samples) for key, dist in random.keys.items()}
        draws = [{key: columns[key][i] for key in columns} for i in range(random.samples)]
    combos = [{**point, **draw} for point in points for draw in draws]
    width = max(4, len(str(len(combos) - 1)))
    runs = []
    for index, values in enumerate(combos):
        invalid = ""
        try:
            scenario = base.with_overrides(values)
            overrides = scenario.overrides
        except ConfigError as exc:
            if random is None:
                raise ConfigError(f"[grid] {_values(values)}: {exc}") from None
            invalid, overrides = str(exc), base.overrides + override_items(values)
        runs.append(PlannedRun(index, f"{index:0{width}d}", values, overrides, invalid))
    if random is not None and all(run.invalid for run in runs):
        raise ConfigError(f"[random]: every draw is refused by the scenario, e.g. {_values(runs[0].values)}: "
                          f"{runs[0].invalid}")
    return Plan(spec, base, tuple(runs))


def _check(base: Scenario, values: Mapping[str, Any], table: str) -> None:
    try:
        base.with_overrides(values)
    except ConfigError as exc:
        raise ConfigError(f"{table} {_values(values)}: {exc}") from None


def _values(values: Mapping[str, Any]) -> str:
    return ", ".join(format_override(k, v) for k, v in values.items()) or "(no values)"


def runs_to_make(plan: Plan, done: Sequence[str]) -> list[PlannedRun]:
    """The valid runs of ``plan`` whose ids are not in ``done``, in order."""
    finished = set(done)
    return [run for run in plan.runs if not run.invalid and run.run_id not in finished]
