"""The sweep file: a base scenario and what varies, declared with pydantic.

::

    scenario = "paper"                      # a shipped name or a scenario file (relative: to this file)
    [grid]                                  # the cartesian product of these values; dotted scenario keys
    "run.x0" = [[40, 40], [30, 45]]
    "controller.P" = [[10, 35], [100, 350]]
    [random]                                # drawn, reproducible from the seed
    samples = 200
    seed = 7
    "run.x0" = { uniform = [[20, 30], [80, 70]] }   # [low, high], scalars or per component
    "controller.R" = { loguniform = [0.1, 10] }
    "plant.params.alpha" = { normal = [0.2, 0.02] }  # [mean, sd]
    "controller.solver.mode" = { choice = ["fast", "feasible"] }
    [execution]
    mode = "inprocess"                      # or "cosim": each run as the three zenoh processes
    duration = 0.3                          # overrides run.duration [s]
    logs = "all"                            # "all" | "failed" | "none": which runs keep their MCAP
    batch = 1                               # runs per Ray task
    retries = 3                             # Ray's max_retries: a run whose worker or node died

With both ``[grid]`` and ``[random]``, every grid point is run with every sample. Whether a
dotted key names a real scenario key, and its values fit, is the scenario's own validation,
run for every run by :mod:`.plan` before anything starts.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cosim.errors import ConfigError
from cosim.scenario.problems import did_you_mean, kind

#: Distribution kinds of ``[random]`` and what each takes.
DISTRIBUTIONS = {
    "uniform": "[low, high] (numbers, or lists of equal length for per-component bounds)",
    "loguniform": "[low, high], both > 0 (uniform in log space)",
    "normal": "[mean, sd] (numbers, or lists of equal length)",
    "choice": "[value, value, ...] (any scenario values, drawn with equal probability)",
}
_TOP_KEYS = ("scenario", "grid", "random", "execution")


class Distribution(BaseModel):
    """One key of ``[random]``: ``{ kind = [...] }``."""

    model_config = ConfigDict(frozen=True)
    kind: str
    args: tuple[Any, ...]

    def draw(self, rng: np.random.Generator, samples: int) -> list[Any]:
        """``samples`` values, as plain TOML data (floats or lists of floats; choices as given)."""
        if self.kind == "choice":
            picks = rng.integers(0, len(self.args), size=samples)
            return [self.args[i] for i in picks]
        a, b = (np.asarray(v, dtype=float) for v in self.args)
        shape = (samples, *a.shape)
        if self.kind == "uniform":
            values = rng.uniform(a, b, size=shape)
        elif self.kind == "loguniform":
            values = np.exp(rng.uniform(np.log(a), np.log(b), size=shape))
        else:
            values = rng.normal(a, b, size=shape)
        return [v.tolist() for v in values]


def _distribution(key: str, value: Any) -> Distribution:
    where = f"[random] {key!r}"
    if not isinstance(value, dict) or len(value) != 1:
        kinds = ", ".join(DISTRIBUTIONS)
        raise ValueError(f"{where} must be a table with one of {kinds}, e.g. {{ uniform = [0, 1] }}; got {value!r}")
    (kind, args), = value.items()
    if kind not in DISTRIBUTIONS:
        raise ValueError(f"{where}: unknown distribution {kind!r}; use one of {', '.join(DISTRIBUTIONS)}")
    if not isinstance(args, list) or not args:
        raise ValueError(f"{where}: {kind} takes {DISTRIBUTIONS[kind]}, got {args!r}")
    if kind != "choice":
        if len(args) != 2:
            raise ValueError(f"{where}: {kind} takes {DISTRIBUTIONS[kind]}, got {len(args)} entries")
        try:
            a, b = (np.asarray(v, dtype=float) for v in args)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {kind} takes {DISTRIBUTIONS[kind]}, got {args!r}") from None
        if a.shape != b.shape or a.ndim > 1 or not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError(f"{where}: {kind} takes {DISTRIBUTIONS[kind]}, got {args!r}")
        if kind in ("uniform", "loguniform") and not (a <= b).all():
            raise ValueError(f"{where}: {kind} needs low <= high, got {args!r}")
        if kind == "loguniform" and not (a > 0).all():
            raise ValueError(f"{where}: loguniform needs low > 0, got {args!r}")
        if kind == "normal" and not (b >= 0).all():
            raise ValueError(f"{where}: normal needs sd >= 0, got {args!r}")
    return Distribution(kind=kind, args=tuple(args))


class RandomTable(BaseModel):
    """``[random]``: ``samples``, ``seed`` and one distribution per dotted key."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    samples: Annotated[int, Field(ge=1)]
    seed: int
    keys: dict[str, Distribution]

    @model_validator(mode="before")
    @classmethod
    def _split(cls, value: Any) -> Any:
        if not isinstance(value, dict):
            return value
        fixed = {k: value[k] for k in ("samples", "seed") if k in value}
        for key, entry in value.items():
            if key not in fixed and "." not in key and not isinstance(entry, dict):
                raise ValueError(f"unknown key {key!r} in [random]{did_you_mean(key, ('samples', 'seed'))} "
                                 "(keys: samples, seed, and dotted scenario keys with a distribution)")
        keys = {k: _distribution(k, v) for k, v in value.items() if k not in ("samples", "seed")}
        if not keys:
            raise ValueError("[random] names no key to draw; add e.g. \"run.x0\" = { uniform = [[20, 30], [80, 70]] }")
        return {**fixed, "keys": keys}


class Execution(BaseModel):
    """``[execution]``: how each run is made and what is kept."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    mode: Literal["inprocess", "cosim"] = "inprocess"
    duration: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    logs: Literal["all", "failed", "none"] = "all"
    batch: Annotated[int, Field(ge=1)] = 1
    retries: Annotated[int, Field(ge=0)] = 3


class SweepSpec(BaseModel):
    """A validated sweep file.

    Attributes
    ----------
    scenario : str
        A shipped scenario's name or a scenario file (absolute once loaded from a file).
    grid : dict of str to list
        Dotted key -> the values of the cartesian product, in file order.
    random : RandomTable or None
    execution : Execution
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    scenario: str
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    random: RandomTable | None = None
    execution: Execution = Field(default_factory=Execution)

    @model_validator(mode="after")
    def _varies_something(self) -> SweepSpec:
        if not self.grid and self.random is None:
            raise ValueError("the sweep varies nothing: add a [grid] or a [random] table")
        return self


def problems(error: ValidationError) -> list[str]:
    """Every problem of a sweep file's validation, one line each."""
    lines = []
    for e in error.errors(include_url=False):
        loc = [str(part) for part in e["loc"] if part != "keys"]
        table = f"[{loc[0]}]" if loc and loc[0] in ("grid", "random", "execution") else "the top level"
        key = " ".join(repr(p) for p in (loc[1:] if table != "the top level" else loc))
        message = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            known = {"the top level": _TOP_KEYS, "[execution]": tuple(Execution.model_fields)}.get(table, ())
            lines.append(f"unknown key {loc[-1]!r} in {table} of the sweep file{did_you_mean(loc[-1], known)} "
                         f"(keys: {', '.join(known)})")
        elif e["type"] == "missing":
            lines.append(f"the sweep file is missing {key} at {table}")
        elif e["type"] == "list_type" and table == "[grid]":
            lines.append(f"[grid] {key} must be a list of the values to run, got {kind(e.get('input'))}")
        elif e["type"] == "string_type" and loc == ["scenario"]:
            lines.append(f"'scenario' must be a shipped scenario's name or a scenario file, got {kind(e.get('input'))}")
        elif message.startswith(("[", "the sweep", "unknown key")):
            lines.append(message)
        else:
            lines.append(f"{table} {key}: {message}")
    return lines


def parse_sweep(text: str, base_dir: Path) -> SweepSpec:
    """The sweep file given as TOML text; a scenario path in it resolves against ``base_dir``.

    Raises
    ------
    ConfigError
        Not TOML, or a structural problem (one line each).
    """
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"the sweep file is not valid TOML: {exc}") from exc
    if isinstance(document.get("grid"), dict):
        empty = [k for k, v in document["grid"].items() if isinstance(v, list) and not v]
        if empty:
            raise ConfigError(f"[grid] {empty[0]!r} is empty; give it at least one value (an empty grid runs nothing)")
    try:
        spec = SweepSpec.model_validate(document)
    except ValidationError as exc:
        raise ConfigError("\n".join(problems(exc))) from None
    file = Path(spec.scenario).expanduser()
    if not file.is_absolute() and (base_dir / file).is_file():
        spec = spec.model_copy(update={"scenario": str((base_dir / file).resolve())})
    return spec


def load_sweep(path: str | Path) -> tuple[SweepSpec, str]:
    """The sweep file at ``path`` and its text as given.

    Raises
    ------
    ConfigError
        Missing, unreadable, not TOML, or a structural problem.
    """
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read the sweep file {str(path)!r}: {exc}; give a TOML file like the README's") from exc
    return parse_sweep(text, file.resolve().parent), text
