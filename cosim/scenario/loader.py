"""The scenario: one TOML file describing a whole run, validated once, before any process starts.

A scenario names the plant, the controller's model, weights, horizon, bounds, penalties and
references, the run (initial state, duration, mode), the zenoh transport and the log::

    description = "..."          # optional, free text
    [plant]                      # the simulated process (plants.spec); default: the controller's model
    [controller]                 # model, params, Ts, horizon_steps | horizon, Q, R, P, x_ref, u_ref,
                                 # u_min, u_max
    [[controller.penalty]]       # soft state constraints C(x) <= 0, any number
    [controller.solver]          # controller.options.SolverOptions, by name
    [run]                        # x0, duration [s], mode = "lockstep" | "realtime"
    [transport]                  # listen / connect endpoints, timeout_s, [transport.tls], [transport.auth]
    [log]                        # dir, path, chunk_size [bytes] | chunk_duration [s]

Every key is checked: an unknown one is reported with the closest known key; every shape,
range and expression is checked here, so a run never starts on a bad file. Relative paths
(model files, FMUs, certificates) resolve against the scenario file's folder; the log
folder resolves against the working directory of the run.

The shipped scenarios (``cosim/scenarios/*.toml``) load by name, e.g. ``"paper_literal"``.
"""
from __future__ import annotations

import dataclasses
import difflib
import inspect
import ipaddress
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import ProblemError
from controller.options import OPTION_NAMES, SolverOptions
from controller.problem import GaussianPenalty, OptimalControlProblem, QuadraticPenalty
from cosim.errors import ConfigError
from cosim.scenario.expressions import StateExpression, TimeVector, state_expression, time_vector
from plants.errors import ModelError, PlantConfigError

#: The scenario ``load_scenario(None)`` loads: the paper's example.
DEFAULT_SCENARIO = "paper"
MODES = ("lockstep", "realtime")
PENALTY_KINDS = ("gaussian", "quadratic")
U_REF_WORDS = ("feedforward", "zero")
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic")

_TOP_KEYS = ("description", "plant", "controller", "run", "transport", "log")
_CONTROLLER_KEYS = (
    "model", "params", "Ts", "horizon_steps", "horizon", "Q", "R", "P",
    "x_ref", "u_ref", "u_min", "u_max", "penalty", "solver",
)  # fmt: skip
_PENALTY_KEYS = {
    "gaussian": ("kind", "name", "constraint", "a", "b"),
    "quadratic": ("kind", "name", "constraint", "weight", "margin"),
}
_RUN_KEYS = ("x0", "duration", "mode")
_TRANSPORT_KEYS = ("listen", "connect", "timeout_s", "tls", "auth")
_TLS_KEYS = ("root_ca", "cert", "key", "mtls")
_AUTH_KEYS = ("user", "password_file", "dictionary_file")
_LOG_KEYS = ("dir", "path", "chunk_size", "chunk_duration")
_ENDPOINT = re.compile(r"^(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})$")
_MODULE = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


# --- the frozen result ------------------------------------------------------------------


@dataclass(frozen=True)
class ModelRef:
    """The controller's model as named in the scenario.

    Parameters
    ----------
    ref : str
        ``"package.module:Class"`` or ``"path/to/file.py:Class"`` (a file path made absolute).
    params : dict
        Keyword arguments of the class.
    """

    ref: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TLSConfig:
    """TLS on the zenoh links (``tls/`` or ``quic/`` endpoints).

    Parameters
    ----------
    root_ca : Path
        Certificate of the authority that signed the peers' certificates.
    cert, key : Path or None
        This node's certificate and private key (needed to listen, and for mTLS).
    mtls : bool
        Also require a client certificate from connecting peers (mutual TLS).
    """

    root_ca: Path
    cert: Path | None = None
    key: Path | None = None
    mtls: bool = False


@dataclass(frozen=True)
class AuthConfig:
    """zenoh user/password authentication.

    Parameters
    ----------
    user : str or None
        The user name this node presents.
    password_file : Path or None
        A file holding this node's password (one line); kept out of the scenario text.
    dictionary_file : Path or None
        ``user:password`` lines accepted from connecting peers.
    """

    user: str | None = None
    password_file: Path | None = None
    dictionary_file: Path | None = None


@dataclass(frozen=True)
class TransportConfig:
    """How the nodes reach each other over zenoh.

    Parameters
    ----------
    listen : tuple of str
        Endpoints like ``"tcp/127.0.0.1:7447"``; empty lets ``cosim run`` pick free loopback
        ports (nothing listens beyond 127.0.0.1 by default).
    connect : tuple of str
        Endpoints of peers to connect to.
    timeout_s : float
        Every wait on the wire (start barrier, a sample, a control) gives up after this [s].
    tls : TLSConfig or None
    auth : AuthConfig or None
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    timeout_s: float = 10.0
    tls: TLSConfig | None = None
    auth: AuthConfig | None = None


@dataclass(frozen=True)
class LogConfig:
    """Where and how the MCAP log is written.

    Parameters
    ----------
    dir : Path
        Folder of ``<run-id>.mcap`` files, relative to the working directory of the run.
    path : Path or None
        An explicit file instead (``--log PATH``).
    chunk_size : int or None
        MCAP chunk size [bytes]; a writer killed mid-run loses at most one chunk.
    chunk_duration : float or None
        Or close a chunk every this much simulated time [s]; exactly one of the two is set.
    """

    dir: Path = Path("logs")
    path: Path | None = None
    chunk_size: int | None = None
    chunk_duration: float | None = 0.1


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario, everything a run needs, resolved.

    Attributes
    ----------
    name : str
        The file's stem (``"paper"``), used in logs and summaries.
    source_text : str
        The TOML text as given (stored in the log's metadata).
    base_dir : Path
        Folder relative paths were resolved against.
    description : str
    controller_model : ModelRef
        How the controller's model was named (for the log and for other processes).
    problem : OptimalControlProblem
        The controller's problem: model, weights, references, bounds, penalties, Ts, n.
    solver : SolverOptions
    plant : plants.spec.PlantSpec or dict
        The plant; a plain (path-resolved) mapping until ``plants.spec`` is available.
    x0 : ndarray, shape (nx,)
        Initial state.
    duration : float
        Simulated time [s].
    mode : {"lockstep", "realtime"}
    transport : TransportConfig
    log : LogConfig
    """

    name: str
    source_text: str
    base_dir: Path
    description: str
    controller_model: ModelRef
    problem: OptimalControlProblem
    solver: SolverOptions
    plant: Any
    x0: np.ndarray
    duration: float
    mode: str
    transport: TransportConfig
    log: LogConfig

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in order."""
        return tuple(self.problem.model.state_names)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the inputs, in order."""
        return tuple(self.problem.model.input_names)

    @property
    def Ts(self) -> float:
        """Sampling period [s]."""
        return self.problem.Ts

    @property
    def Tp(self) -> float:
        """Prediction horizon [s]."""
        return self.problem.Tp

    def with_overrides(
        self,
        duration: float | None = None,
        plant: str | Mapping[str, Any] | None = None,
        mode: str | None = None,
        log_path: str | Path | None = None,
    ) -> Scenario:
        """A copy with command-line overrides applied and validated.

        Parameters
        ----------
        duration : float, optional
            Simulated time [s], > 0.
        plant : str or mapping, optional
            ``"fmu:<path>"`` / ``"python:<module:Class>"`` or a ``[plant]`` table; relative
            paths resolve against the current directory (they come from a command line).
        mode : {"lockstep", "realtime"}, optional
        log_path : str or Path, optional
            The MCAP file to write.
        """
        changes: dict[str, Any] = {}
        if duration is not None:
            changes["duration"] = _duration(duration, "--duration")
        if mode is not None:
            changes["mode"] = _mode(mode, "--mode")
        if plant is not None:
            changes["plant"] = _plant(plant, Path.cwd(), self.controller_model, "--plant", base=self.plant)
        if log_path is not None:
            if not isinstance(log_path, (str, Path)) or not str(log_path):
                raise ConfigError(f"--log must be a file path, got {log_path!r}")
            changes["log"] = dataclasses.replace(self.log, path=Path(log_path))
        return dataclasses.replace(self, **changes)

    def resolved(self) -> dict[str, Any]:
        """Every value as used, defaults included, as JSON-able data.

        The sections mirror the TOML file (paths absolute, infinities as ``"inf"``), so the
        result read back as a scenario gives the same scenario; ``name``, ``state_names``,
        ``input_names`` and ``Tp`` are added for readers of the log.
        """
        p = self.problem
        controller: dict[str, Any] = {
            "model": self.controller_model.ref,
            "params": dict(self.controller_model.params),
            "Ts": p.Ts,
            "horizon_steps": p.horizon_steps,
            "Q": p.Q.tolist(),
            "R": p.R.tolist(),
            "P": p.P.tolist(),
            "x_ref": _reference_out(p.x_ref),
            "u_ref": "zero" if p.u_ref is None else p.u_ref if isinstance(p.u_ref, str) else _reference_out(p.u_ref),
            "u_min": [_number_out(v) for v in p.u_min],
            "u_max": [_number_out(v) for v in p.u_max],
            "penalty": [_penalty_out(k) for k in p.penalties],
            "solver": dataclasses.asdict(self.solver),
        }
        t = self.transport
        transport: dict[str, Any] = {"listen": list(t.listen), "connect": list(t.connect), "timeout_s": t.timeout_s}
        if t.tls is not None:
            transport["tls"] = _paths_out(dataclasses.asdict(t.tls))
        if t.auth is not None:
            transport["auth"] = _paths_out(dataclasses.asdict(t.auth))
        log = _paths_out(dataclasses.asdict(self.log))
        return _json({
            "name": self.name,
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "Tp": p.Tp,
            "description": self.description,
            "plant": _plant_out(self.plant),
            "controller": controller,
            "run": {"x0": self.x0.tolist(), "duration": self.duration, "mode": self.mode},
            "transport": transport,
            "log": log,
        })


# --- loading -----------------------------------------------------------------------------


def shipped_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped with the package (``cosim/scenarios/*.toml``)."""
    folder = resources.files("cosim.scenario") / "shipped"
    return tuple(sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str, Path or None
        A TOML file; or the name of a shipped scenario (``"paper_literal"``); ``None`` is
        the paper's example (``"paper"``).

    Raises
    ------
    ConfigError
        The file is missing or unreadable, not TOML, or any value is invalid; the message
        names the key and what to do.
    """
    if path is None:
        path = DEFAULT_SCENARIO
    if not isinstance(path, (str, Path)):
        raise ConfigError(f"a scenario is a TOML file path or a shipped name, got {path!r}")
    file = Path(path)
    if not file.exists() and isinstance(path, str) and _MODULE.match(path) and path in shipped_scenarios():
        file = Path(str(resources.files("cosim.scenario") / "shipped" / f"{path}.toml"))
    if not file.is_file():
        shipped = ", ".join(shipped_scenarios())
        raise ConfigError(f"scenario file {str(path)!r} does not exist; give a TOML file or one of: {shipped}")
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read scenario {str(file)!r}: {exc}") from exc
    return parse_scenario(text, base_dir=file.resolve().parent, name=file.stem)


def parse_scenario(text: str, *, base_dir: Path, name: str) -> Scenario:
    """Validate a scenario given as TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    base_dir : Path
        Folder that relative paths in it resolve against.
    name : str
        The scenario's name (a file's stem).

    Raises
    ------
    ConfigError
        One message naming the first problem found and how to fix it.
    """
    if not isinstance(text, str):
        raise ConfigError(f"scenario {name!r}: expected TOML text, got {type(text).__name__}")
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario {name!r} is not valid TOML: {exc}") from exc
    except (RecursionError, ValueError) as exc:
        raise ConfigError(f"scenario {name!r} is not valid TOML ({type(exc).__name__})") from exc
    return scenario_from_mapping(document, base_dir=Path(base_dir), name=name, source_text=text)


def scenario_from_mapping(
    document: Mapping[str, Any], *, base_dir: Path, name: str, source_text: str = ""
) -> Scenario:
    """Validate a scenario already parsed into nested mappings (e.g. :meth:`Scenario.resolved`).

    Keys added by :meth:`Scenario.resolved` for readers (``name``, ``state_names``,
    ``input_names``, ``Tp``) are accepted and ignored.
    """
    doc = _table(document, "the scenario", "the top level")
    readers = {"name", "state_names", "input_names", "Tp"} if "state_names" in doc else set()
    _check_keys({k: v for k, v in doc.items() if k not in readers}, _TOP_KEYS, "the top level")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"'description' at the top level must be a string, got {_kind(description)}")
    controller = _table(doc.get("controller"), "[controller]", "the top level", required=True)
    model_ref, model = _controller_model(controller, base_dir)
    problem = _problem(controller, model)
    solver = _solver(controller.get("solver", {}))
    run = _table(doc.get("run"), "[run]", "the top level", required=True)
    _check_keys(run, _RUN_KEYS, "[run]")
    x0 = _vector(_require(run, "x0", "[run]"), len(problem.model.state_names), "x0", "[run]", problem.model.state_names)
    _check_model(problem.model, x0, "[controller]", model_ref.ref)
    for expr in _expressions(problem):
        _trial(expr, x0, problem)
    return Scenario(
        name=name,
        source_text=source_text,
        base_dir=base_dir,
        description=description,
        controller_model=model_ref,
        problem=problem,
        solver=solver,
        plant=_plant(doc.get("plant"), base_dir, model_ref, "[plant]"),
        x0=x0,
        duration=_duration(_require(run, "duration", "[run]"), "[run] duration"),
        mode=_mode(run.get("mode", "lockstep"), "[run] mode"),
        transport=_transport(doc.get("transport", {}), base_dir),
        log=_log(doc.get("log", {})),
    )


# --- sections ----------------------------------------------------------------------------


def _controller_model(controller: dict[str, Any], base_dir: Path) -> tuple[ModelRef, Any]:
    _check_keys(controller, _CONTROLLER_KEYS, "[controller]")
    ref = _require(controller, "model", "[controller]")
    params = _table(controller.get("params", {}), "[controller] params", "[controller]")
    _require_finite(params, "[controller] params")
    ref = _model_ref(ref, base_dir, "[controller] model")
    return ModelRef(ref, dict(params)), _load_model(ref, params, "[controller]")


def _problem(controller: dict[str, Any], model: Any) -> OptimalControlProblem:
    names, inputs = tuple(model.state_names), tuple(model.input_names)
    nx, nu = len(names), len(inputs)
    Ts = _positive(_require(controller, "Ts", "[controller]"), "[controller] Ts", "seconds, e.g. Ts = 0.001")
    steps = _horizon(controller, Ts)
    weights = {
        key: _weight(_require(controller, key, "[controller]"), n, key, labels)
        for key, n, labels in (("Q", nx, names), ("R", nu, inputs), ("P", nx, names))
    }
    x_ref = _reference(_require(controller, "x_ref", "[controller]"), nx, "x_ref", names)
    u_ref_value = controller.get("u_ref", "zero")
    if isinstance(u_ref_value, str):
        if u_ref_value not in U_REF_WORDS:
            hint = _did_you_mean(u_ref_value, U_REF_WORDS)
            raise ConfigError(
                f"[controller] u_ref = {u_ref_value!r} is not one of {U_REF_WORDS}{hint}; "
                f"or give a list of {nu} expressions of t"
            )
        u_ref: Any = None if u_ref_value == "zero" else u_ref_value
    else:
        u_ref = _reference(u_ref_value, nu, "u_ref", inputs)
    bounds = {
        key: None if key not in controller else _vector(controller[key], nu, key, "[controller]", inputs, infinite=True)
        for key in ("u_min", "u_max")
    }
    penalties_value = controller.get("penalty", [])
    if not isinstance(penalties_value, list) or not all(isinstance(p, dict) for p in penalties_value):
        raise ConfigError("[controller] penalty must be [[controller.penalty]] tables (one per constraint)")
    penalties = tuple(_penalty(p, i, names) for i, p in enumerate(penalties_value))
    try:
        return OptimalControlProblem(
            model=model, Ts=Ts, horizon_steps=steps, x_ref=x_ref, u_ref=u_ref, penalties=penalties,
            **weights, **bounds,
        )  # fmt: skip
    except ProblemError as exc:
        raise ConfigError(f"[controller] {exc}") from exc
    except (ValueError, TypeError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"[controller] cannot build the problem: {exc}") from exc


def _horizon(controller: dict[str, Any], Ts: float) -> int:
    if "horizon_steps" in controller and "horizon" in controller:
        raise ConfigError("[controller] give either horizon_steps (an integer) or horizon (seconds), not both")
    if "horizon_steps" in controller:
        steps = controller["horizon_steps"]
        if not _is_int(steps) or steps < 1:
            raise ConfigError(f"[controller] horizon_steps must be an integer >= 1, got {_kind(steps)}")
        return steps
    if "horizon" not in controller:
        raise ConfigError("[controller] is missing horizon_steps (Tp = horizon_steps * Ts), e.g. horizon_steps = 10")
    Tp = _positive(controller["horizon"], "[controller] horizon", "seconds, e.g. horizon = 0.01")
    steps_float = Tp / Ts
    steps = round(steps_float)
    if steps < 1 or abs(steps_float - steps) > 1e-9 * max(1.0, steps_float):
        near = sorted({max(1, math.floor(steps_float)), max(1, math.ceil(steps_float))})
        fix = " or ".join(f"horizon = {n * Ts:.12g}" for n in near)
        raise ConfigError(
            f"[controller] horizon = {Tp:g} s is not a multiple of Ts = {Ts:g} s ({steps_float:.6g} steps); "
            f"use {fix}, or horizon_steps"
        )
    return steps


def _weight(value: Any, n: int, key: str, labels: Sequence[str]) -> np.ndarray:
    expected = f"({n},) (the diagonal, one per {', '.join(labels)}) or ({n}, {n})"
    if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
        rows = [_numbers(row, f"[controller] {key}[{i}]") for i, row in enumerate(value)]
        if len(rows) != n or any(len(r) != n for r in rows):
            shape = (len(rows), len(rows[0])) if len({len(r) for r in rows}) == 1 else "ragged rows"
            raise ConfigError(f"[controller] {key} must have shape {expected}, got {shape}")
        return np.array(rows, dtype=float)
    if isinstance(value, list):
        entries = _numbers(value, f"[controller] {key}")
        if len(entries) != n:
            raise ConfigError(f"[controller] {key} must have shape {expected}, got ({len(entries)},)")
        return np.array(entries, dtype=float)
    raise ConfigError(f"[controller] {key} must be a list of shape {expected}, got {_kind(value)}")


def _reference(value: Any, n: int, key: str, labels: Sequence[str]) -> TimeVector | np.ndarray:
    """A reference as expressions of t; constants become an array (nothing to differentiate)."""
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} entries" if isinstance(value, list) else _kind(value)
        raise ConfigError(
            f"[controller] {key} must be a list of {n} expressions of t (one per {', '.join(labels)}), got {got}"
        )
    texts = []
    for i, item in enumerate(value):
        if _is_number(item):
            texts.append(repr(float(item)))
        elif isinstance(item, str):
            texts.append(item)
        else:
            raise ConfigError(f"[controller] {key}[{i}] must be a number or an expression of t, got {_kind(item)}")
    vector = time_vector(texts, context=f"[controller] {key}")
    if all(not e.names_used for e in vector.expressions):
        return _finite_array([float(v) for v in vector(0.0)], key)
    return vector


def _finite_array(values: list[float], key: str) -> np.ndarray:
    array = np.array(values, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"[controller] {key} must be finite, got {array.tolist()}")
    return array


def _penalty(table: dict[str, Any], index: int, names: Sequence[str]) -> GaussianPenalty | QuadraticPenalty:
    where = f"[[controller.penalty]] number {index + 1}"
    kind = _require(table, "kind", where)
    if kind not in PENALTY_KINDS:
        raise ConfigError(f"{where}: kind = {kind!r} must be one of {PENALTY_KINDS}{_did_you_mean(kind, PENALTY_KINDS)}")
    _check_keys(table, _PENALTY_KEYS[kind], f"{where} (kind = {kind!r})")
    name = table.get("name", f"C{index + 1}")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}: name must be a non-empty string, got {_kind(name)}")
    text = _require(table, "constraint", where)
    if not isinstance(text, str):
        raise ConfigError(f"{where}: constraint must be an expression of the state (C(x) <= 0 is allowed), got {_kind(text)}")
    constraint = state_expression(text, names, context=f"{where} constraint")
    if kind == "gaussian":
        a = _positive(_require(table, "a", where), f"{where} a", "cost units per second, e.g. a = 5e5")
        b = _positive(_require(table, "b", where), f"{where} b", "1 / C-units^2, e.g. b = 10")
        return GaussianPenalty(constraint, a, b, name)
    weight = _positive(_require(table, "weight", where), f"{where} weight", "cost units, e.g. weight = 1e5")
    margin = table.get("margin", 0.0)
    if not _is_number(margin) or not math.isfinite(margin) or margin < 0:
        raise ConfigError(f"{where} margin must be a number >= 0 [C-units], got {_kind(margin)}")
    return QuadraticPenalty(constraint, weight, float(margin), name)


def _solver(value: Any) -> SolverOptions:
    table = _table(value, "[controller.solver]", "[controller]")
    _check_keys(table, OPTION_NAMES, "[controller.solver]")
    _require_finite(table, "[controller.solver]")
    try:
        return SolverOptions(**table)
    except ProblemError as exc:
        raise ConfigError(f"[controller.solver] {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[controller.solver] invalid option value: {exc}") from exc


def _expressions(problem: OptimalControlProblem) -> list[Any]:
    found: list[Any] = [r for r in (problem.x_ref, problem.u_ref) if isinstance(r, TimeVector)]
    found += [p.constraint for p in problem.penalties if isinstance(p.constraint, StateExpression)]
    return found


def _trial(expr: TimeVector | StateExpression, x0: np.ndarray, problem: OptimalControlProblem) -> None:
    """Evaluate once, so that e.g. log(t) at t = 0 is reported now and not mid-run."""
    at = "t = 0" if isinstance(expr, TimeVector) else f"x0 = {x0.tolist()}"
    try:
        with np.errstate(all="raise"):
            values = np.asarray(expr(0.0) if isinstance(expr, TimeVector) else expr(x0), dtype=float)
    except (ArithmeticError, ValueError, TypeError) as exc:
        raise ConfigError(f"{_describe(expr)} cannot be evaluated at {at}: {exc}") from exc
    if not np.all(np.isfinite(values)):
        raise ConfigError(f"{_describe(expr)} is not finite at {at}: {values.tolist()}")


def _describe(expr: TimeVector | StateExpression) -> str:
    if isinstance(expr, TimeVector):
        return f"{expr.expressions[0].context.rsplit('[', 1)[0]} = {list(expr.texts)}"
    return f"{expr.expression.context} {expr.text!r}"


def _plant(value: Any, base_dir: Path, model: ModelRef, where: str, base: Any = None) -> Any:
    """The plant spec, paths made absolute; a Python plant of the controller's model if none is given."""
    if value is None:
        value = {"kind": "python", "model": model.ref, "params": dict(model.params), "rtol": 1e-10, "atol": 1e-10}
    if isinstance(value, str):
        kind, sep, rest = value.partition(":")
        if not sep or kind not in ("python", "fmu") or not rest:
            raise ConfigError(f"{where} {value!r} must be like 'fmu:path/to/model.fmu' or 'python:package.module:Class'")
        rest = _plant_paths({"kind": kind, "path": rest, "model": rest}, base_dir)["path" if kind == "fmu" else "model"]
        return _plant_spec(f"{kind}:{rest}", where, base)
    table = _table(value, where, "the top level")
    _require_finite(table, where)
    return _plant_spec(_plant_paths(table, base_dir), where, base)


def _plant_paths(table: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    table = dict(table)
    kind, path, model = table.get("kind"), table.get("path"), table.get("model")
    if kind == "fmu" and isinstance(path, str) and path and not path.startswith("builtin:"):
        table["path"] = str(_path(path, base_dir))
    if kind == "python" and isinstance(model, str) and model.rpartition(":")[0].endswith(".py"):
        file, _, cls = model.rpartition(":")
        table["model"] = f"{_path(file, base_dir)}:{cls}"
    return table


def _plant_spec(value: dict[str, Any] | str, where: str, base: Any) -> Any:
    """plants.spec owns the [plant] schema; without it, the path-resolved table is kept."""
    try:
        from plants.spec import PlantSpec
    except ImportError:
        return value
    try:
        if isinstance(value, str):
            return PlantSpec.from_string(value, base=base if isinstance(base, PlantSpec) else None)
        return PlantSpec.from_mapping(value)
    except PlantConfigError as exc:
        message = str(exc)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from exc


def _plant_out(plant: Any) -> dict[str, Any]:
    if isinstance(plant, Mapping):
        return _json(dict(plant))
    from plants.spec import KEYS

    # Only the keys of the plant's kind, so that the output reads back as a [plant] table.
    return _json({k: v for k, v in dataclasses.asdict(plant).items() if k in KEYS[plant.kind]})


def _transport(value: Any, base_dir: Path) -> TransportConfig:
    table = _table(value, "[transport]", "the top level")
    _check_keys(table, _TRANSPORT_KEYS, "[transport]")
    listen = _endpoints(table.get("listen", []), "listen")
    connect = _endpoints(table.get("connect", []), "connect")
    timeout = _positive(table.get("timeout_s", 10.0), "[transport] timeout_s", "seconds, e.g. timeout_s = 10")
    tls = None
    if "tls" in table:
        t = _table(table["tls"], "[transport.tls]", "[transport]")
        _check_keys(t, _TLS_KEYS, "[transport.tls]")
        files = {k: _existing_file(t[k], base_dir, f"[transport.tls] {k}") for k in ("root_ca", "cert", "key") if k in t}
        if "root_ca" not in files:
            raise ConfigError("[transport.tls] is missing root_ca, the certificate of the authority that signed the peers'")
        if ("cert" in files) != ("key" in files):
            raise ConfigError("[transport.tls] needs both cert and key, or neither")
        mtls = t.get("mtls", False)
        if not isinstance(mtls, bool):
            raise ConfigError(f"[transport.tls] mtls must be true or false, got {_kind(mtls)}")
        if mtls and "cert" not in files:
            raise ConfigError("[transport.tls] mtls = true needs this node's cert and key")
        tls = TLSConfig(mtls=mtls, **files)
    secure = [e for e in listen + connect if e.split("/", 1)[0] in ("tls", "quic")]
    if secure and tls is None:
        raise ConfigError(f"[transport] endpoint {secure[0]!r} needs a [transport.tls] table with root_ca (and cert, key)")
    auth = None
    if "auth" in table:
        a = _table(table["auth"], "[transport.auth]", "[transport]")
        _check_keys(a, _AUTH_KEYS, "[transport.auth]")
        user = a.get("user")
        if user is not None and (not isinstance(user, str) or not user):
            raise ConfigError(f"[transport.auth] user must be a non-empty string, got {_kind(user)}")
        files = {k: _existing_file(a[k], base_dir, f"[transport.auth] {k}") for k in ("password_file", "dictionary_file") if k in a}
        if (user is None) != ("password_file" not in files):
            raise ConfigError("[transport.auth] needs both user and password_file, or neither")
        if user is None and "dictionary_file" not in files:
            raise ConfigError("[transport.auth] is empty; give user and password_file, and/or dictionary_file")
        auth = AuthConfig(user=user, **files)
    return TransportConfig(tuple(listen), tuple(connect), timeout, tls, auth)


def _endpoints(value: Any, key: str) -> list[str]:
    if not isinstance(value, list):
        raise ConfigError(f"[transport] {key} must be a list of endpoints like ['tcp/127.0.0.1:7447'], got {_kind(value)}")
    for i, endpoint in enumerate(value):
        _endpoint(endpoint, f"[transport] {key}[{i}]")
    return list(value)


def _endpoint(endpoint: Any, where: str) -> None:
    example = "write it like 'tcp/127.0.0.1:7447'"
    match = _ENDPOINT.match(endpoint) if isinstance(endpoint, str) else None
    if match is None:
        raise ConfigError(f"{where} = {endpoint!r} is not an endpoint; {example}")
    if match["proto"] not in ENDPOINT_PROTOCOLS:
        raise ConfigError(f"{where} = {endpoint!r}: protocol must be one of {ENDPOINT_PROTOCOLS}; {example}")
    if not 0 <= int(match["port"]) <= 65535:
        raise ConfigError(f"{where} = {endpoint!r}: port must be 0-65535; {example}")
    host = match["host"].strip("[]")
    if host[0].isdigit() or ":" in host:
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ConfigError(f"{where} = {endpoint!r}: {host!r} is not an IP address; {example}") from None


def _log(value: Any) -> LogConfig:
    table = _table(value, "[log]", "the top level")
    _check_keys(table, _LOG_KEYS, "[log]")
    for key in ("dir", "path"):
        if key in table and (not isinstance(table[key], str) or not table[key]):
            raise ConfigError(f"[log] {key} must be a non-empty path string, got {_kind(table[key])}")
    if "chunk_size" in table and "chunk_duration" in table:
        raise ConfigError("[log] give either chunk_size (bytes) or chunk_duration (seconds), not both")
    chunk_size = table.get("chunk_size")
    if chunk_size is not None and (not _is_int(chunk_size) or chunk_size < 1):
        raise ConfigError(f"[log] chunk_size must be an integer number of bytes >= 1, got {_kind(chunk_size)}")
    chunk_duration = None if chunk_size is not None else table.get("chunk_duration", 0.1)
    if chunk_duration is not None:
        chunk_duration = _positive(chunk_duration, "[log] chunk_duration", "seconds of simulated time, e.g. 0.1")
    path = table.get("path")
    return LogConfig(Path(table.get("dir", "logs")), None if path is None else Path(path), chunk_size, chunk_duration)


def _duration(value: Any, where: str) -> float:
    return _positive(value, where, "seconds of simulated time, e.g. duration = 6.283185307179586")


def _mode(value: Any, where: str) -> str:
    if value not in MODES:
        raise ConfigError(f"{where} = {value!r} must be one of {MODES}{_did_you_mean(value, MODES)}")
    return value


# --- the controller's model --------------------------------------------------------------


def _model_ref(ref: Any, base_dir: Path, where: str) -> str:
    """``module:Class`` as is; ``file.py:Class`` with the file made absolute."""
    if not isinstance(ref, str) or ref.count(":") < 1:
        raise ConfigError(f"{where} must be 'package.module:Class' or 'path/to/file.py:Class', got {ref!r}")
    target, _, cls = ref.rpartition(":")
    if not cls.isidentifier():
        raise ConfigError(f"{where} = {ref!r}: {cls!r} is not a class name")
    if target.endswith(".py"):
        return f"{_path(target, base_dir)}:{cls}"
    if not _MODULE.match(target):
        raise ConfigError(f"{where} = {ref!r}: {target!r} is neither a module name nor a .py file")
    return ref


def _load_model(ref: str, params: Mapping[str, Any], where: str) -> Any:
    """Import the class named by ``ref`` (``ref`` already path-resolved) and instantiate it."""
    from plants.loading import accepted_params, load_class

    _, _, name = ref.rpartition(":")
    try:
        cls = load_class(ref)
    except ModelError as exc:
        raise ConfigError(f"{where} model = {ref!r}: {exc}") from exc
    except Exception as exc:  # the user's module failed to import; say so, not where
        raise ConfigError(f"{where} model = {ref!r}: importing it failed: {exc!r}") from exc
    accepted = accepted_params(cls)
    takes_any = any(p.kind is p.VAR_KEYWORD for p in _signature(cls))
    unknown = [k for k in params if k not in accepted]
    if unknown and not takes_any:
        raise ConfigError(
            f"{where} params: {name} takes no parameter {unknown[0]!r}{_did_you_mean(unknown[0], accepted)} "
            f"(accepted: {', '.join(accepted) or 'none'})"
        )
    try:
        model = cls(**params)
    except Exception as exc:  # the user's constructor rejected the params
        raise ConfigError(f"{where} params: {name}(**params) failed: {exc}") from exc
    for attribute in ("state_names", "input_names", "f", "g"):
        if not hasattr(model, attribute):
            raise ConfigError(
                f"{where} model = {ref!r}: a controller model needs state_names, input_names, f(x) and g(x); "
                f"{attribute} is missing"
            )
    names = (model.state_names, model.input_names)
    if not all(isinstance(n, (list, tuple)) and n and all(isinstance(v, str) for v in n) for n in names):
        raise ConfigError(f"{where} model = {ref!r}: state_names and input_names must be non-empty sequences of strings")
    return model


def _signature(cls: type) -> list[inspect.Parameter]:
    try:
        return list(inspect.signature(cls).parameters.values())
    except (TypeError, ValueError):
        return []


def _check_model(model: Any, x0: np.ndarray, where: str, ref: str) -> None:
    """Evaluate f and g once at x0: wrong shapes or params fail here, not in a run."""
    nx, nu = len(model.state_names), len(model.input_names)
    try:
        with np.errstate(all="raise"):
            f = np.asarray(model.f(x0), dtype=float)
            g = np.asarray(model.g(x0), dtype=float)
    except Exception as exc:  # any failure of the user's model code is a config problem
        raise ConfigError(f"{where} model = {ref!r} cannot be evaluated at x0 = {x0.tolist()}: {exc}") from exc
    if f.shape != (nx,) or g.shape != (nx, nu):
        raise ConfigError(
            f"{where} model = {ref!r}: f(x) must have shape ({nx},) and g(x) ({nx}, {nu}), got {f.shape} and {g.shape}"
        )
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))):
        raise ConfigError(f"{where} model = {ref!r}: f(x0) or g(x0) is not finite at x0 = {x0.tolist()}; check params")


# --- small checks ------------------------------------------------------------------------


def _check_keys(table: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    for key in table:
        if key not in allowed:
            lowered = {a.lower(): a for a in allowed}
            close = [lowered[key.lower()]] if key.lower() in lowered else difflib.get_close_matches(key, allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(allowed)}"
            raise ConfigError(f"unknown key {key!r} in {where}{hint}")


def _table(value: Any, what: str, parent: str, *, required: bool = False) -> dict[str, Any]:
    if value is None and required:
        raise ConfigError(f"the scenario is missing the {what} table")
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{what} in {parent} must be a table, got {_kind(value)}")
    return dict(value)


def _require(table: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise ConfigError(f"{where} is missing the key {key!r}")
    return table[key]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _positive(value: Any, where: str, unit: str) -> float:
    if not _is_number(value) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{where} must be a positive number of {unit}; got {_kind(value)}")
    return float(value)


def _require_finite(value: Any, where: str) -> None:
    """No inf or NaN anywhere in a table: no option means anything at infinity."""
    items = value.items() if isinstance(value, Mapping) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        label = f"{where} {key}" if isinstance(key, str) else f"{where}[{key}]"
        if isinstance(item, float) and not math.isfinite(item):
            raise ConfigError(f"{label} must be a finite number, got {item}")
        _require_finite(item, label)


def _numbers(value: list[Any], where: str) -> list[float]:
    for i, item in enumerate(value):
        if not _is_number(item) or not math.isfinite(item):
            raise ConfigError(f"{where}[{i}] must be a finite number, got {_kind(item)}")
    return [float(v) for v in value]


def _vector(value: Any, n: int, key: str, where: str, labels: Sequence[str], *, infinite: bool = False) -> np.ndarray:
    expected = f"a list of {n} numbers (one per {', '.join(labels)})"
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} entries" if isinstance(value, list) else _kind(value)
        raise ConfigError(f"{where} {key} must be {expected}, shape ({n},); got {got}")
    out = []
    for i, item in enumerate(value):
        if infinite and item in ("inf", "+inf", "-inf"):
            item = float(item)
        if not _is_number(item) or math.isnan(item) or (not infinite and not math.isfinite(item)):
            allowed = "a number, 'inf' or '-inf'" if infinite else "a finite number"
            raise ConfigError(f"{where} {key}[{i}] must be {allowed}, got {_kind(item)}")
        out.append(float(item))
    return np.array(out)


def _path(value: Any, base_dir: Path) -> Path:
    path = Path(value).expanduser()
    return path if path.is_absolute() else (base_dir / path).resolve()


def _existing_file(value: Any, base_dir: Path, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where} must be a file path, got {_kind(value)}")
    path = _path(value, base_dir)
    if not path.is_file():
        raise ConfigError(f"{where} = {value!r}: file {str(path)!r} does not exist (relative paths start at the scenario's folder)")
    return path


def _did_you_mean(value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str):
        return ""
    close = difflib.get_close_matches(value, list(choices), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def _kind(value: Any) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


# --- output ------------------------------------------------------------------------------


def _number_out(value: float) -> float | str:
    return value if math.isfinite(value) else ("inf" if value > 0 else "-inf")


def _reference_out(value: Any) -> list[Any]:
    if isinstance(value, TimeVector):
        return list(value.texts)
    return [float(v) for v in np.asarray(value, dtype=float)]


def _penalty_out(penalty: GaussianPenalty | QuadraticPenalty) -> dict[str, Any]:
    text = penalty.constraint.text if isinstance(penalty.constraint, StateExpression) else repr(penalty.constraint)
    if isinstance(penalty, GaussianPenalty):
        return {"kind": "gaussian", "name": penalty.name, "constraint": text, "a": penalty.a, "b": penalty.b}
    return {"kind": "quadratic", "name": penalty.name, "constraint": text, "weight": penalty.weight, "margin": penalty.margin}


def _paths_out(mapping: Mapping[str, Any]) -> dict[str, Any]:
    return {k: str(v) if isinstance(v, Path) else v for k, v in mapping.items() if v is not None}


def _json(value: Any) -> Any:
    """Paths as strings, infinities as 'inf', tuples as lists: data json.dumps accepts."""
    if isinstance(value, Mapping):
        return {str(k): _json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float):
        return _number_out(value) if not math.isnan(value) else "nan"
    if isinstance(value, np.ndarray):
        return _json(value.tolist())
    return value
