"""From a structurally valid document to a :class:`Scenario`: the checks that need the model.

Here, in one place, and only once :mod:`.schema` has found the structure valid: the
controller's model is loaded (through :mod:`plants.loading`, the one model loader) and
checked; every dimensioned value is checked against its state and input names; the
expressions are compiled against them and evaluated once at ``x0`` and ``t = 0``; the
weights, bounds and penalties go through
:class:`controller.problem.OptimalControlProblem`; files are found against the scenario's
folder; the plant's spec is checked by :class:`plants.spec.PlantSpec`. The first problem
raises a :class:`~cosim.errors.ConfigError` naming its key, as a file would be fixed.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.budget import time_budget
from controller.derivation import symbolic_model
from controller.errors import ProblemError
from controller.estimator import EKFSpec, covariance
from controller.keepout import Choice, KeepOut, choose, solver_settings
from controller.problem import BarrierPenalty, GaussianPenalty, OptimalControlProblem, Penalty, QuadraticPenalty
from cosim.errors import ConfigError
from cosim.scenario import schema
from cosim.scenario.expressions import StateExpression, TimeVector, state_expression, time_vector
from cosim.scenario.paths import FILE_KEYS, absolute, resolve
from cosim.scenario.problems import kind
from cosim.scenario.scenario import (
    AuthConfig,
    ConstraintConfig,
    LogConfig,
    ModelRef,
    Scenario,
    TLSConfig,
    TransportConfig,
)
from plants.errors import FMUError, ModelError, PlantConfigError
from plants.loading import construct, load_class
from plants.python_model import model_names
from plants.spec import BUILTIN_MAPPINGS, BUILTIN_PREFIX, PlantSpec
from plants.uncertainty import Disturbance, Measurement, Uncertainty

#: What the controller needs of its model (controller.problem.ControlAffineModel).
CONTROLLER_MODEL_ATTRIBUTES = ("state_names", "input_names", "f", "g")


def build_scenario(
    doc: schema.Document,
    *,
    base_dir: Path,
    name: str,
    source: str,
    source_text: str,
    overrides: tuple[tuple[str, Any], ...],
    document: Mapping[str, Any],
) -> Scenario:
    """The scenario ``doc`` describes.

    Parameters
    ----------
    doc : schema.Document
        The validated structure.
    base_dir : Path
        Folder that relative files resolve against.
    name, source, source_text, overrides, document
        Where the scenario came from, stored as given (see :class:`Scenario`).
    """
    c = doc.controller
    ref = absolute(FILE_KEYS[("controller", "model")], c.model, base_dir)
    model = _controller_model(ref, c.params)
    problem = _problem(c, model)
    names = problem.model.state_names
    x0 = _vector(doc.run.x0, len(names), "x0", "[run]", names)
    _evaluate_model(model, x0, ref)
    keepouts = [_keepout(table, i, names) for i, table in enumerate(c.constraint)]
    for expression in _expressions(problem) + [k.constraint for k in keepouts]:
        _trial(expression, x0)
    constraints = _keep_out(problem, c.constraint, keepouts, *_run_as_written(document, x0, doc.run.duration))
    problem = dataclasses.replace(problem, penalties=problem.penalties + tuple(
        k.choice.penalty(keepout.constraint) for k, keepout in zip(constraints, keepouts)))
    model_ref = ModelRef(ref, dict(c.params))
    plant = _plant(doc.plant, model_ref, base_dir, tuple(names), tuple(problem.model.input_names), problem.Ts)
    uncertainty = _uncertainty(doc.plant, plant, tuple(names), tuple(problem.model.input_names))
    estimator = _estimator(c.estimator, uncertainty.measurement, x0, tuple(names))
    return Scenario(
        description=doc.description,
        controller_model=model_ref,
        problem=problem,
        solver=_solver(c.solver, constraints, doc.run.mode, problem.Ts),
        constraints=constraints,
        plant=plant,
        x0=x0,
        duration=doc.run.duration,
        mode=doc.run.mode,
        transport=_transport(doc.transport, base_dir),
        log=_log(doc.log),
        name=name,
        source_text=source_text,
        base_dir=base_dir,
        source=source,
        overrides=overrides,
        document=document,
        uncertainty=uncertainty,
        estimator=estimator,
    )


# --- the controller's model ----------------------------------------------------------------


def _controller_model(ref: str, params: Mapping[str, Any]) -> Any:
    """Load and build the controller's model (``ref`` already absolute), checked for what the controller needs."""
    try:
        cls = load_class(ref)
    except ModelError as exc:
        raise ConfigError(f"[controller] model = {ref!r}: {exc}") from exc
    try:
        model = construct(cls, params)
    except ModelError as exc:
        raise ConfigError(f"[controller] params: {exc}") from exc
    missing = [a for a in CONTROLLER_MODEL_ATTRIBUTES if not hasattr(model, a)]
    if missing:
        raise ConfigError(
            f"[controller] model = {ref!r}: a controller model needs state_names, input_names, f(x) and g(x); "
            f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} missing"
        )
    try:
        model_names(model)
    except ModelError as exc:
        raise ConfigError(f"[controller] model = {ref!r}: {exc}") from exc
    return model


def _evaluate_model(model: Any, x0: np.ndarray, ref: str) -> None:
    """Evaluate f and g once at x0: wrong shapes or params fail here, not in a run."""
    nx, nu = len(model.state_names), len(model.input_names)
    try:
        with np.errstate(all="raise"):
            f = np.asarray(model.f(x0), dtype=float)
            g = np.asarray(model.g(x0), dtype=float)
    except Exception as exc:  # any failure of the user's model code is a config problem
        raise ConfigError(f"[controller] model = {ref!r} cannot be evaluated at x0 = {x0.tolist()}: {exc}") from exc
    if f.shape != (nx,) or g.shape != (nx, nu):
        raise ConfigError(
            f"[controller] model = {ref!r}: f(x) must have shape ({nx},) and g(x) ({nx}, {nu}), "
            f"got {f.shape} and {g.shape}"
        )
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))):
        raise ConfigError(f"[controller] model = {ref!r}: f(x0) or g(x0) is not finite at x0 = {x0.tolist()}; check params")
    # The controller derives its equations from f and g on CasADi symbols: a model that works on
    # numbers only (`if x[0] > 0:`) would pass above and fail in the controller's process, mid-start.
    try:
        symbolic_model(model, nx, nu, name="the controller model")
    except ProblemError as exc:  # controller.errors.ModelError
        raise ConfigError(f"[controller] model = {ref!r}: {exc}") from exc


# --- the problem: dimensions, expressions, weights ----------------------------------------


def _problem(c: schema.ControllerTable, model: Any) -> OptimalControlProblem:
    names, inputs = tuple(model.state_names), tuple(model.input_names)
    nx, nu = len(names), len(inputs)
    weights = {key: _weight(getattr(c, key), n, key, labels) for key, n, labels in
               (("Q", nx, names), ("R", nu, inputs), ("P", nx, names))}  # fmt: skip
    x_ref = _reference(c.x_ref, nx, "x_ref", names)
    u_ref: Any = None if c.u_ref == "zero" else c.u_ref if isinstance(c.u_ref, str) else _reference(c.u_ref, nu, "u_ref", inputs)
    bounds = {key: None if getattr(c, key) is None else _vector(getattr(c, key), nu, key, "[controller]", inputs)
              for key in ("u_min", "u_max")}  # fmt: skip
    penalties = tuple(_penalty(p, i, names) for i, p in enumerate(c.penalty))
    try:
        return OptimalControlProblem(
            model=model, Ts=c.Ts, horizon_steps=c.horizon_steps, x_ref=x_ref, u_ref=u_ref, penalties=penalties,
            **weights, **bounds,
        )  # fmt: skip
    except ProblemError as exc:
        raise ConfigError(f"[controller] {exc}") from exc
    except (ValueError, TypeError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"[controller] cannot build the problem: {exc}") from exc


def _weight(value: Any, n: int, key: str, labels: Sequence[str]) -> np.ndarray:
    expected = f"({n},) (the diagonal, one per {', '.join(labels)}) or ({n}, {n})"
    if not isinstance(value, list):
        raise ConfigError(f"[controller] {key} must be a list of shape {expected}, got {kind(value)}")
    if value and all(isinstance(row, list) for row in value):
        if len(value) != n or any(len(row) != n for row in value):
            shape = (len(value), len(value[0])) if len({len(row) for row in value}) == 1 else "ragged rows"
            raise ConfigError(f"[controller] {key} must have shape {expected}, got {shape}")
    elif len(value) != n:
        raise ConfigError(f"[controller] {key} must have shape {expected}, got ({len(value)},)")
    return np.array(value, dtype=float)


def _vector(value: Any, n: int, key: str, where: str, labels: Sequence[str]) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} entries" if isinstance(value, list) else kind(value)
        raise ConfigError(
            f"{where} {key} must be a list of {n} numbers (one per {', '.join(labels)}), shape ({n},); got {got}"
        )
    return np.array(value, dtype=float)


def _reference(value: Any, n: int, key: str, labels: Sequence[str]) -> TimeVector | np.ndarray:
    """A reference as expressions of t; constants become an array (nothing to differentiate)."""
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} entries" if isinstance(value, list) else kind(value)
        raise ConfigError(
            f"[controller] {key} must be a list of {n} expressions of t (one per {', '.join(labels)}), got {got}"
        )
    texts = [item if isinstance(item, str) else repr(float(item)) for item in value]
    vector = time_vector(texts, context=f"[controller] {key}")
    if all(not e.names_used for e in vector.expressions):
        array = np.array([float(v) for v in vector(0.0)], dtype=float)
        if not np.all(np.isfinite(array)):
            raise ConfigError(f"[controller] {key} must be finite, got {array.tolist()}")
        return array
    return vector


def _penalty(
    table: schema.GaussianPenaltyTable | schema.QuadraticPenaltyTable | schema.BarrierPenaltyTable, index: int,
    names: Sequence[str],
) -> Penalty:
    where = f"[[controller.penalty]] number {index + 1}"
    constraint = state_expression(table.constraint, names, context=f"{where} constraint")
    name = table.name or f"C{index + 1}"
    if isinstance(table, schema.GaussianPenaltyTable):
        return GaussianPenalty(constraint, table.a, table.b, name)
    if isinstance(table, schema.BarrierPenaltyTable):
        try:
            return BarrierPenalty(constraint, table.mu, table.delta, table.cutoff, name)
        except ProblemError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    return QuadraticPenalty(constraint, table.weight, table.margin, name)


def _keepout(table: schema.ConstraintTable, index: int, names: Sequence[str]) -> KeepOut:
    where = f"[[controller.constraint]] number {index + 1}"
    expression = state_expression(table.expr, names, context=f"{where} expr")
    try:
        return KeepOut(expression, table.name or f"K{index + 1}", table.formulation)
    except ProblemError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _keep_out(problem: OptimalControlProblem, tables: Sequence[schema.ConstraintTable], keepouts: Sequence[KeepOut],
              x0: np.ndarray, duration: float) -> tuple[ConstraintConfig, ...]:
    """Each keep-out constraint with its penalty: the ``chosen`` table where given, else the rule's choice."""
    try:
        chosen = choose(problem, tuple(keepouts), x0, duration) if any(t.chosen is None for t in tables) else ()
    except ProblemError as exc:
        raise ConfigError(f"[[controller.constraint]] {exc}") from exc
    configs = []
    for i, (table, keepout) in enumerate(zip(tables, keepouts)):
        given = table.chosen
        choice = chosen[i] if given is None else Choice.given(keepout.name, given.formulation, given.parameters)
        configs.append(ConstraintConfig(keepout.name, table.expr, table.hold, table.formulation, choice))
    return tuple(configs)


def _run_as_written(document: Mapping[str, Any], x0: np.ndarray, duration: float) -> tuple[np.ndarray, float]:
    """The start and duration the scenario's file gives (before any override), where valid, for
    the keep-out rule: a run made shorter or started elsewhere (``--set run.x0=...``,
    ``--duration``) keeps the controller of the scenario as written."""
    run = document.get("run") if isinstance(document.get("run"), Mapping) else {}
    try:
        written_x0 = np.array(run.get("x0"), dtype=float)
        if written_x0.shape != x0.shape or not np.all(np.isfinite(written_x0)):
            written_x0 = x0
    except (TypeError, ValueError):
        written_x0 = x0
    written = run.get("duration")
    valid = isinstance(written, (int, float)) and not isinstance(written, bool) and np.isfinite(written) and written > 0
    return written_x0, float(written) if valid else duration


def _solver(table: Any, constraints: Sequence[ConstraintConfig], mode: str, Ts: float):
    """The solver options: the keep-out rule's settings where the scenario does not set them itself.

    Unless set, the budget is written in (half of ``Ts`` [s], so that the scenario as run
    says it) and a real-time run also bounds each sample on the wall clock (``wall_clock``).
    """
    asked = {**solver_settings(tuple(c.choice for c in constraints)), "wall_clock": mode == "realtime",
             "time_budget": time_budget(Ts, None)}
    unset = {k: v for k, v in asked.items() if k not in table.model_fields_set}
    return dataclasses.replace(table.options, **unset)


def _expressions(problem: OptimalControlProblem) -> list[TimeVector | StateExpression]:
    found: list[Any] = [r for r in (problem.x_ref, problem.u_ref) if isinstance(r, TimeVector)]
    found += [p.constraint for p in problem.penalties if isinstance(p.constraint, StateExpression)]
    return found


def _trial(expr: TimeVector | StateExpression, x0: np.ndarray) -> None:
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


# --- plant, transport, log -----------------------------------------------------------------


def _plant(
    table: schema.PythonPlant | schema.FMUPlant | schema.SSPPlant | None, model: ModelRef, base_dir: Path,
    state_names: tuple[str, ...], input_names: tuple[str, ...], Ts: float,
) -> PlantSpec:
    """The plant's spec, files absolute, an FMU's mapping resolved by name, a system's step
    checked against ``Ts`` [s]; the controller's model as a Python plant if none is given."""
    if table is None:
        given = schema.default_plant(model.ref, model.params)
    else:
        given = {key: getattr(table, key) for key in table.model_fields_set if key not in schema.UNCERTAINTY_KEYS}
        for key in ("model", "path"):
            if key in given:
                given[key] = absolute(FILE_KEYS[("plant", key)], given[key], base_dir)
    try:
        spec = PlantSpec(**given)
        if spec.kind == "fmu" and Path(spec.path).is_file():  # else check_plant refuses it, naming the path
            spec = _versioned(spec, "fmi_version" in given)
        if spec.kind == "ssp":
            return _system(spec, state_names, input_names, Ts)
        return _mapped(spec, state_names, input_names) if spec.kind == "fmu" else spec
    except (PlantConfigError, FMUError, ConfigError) as exc:
        raise ConfigError(f"[plant] {exc}") from exc


def _system(spec: PlantSpec, state_names: tuple[str, ...], input_names: tuple[str, ...], Ts: float) -> PlantSpec:
    """A system's spec with its step (``Ts`` unless given, refused unless it divides ``Ts``) and its
    mapping: the controller's names, each to the system name given or else to the same name."""
    from cosim.system import check_step

    step = Ts if spec.step is None else spec.step
    check_step(step, Ts)
    for key, mapping, names in (("states", spec.states, state_names), ("inputs", spec.inputs, input_names)):
        extra = [n for n in mapping if n not in names]
        if extra:
            raise PlantConfigError(f"{key} maps {extra[0]!r}, which is not one of the controller's {key} {names}")
    return dataclasses.replace(spec, step=step, states={n: spec.states.get(n, n) for n in state_names},
                               inputs={n: spec.inputs.get(n, n) for n in input_names})


def _versioned(spec: PlantSpec, given: bool) -> PlantSpec:
    """An FMU file's spec with the FMI version its modelDescription.xml declares (the default is 2.0)."""
    from plants.fmu import read_fmu  # fmpy: imported by FMU scenarios only (0.3 s a process)

    version = read_fmu(spec.path, spec.interface).fmiVersion
    if given and spec.fmi_version != version:
        raise PlantConfigError(
            f"fmi_version = {spec.fmi_version!r}, but {Path(spec.path).name} is an FMI {version} FMU; leave "
            "fmi_version out for an FMU file (it is read from the file; the key picks a built-in FMU's version)"
        )
    return dataclasses.replace(spec, fmi_version=version)


def _mapped(spec: PlantSpec, state_names: tuple[str, ...], input_names: tuple[str, ...]) -> PlantSpec:
    """An FMU spec whose mapping names exactly the controller's states and inputs, in their order.

    A missing mapping is taken by name (the built-in FMUs' defaults, else the FMU's own variable
    names), never by position; one that names other states or inputs is refused.
    """
    states, inputs = spec.states, spec.inputs
    if not states or not inputs:
        if spec.path.startswith(BUILTIN_PREFIX):
            default_states, default_inputs = BUILTIN_MAPPINGS[spec.path[len(BUILTIN_PREFIX):]]
        else:
            from plants.fmu import map_by_name  # fmpy: imported by FMU scenarios only (0.3 s a process)

            default_states, default_inputs = map_by_name(spec.path, spec.interface, state_names, input_names)
        states, inputs = states or default_states, inputs or default_inputs
    for key, mapping, names, what in (("states", states, state_names, "state"), ("inputs", inputs, input_names, "input")):
        if set(mapping) != set(names) or len(mapping) != len(names):
            missing = "".join(f"; missing: {n}" for n in names if n not in mapping)
            extra = "".join(f"; {n!r} is not one of them" for n in mapping if n not in names)
            raise PlantConfigError(
                f"{key} must map each of the controller's {len(names)} {what}s {names} to an FMU variable{missing}{extra}"
            )
    return dataclasses.replace(spec, states={n: states[n] for n in state_names}, inputs={n: inputs[n] for n in input_names})


# --- uncertainty and estimation -----------------------------------------------------------


def _uncertainty(
    table: schema.PythonPlant | schema.FMUPlant | None, spec: PlantSpec,
    state_names: tuple[str, ...], input_names: tuple[str, ...],
) -> Uncertainty:
    """``[plant.noise]``, ``[[plant.disturbance]]`` and ``[plant.measurement]``, checked against the model."""
    if table is None:
        return Uncertainty()
    m = table.measurement
    outputs = tuple(m.outputs or ()) if m is not None else ()
    functions = tuple(
        state_expression(text, state_names, context=f"[plant.measurement] outputs[{i}]") for i, text in enumerate(outputs)
    )
    disturbances = []
    for i, d in enumerate(table.disturbance):
        try:
            disturbances.append(Disturbance(d.target, d.shape, d.value, d.at, d.frequency, d.phase, d.seed))
        except PlantConfigError as exc:
            raise ConfigError(f"[[plant.disturbance]] number {i + 1}: {exc}") from exc
    noise = table.noise
    try:
        uncertainty = Uncertainty(
            std=tuple(noise.std) if noise is not None else (), seed=noise.seed if noise is not None else 0,
            disturbances=tuple(disturbances), measurement=Measurement(outputs, functions, m.delay if m is not None else 0),
        )  # fmt: skip
        uncertainty.check(state_names, input_names, derivatives=spec.kind == "python")
    except PlantConfigError as exc:
        # The library words each problem by its concept: "disturbance number i", "noise std", the rest measurement.
        message = str(exc)
        for concept, section in (("disturbance ", "[[plant.disturbance]]"), ("noise ", "[plant.noise]")):
            if message.startswith(concept):
                raise ConfigError(f"{section} {message.removeprefix(concept)}") from exc
        raise ConfigError(f"[plant.measurement] {message}") from exc
    return uncertainty


def _estimator(
    table: schema.EstimatorTable, measurement: Measurement, x0: np.ndarray, state_names: tuple[str, ...]
) -> EKFSpec | None:
    """``[controller.estimator]``: None for ``kind = "none"``, which needs the whole state measured."""
    outputs = measurement.names(state_names)
    if table.kind == "none":
        if not measurement.is_state(state_names):
            raise ConfigError(
                f"[plant.measurement] outputs = {list(outputs)} is not the state {list(state_names)}: without an "
                "estimator the controller takes the measurement as its state; add [controller.estimator] kind = 'ekf'"
            )
        return None
    where = "[controller.estimator]"
    n = len(state_names)
    matrices = {
        key: _covariance(getattr(table, key), size, key, labels)
        for key, size, labels in (("Qw", n, state_names), ("Rv", len(outputs), outputs), ("P0", n, state_names))
    }
    start = x0 if table.x0 is None else _vector(table.x0, n, "x0", where, state_names)
    try:
        for key, definite in (("Qw", False), ("Rv", True), ("P0", False)):
            covariance(matrices[key], key, definite=definite)
        return EKFSpec(**matrices, x0=start, **({} if table.implementation is None else {"implementation": table.implementation}))
    except ProblemError as exc:
        raise ConfigError(f"{where} {exc}") from exc


def _covariance(value: Any, n: int, key: str, labels: Sequence[str]) -> np.ndarray:
    """A covariance of the right shape: a diagonal of ``n`` or an ``n`` by ``n`` matrix (positivity: EKFSpec)."""
    expected = f"({n},) (the diagonal, one per {', '.join(labels)}) or ({n}, {n})"
    rows = value if isinstance(value, list) else None
    if rows is None or (rows and all(isinstance(r, list) for r in rows) and (len(rows) != n or any(len(r) != n for r in rows))) \
            or (rows and not isinstance(rows[0], list) and len(rows) != n):
        got = kind(value) if rows is None else f"{len(rows)} entries"
        raise ConfigError(f"[controller.estimator] {key} must have shape {expected}, got {got}")
    return np.array(value, dtype=float)


def _existing_file(text: str, base_dir: Path, where: str) -> Path:
    path = resolve(text, base_dir)
    if not path.is_file():
        raise ConfigError(f"{where} = {text!r}: file {str(path)!r} does not exist (relative paths start at the scenario's folder)")
    return path


def _files(table: schema.TLSTable | schema.AuthTable, section: str, base_dir: Path) -> dict[str, Path]:
    return {
        key: _existing_file(getattr(table, key), base_dir, f"[transport.{section}] {key}")
        for key in type(table).model_fields
        if ("transport", section, key) in FILE_KEYS and getattr(table, key) is not None
    }


def _transport(t: schema.TransportTable, base_dir: Path) -> TransportConfig:
    tls = None if t.tls is None else TLSConfig(mtls=t.tls.mtls, **_files(t.tls, "tls", base_dir))
    auth = None if t.auth is None else AuthConfig(user=t.auth.user, **_files(t.auth, "auth", base_dir))
    return TransportConfig(tuple(t.listen), tuple(t.connect), t.timeout_s, tls, auth)


def _log(log: schema.LogTable) -> LogConfig:
    return LogConfig(Path(log.dir), None if log.path is None else Path(log.path), log.chunk_size, log.chunk_duration)


def check_plant(scenario: Scenario) -> str:
    """Open and close the scenario's plant once; a one-line description of it.

    So a missing model file or FMU, an FMU variable that does not exist, or a plant whose
    states or inputs are not the controller's is refused before any process starts.

    Raises
    ------
    ConfigError
        The plant's states or inputs are not the controller's, by name and order.
    plants.errors.PlantError
        The plant cannot be built as the scenario says.
    """
    from cosim.system import open_plant

    spec = scenario.plant
    with open_plant(spec, scenario.base_dir) as plant:
        names = (tuple(plant.state_names), tuple(plant.input_names))
    if names != (scenario.state_names, scenario.input_names):
        raise ConfigError(
            f"[plant] the plant's states {names[0]} and inputs {names[1]} are not the controller's "
            f"{scenario.state_names} and {scenario.input_names}; name them alike (a Python plant) or map them "
            "(an FMU's [plant] states and inputs)"
        )
    controller = f"; controller's model params {dict(scenario.controller_model.params)}"
    if spec.kind == "python":
        return f"Python model {spec.model} params {dict(spec.params)}{controller}"
    if spec.kind == "ssp":
        mapping = ", ".join(f"{k} <- {v}" for k, v in {**spec.states, **spec.inputs}.items())
        return f"system of FMUs {spec.path} ({spec.algorithm}, step {spec.step!r} s): {mapping}{controller}"
    mapping = ", ".join(f"{k} <- {v}" for k, v in {**spec.states, **spec.inputs}.items())
    parameters = f"; parameters {dict(spec.parameters)}" if spec.parameters else ""
    return f"FMU {spec.path} (FMI {spec.fmi_version} {spec.interface.upper()}): {mapping}{parameters}{controller}"
