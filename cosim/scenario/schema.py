"""The structure of a scenario's TOML document, declared with pydantic: every problem at once.

What is checked here needs nothing but the document: the tables and their keys (an unknown
key is named with the closest known one), types, ranges, allowed words, endpoint and model
reference syntax, the either/or keys, and the defaults. What needs the controller's model
(dimensions, state names in expressions, evaluations at ``x0``) or the file system is
checked afterwards, once the structure is valid, by :mod:`.build`. Values whose length is
the model's (``Q``, ``x0``, ``u_min``, ...) have their entries checked here and their shape
there, so that a scalar ``P = 10.0`` is told the shape it needs.

:func:`validate_document` raises one :class:`~cosim.errors.ConfigError` whose message has
a line per problem, worded by :mod:`.problems`.

Why pydantic (v2; measured on this machine, 2 shared cores, load average 1.1-2.4)
-------------------------------------------------------------------------------
Validating the shipped ``paper`` document's structure, pydantic 2.13 against msgspec 0.23:

- import: pydantic 74-79 ms, msgspec 12-14 ms;
- one validation: pydantic 10 us with plain types (this schema, whose leaves are Python
  functions worded for us: 100 us), msgspec 1.5-1.8 us for an equivalent Struct;
- a document with four problems (a misspelt key, the key it misses, a negative weight, a
  string in ``x0``): pydantic reports all four, each with its location; msgspec the first;
- messages: pydantic takes ours (``PydanticCustomError``); msgspec has its own wording.

A scenario's first load in a fresh process went from 397 ms to 456 ms (the import of
pydantic and building these models); a warm load from 1.0 ms to 1.2 ms. Validation time
does not matter at either scale. msgspec would report one problem a run, in its words;
pydantic reports every problem with its location and takes our wording: that decides.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import fields as dataclass_fields
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    WrapValidator,
    create_model,
    model_validator,
)

from controller.errors import ProblemError
from controller.estimator import IMPLEMENTATIONS
from controller.estimator import KINDS as ESTIMATOR_KINDS
from controller.keepout import FORMULATIONS, HOLDS
from controller.options import SolverOptions
from cosim.errors import ConfigError
from cosim.scenario.problems import Layout, problem, structure_problems
from cosim.scenario.values import (
    MODES,
    Boolean,
    Bounds,
    Constraint,
    Endpoints,
    FilePath,
    FiniteData,
    FiniteNumber,
    InputReference,
    Margin,
    ModelReference,
    NonEmpty,
    Params,
    PathText,
    Reference,
    Tolerance,
    VariableNames,
    Vector,
    Weight,
    integer,
    listed,
    positive,
    text,
    word,
)
from plants.spec import ALGORITHMS
from plants.uncertainty import SHAPES

#: Tolerances of the plant made from the controller's model when a scenario has no [plant].
DEFAULT_PLANT_TOLERANCE = 1e-10
#: Keys :meth:`Scenario.resolved` adds for readers of a log; accepted and ignored on input.
READER_KEYS = ("name", "state_names", "input_names", "Tp")

# --- the tables ----------------------------------------------------------------------------


class Table(BaseModel):
    """A TOML table: unknown keys are refused; values are checked by their leaves only."""

    model_config = ConfigDict(extra="forbid", strict=True)


# --- uncertainty: what the plant does that the controller's model does not ---------------


class NoiseTable(Table):
    """``[plant.noise]``: Gaussian measurement noise, one standard deviation per measured output."""

    std: Vector
    seed: integer(0, "an integer") = 0


class DisturbanceTable(Table):
    """``[[plant.disturbance]]``: added to an input, or to a state's derivative (``"dx:<state>"``)."""

    target: NonEmpty
    shape: word(SHAPES)
    value: FiniteNumber
    at: FiniteNumber = 0.0
    frequency: FiniteNumber = 0.0
    phase: FiniteNumber = 0.0
    seed: integer(0, "an integer") | None = None


class MeasurementTable(Table):
    """``[plant.measurement]``: what is measured (state names or expressions) and how many samples late."""

    outputs: listed(NonEmpty, "must be a list of state names or expressions of the state") | None = None
    delay: integer(0, "an integer number of samples") = 0


def _disturbance_tables(value: Any, handler: Callable[[Any], Any]) -> Any:
    if not isinstance(value, list) or not all(isinstance(d, dict) for d in value):
        raise problem("must be [[plant.disturbance]] tables (one per disturbance)")
    return handler(value)


class UncertainPlantKeys(Table):
    """The ``[plant]`` keys of every kind that make the plant differ from what the controller is told."""

    noise: NoiseTable | None = None
    disturbance: Annotated[list[DisturbanceTable], WrapValidator(_disturbance_tables)] = Field(default_factory=list)
    measurement: MeasurementTable | None = None


#: The [plant] keys of :class:`UncertainPlantKeys`: not a plants.spec.PlantSpec's.
UNCERTAINTY_KEYS = tuple(UncertainPlantKeys.model_fields)


class EstimatorTable(Table):
    """``[controller.estimator]``: ``"none"`` (the measurement is the state) or an EKF from the model."""

    kind: word(ESTIMATOR_KINDS) = "none"
    Qw: Weight | None = None
    Rv: Weight | None = None
    x0: Vector | None = None
    P0: Weight | None = None
    implementation: word(IMPLEMENTATIONS) | None = None

    @model_validator(mode="after")
    def _complete(self) -> EstimatorTable:
        missing = [key for key in ("Qw", "Rv", "P0") if getattr(self, key) is None]
        if self.kind == "ekf" and missing:
            raise problem(f"kind = 'ekf' needs {', '.join(missing)} (covariances; a vector is the diagonal)")
        return self


def implicit_plant(plant: Any, controller: Any) -> Any:
    """A ``[plant]`` that names no kind, model or path is the controller's model (its own params if given)."""
    if not isinstance(plant, dict) or any(key in plant for key in ("kind", "model", "path")):
        return plant
    model = controller.get("model") if isinstance(controller, dict) else None
    params = controller.get("params", {}) if isinstance(controller, dict) else {}
    return {"kind": "python", "model": model, "params": params, "rtol": DEFAULT_PLANT_TOLERANCE,
            "atol": DEFAULT_PLANT_TOLERANCE, **plant}


class PythonPlant(UncertainPlantKeys):
    """``[plant]`` of kind ``"python"`` (plants.spec.PlantSpec); unset keys take its defaults."""

    kind: Literal["python"]
    rtol: Tolerance | None = None
    atol: Tolerance | None = None
    method: NonEmpty | None = None
    model: ModelReference
    params: Params | None = None


class FMUPlant(UncertainPlantKeys):
    """``[plant]`` of kind ``"fmu"`` (plants.spec.PlantSpec); unset keys take its defaults."""

    kind: Literal["fmu"]
    rtol: Tolerance | None = None
    atol: Tolerance | None = None
    method: NonEmpty | None = None
    path: NonEmpty
    states: VariableNames | None = None
    inputs: VariableNames | None = None
    parameters: Params | None = None
    start_values: Params | None = None
    interface: NonEmpty | None = None
    fmi_version: NonEmpty | None = None


class SSPPlant(UncertainPlantKeys):
    """``[plant]`` of kind ``"ssp"``: a system of FMUs (plants.spec.PlantSpec); unset keys take its defaults."""

    kind: Literal["ssp"]
    rtol: Tolerance | None = None
    path: NonEmpty
    states: VariableNames | None = None
    inputs: VariableNames | None = None
    parameters: Params | None = None
    algorithm: word(ALGORITHMS) | None = None
    step: FiniteNumber | None = None


class GaussianPenaltyTable(Table):
    """``[[controller.penalty]]`` with ``kind = "gaussian"``: ``a exp(-b C(x)^2)``."""

    kind: Literal["gaussian"]
    name: NonEmpty | None = None
    constraint: Constraint
    a: positive("cost units per second, e.g. a = 5e5")
    b: positive("1 / C-units^2, e.g. b = 10")


class QuadraticPenaltyTable(Table):
    """``[[controller.penalty]]`` with ``kind = "quadratic"``: ``weight max(0, C(x) + margin)^2``."""

    kind: Literal["quadratic"]
    name: NonEmpty | None = None
    constraint: Constraint
    weight: positive("cost units, e.g. weight = 1e5")
    margin: Margin = 0.0


class BarrierPenaltyTable(Table):
    """``[[controller.penalty]]`` with ``kind = "barrier"``: the relaxed log barrier on ``-C(x)``."""

    kind: Literal["barrier"]
    name: NonEmpty | None = None
    constraint: Constraint
    mu: positive("cost units per second, e.g. mu = 1e5")
    delta: positive("C-units, below the cutoff, e.g. delta = 1")
    cutoff: positive("C-units before the boundary where the barrier starts, e.g. cutoff = 2")


Penalty = Annotated[GaussianPenaltyTable | QuadraticPenaltyTable | BarrierPenaltyTable, Field(discriminator="kind")]

#: The keys of each formulation's parameters in a ``chosen`` table.
CHOSEN_KEYS = {"quadratic": ("weight", "margin"), "barrier": ("mu", "delta", "cutoff")}


class ChosenTable(Table):
    """``[controller.constraint.chosen]``: the keep-out rule's choice, as written by a resolved
    scenario; given, it is used as is (the run is reproduced without re-running the rule)."""

    formulation: word(tuple(CHOSEN_KEYS))
    weight: positive("cost units, e.g. weight = 1e5") | None = None
    margin: positive("C-units, e.g. margin = 2") | None = None
    mu: positive("cost units per second, e.g. mu = 1e5") | None = None
    delta: positive("C-units, e.g. delta = 1") | None = None
    cutoff: positive("C-units, e.g. cutoff = 2") | None = None

    @model_validator(mode="after")
    def _complete(self) -> ChosenTable:
        wanted = CHOSEN_KEYS[self.formulation]
        missing = [k for k in wanted if getattr(self, k) is None]
        extra = [k for keys in CHOSEN_KEYS.values() for k in keys if k not in wanted and getattr(self, k) is not None]
        if missing or extra:
            raise problem(f"of formulation {self.formulation!r} needs exactly {', '.join(wanted)}"
                          + (f"; missing {', '.join(missing)}" if missing else "")
                          + (f"; {', '.join(extra)} belong to another formulation" if extra else ""))
        return self

    @property
    def parameters(self) -> dict[str, float]:
        """The chosen penalty's parameters by key."""
        return {k: float(getattr(self, k)) for k in CHOSEN_KEYS[self.formulation]}


class ConstraintTable(Table):
    """``[[controller.constraint]]``: a state constraint ``expr <= 0`` that must hold; the keep-out
    rule (controller.keepout) picks its penalty from the problem's scale."""

    name: NonEmpty | None = None
    expr: Constraint
    hold: word(HOLDS)
    formulation: word(FORMULATIONS) = "auto"
    chosen: ChosenTable | None = None


def _constraint_tables(value: Any, handler: Callable[[Any], Any]) -> Any:
    if not isinstance(value, list) or not all(isinstance(p, dict) for p in value):
        raise problem("must be [[controller.constraint]] tables (one per constraint)")
    return handler(value)


def _penalty_tables(value: Any, handler: Callable[[Any], Any]) -> Any:
    if not isinstance(value, list) or not all(isinstance(p, dict) for p in value):
        raise problem("must be [[controller.penalty]] tables (one per constraint)")
    return handler(value)


class _SolverTableBase(Table):
    _options: SolverOptions = PrivateAttr(default_factory=SolverOptions)

    @property
    def options(self) -> SolverOptions:
        """The options, checked by :class:`controller.options.SolverOptions`."""
        return self._options

    @model_validator(mode="after")
    def _build(self) -> _SolverTableBase:
        given = {name: getattr(self, name) for name in self.model_fields_set}
        try:
            self._options = SolverOptions(**given)
        except ProblemError as exc:
            raise problem(str(exc)) from None
        except (TypeError, ValueError) as exc:
            raise problem(f"invalid option value: {exc}") from None
        return self


#: ``[controller.solver]``: the keys are SolverOptions' fields, by name.
SolverTable = create_model(
    "SolverTable",
    __base__=_SolverTableBase,
    **{f.name: (FiniteData, None) for f in dataclass_fields(SolverOptions)},
)


class ControllerTable(Table):
    """``[controller]``: the model, the weights, the horizon, references, bounds, penalties."""

    model: ModelReference
    params: Params = Field(default_factory=dict)
    Ts: positive("seconds, e.g. Ts = 0.001")
    horizon_steps: integer(1, "an integer") | None = None
    horizon: positive("seconds, e.g. horizon = 0.01") | None = None
    Q: Weight
    R: Weight
    P: Weight
    x_ref: Reference
    u_ref: InputReference = "zero"
    u_min: Bounds | None = None
    u_max: Bounds | None = None
    penalty: Annotated[list[Penalty], WrapValidator(_penalty_tables)] = Field(default_factory=list)
    constraint: Annotated[list[ConstraintTable], WrapValidator(_constraint_tables)] = Field(default_factory=list)
    solver: SolverTable = Field(default_factory=SolverTable)
    estimator: EstimatorTable = Field(default_factory=EstimatorTable)

    @model_validator(mode="after")
    def _horizon(self) -> ControllerTable:
        """``horizon`` [s] becomes ``horizon_steps``, when it is a whole number of samples."""
        if self.horizon_steps is not None and self.horizon is not None:
            raise problem("give either horizon_steps (an integer) or horizon (seconds), not both")
        if self.horizon_steps is not None:
            return self
        if self.horizon is None:
            raise problem("is missing horizon_steps (Tp = horizon_steps * Ts), e.g. horizon_steps = 10")
        Tp, Ts = self.horizon, self.Ts
        steps_float = Tp / Ts
        steps = round(steps_float)
        if steps < 1 or abs(steps_float - steps) > 1e-9 * max(1.0, steps_float):
            near = sorted({max(1, math.floor(steps_float)), max(1, math.ceil(steps_float))})
            fix = " or ".join(f"horizon = {n * Ts:.12g}" for n in near)
            raise problem(
                f"horizon = {Tp:g} s is not a multiple of Ts = {Ts:g} s ({steps_float:.6g} steps); "
                f"use {fix}, or horizon_steps"
            )
        self.horizon_steps = steps
        return self


class RunTable(Table):
    """``[run]``: the initial state, the simulated time and the pacing."""

    x0: Vector
    duration: positive("seconds of simulated time, e.g. duration = 6.283185307179586")
    mode: word(MODES) = "lockstep"


class TLSTable(Table):
    """``[transport.tls]``: certificate files (found later, against the scenario's folder)."""

    root_ca: FilePath | None = None
    cert: FilePath | None = None
    key: FilePath | None = None
    mtls: Boolean = False

    @model_validator(mode="after")
    def _complete(self) -> TLSTable:
        if self.root_ca is None:
            raise problem("is missing root_ca, the certificate of the authority that signed the peers'")
        if (self.cert is None) != (self.key is None):
            raise problem("needs both cert and key, or neither")
        if self.mtls and self.cert is None:
            raise problem("mtls = true needs this node's cert and key")
        return self


class AuthTable(Table):
    """``[transport.auth]``: zenoh user/password files."""

    user: NonEmpty | None = None
    password_file: FilePath | None = None
    dictionary_file: FilePath | None = None

    @model_validator(mode="after")
    def _complete(self) -> AuthTable:
        if (self.user is None) != (self.password_file is None):
            raise problem("needs both user and password_file, or neither")
        if self.user is None and self.dictionary_file is None:
            raise problem("is empty; give user and password_file, and/or dictionary_file")
        return self


class TransportTable(Table):
    """``[transport]``: endpoints, the wire timeout, TLS and authentication."""

    listen: Endpoints = Field(default_factory=list)
    connect: Endpoints = Field(default_factory=list)
    timeout_s: positive("seconds, e.g. timeout_s = 10") = 10.0
    tls: TLSTable | None = None
    auth: AuthTable | None = None

    @model_validator(mode="after")
    def _secure_needs_tls(self) -> TransportTable:
        secure = [e for e in self.listen + self.connect if e.split("/", 1)[0] in ("tls", "quic")]
        if secure and self.tls is None:
            raise problem(f"endpoint {secure[0]!r} needs a [transport.tls] table with root_ca (and cert, key)")
        return self


class LogTable(Table):
    """``[log]``: where the MCAP file goes and how it is chunked."""

    dir: PathText = "logs"
    path: PathText | None = None
    chunk_size: integer(1, "an integer number of bytes") | None = None
    chunk_duration: positive("seconds of simulated time, e.g. 1.0") | None = None

    @model_validator(mode="after")
    def _one_chunking(self) -> LogTable:
        if self.chunk_size is not None and self.chunk_duration is not None:
            raise problem("give either chunk_size (bytes) or chunk_duration (seconds), not both")
        if self.chunk_size is None and self.chunk_duration is None:
            self.chunk_duration = 1.0
        return self


class Document(Table):
    """The whole scenario file."""

    description: text("a string", empty=True) = ""
    plant: Annotated[PythonPlant | FMUPlant | SSPPlant, Field(discriminator="kind")] | None = None
    controller: ControllerTable
    run: RunTable
    transport: TransportTable = Field(default_factory=TransportTable)
    log: LogTable = Field(default_factory=LogTable)

    @model_validator(mode="before")
    @classmethod
    def _without_reader_keys(cls, value: Any) -> Any:
        if isinstance(value, dict) and "state_names" in value:
            return {k: v for k, v in value.items() if k not in READER_KEYS}
        return value

    @model_validator(mode="before")
    @classmethod
    def _implicit_plant(cls, value: Any) -> Any:
        if isinstance(value, dict) and "plant" in value:
            return {**value, "plant": implicit_plant(value["plant"], value.get("controller"))}
        return value


def _keys(table: type[BaseModel]) -> tuple[str, ...]:
    return tuple(table.model_fields)


#: The keys of each kind of [plant] table, in order (what :meth:`Scenario.resolved` writes).
PLANT_KEYS = {"python": _keys(PythonPlant), "fmu": _keys(FMUPlant), "ssp": _keys(SSPPlant)}

LAYOUT = Layout(
    tables={
        (): {None: _keys(Document)},
        ("plant",): PLANT_KEYS,
        ("controller",): {None: _keys(ControllerTable)},
        ("controller", "penalty"): {"gaussian": _keys(GaussianPenaltyTable), "quadratic": _keys(QuadraticPenaltyTable),
                                    "barrier": _keys(BarrierPenaltyTable)},
        ("controller", "constraint"): {None: _keys(ConstraintTable)},
        ("controller", "constraint", "chosen"): {None: _keys(ChosenTable)},
        ("controller", "solver"): {None: _keys(SolverTable)},
        ("controller", "estimator"): {None: _keys(EstimatorTable)},
        ("plant", "noise"): {None: _keys(NoiseTable)},
        ("plant", "disturbance"): {None: _keys(DisturbanceTable)},
        ("plant", "measurement"): {None: _keys(MeasurementTable)},
        ("run",): {None: _keys(RunTable)},
        ("transport",): {None: _keys(TransportTable)},
        ("transport", "tls"): {None: _keys(TLSTable)},
        ("transport", "auth"): {None: _keys(AuthTable)},
        ("log",): {None: _keys(LogTable)},
    },
    arrays=frozenset({("controller", "penalty"), ("controller", "constraint"), ("plant", "disturbance")}),
)


def validate_document(document: Any) -> Document:
    """The document's structure, checked.

    Raises
    ------
    ConfigError
        Every structural problem, one line each (see :mod:`.problems`).
    """
    try:
        return Document.model_validate(document)
    except ValidationError as exc:
        raise ConfigError("\n".join(structure_problems(exc, LAYOUT))) from None


def default_plant(model: Any, params: Any) -> dict[str, Any]:
    """The ``[plant]`` of a scenario that has none: the controller's model, integrated tightly."""
    return {
        "kind": "python", "model": model, "params": dict(params) if isinstance(params, dict) else {},
        "rtol": DEFAULT_PLANT_TOLERANCE, "atol": DEFAULT_PLANT_TOLERANCE,
    }  # fmt: skip
