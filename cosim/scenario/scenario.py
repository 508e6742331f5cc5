"""The validated scenario, frozen: everything a run needs, and how to rebuild it elsewhere.

:class:`Scenario` carries what the service uses (the controller's problem, the plant's
spec, the run, the transport, the log) and where it came from (``source`` and the
``overrides`` applied), so that another process rebuilds the same scenario with
``load_scenario(scenario.source, dict(scenario.overrides))``. :meth:`Scenario.resolved`
writes every value as used, as strict JSON data read back by ``scenario_from_mapping``.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.estimator import EKFSpec
from controller.keepout import Choice
from controller.options import SolverOptions
from controller.problem import BarrierPenalty, GaussianPenalty, OptimalControlProblem, Penalty
from cosim.jsonable import to_jsonable
from cosim.scenario.expressions import StateExpression, TimeVector
from cosim.scenario.schema import PLANT_KEYS
from plants.spec import PlantSpec
from plants.uncertainty import Uncertainty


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
        Or close a chunk every this much simulated time [s] (and at 1 MiB); exactly one of the
        two is set. The default 1 s keeps the recorder's memory flat on long runs (a chunk
        costs the MCAP writer an index entry held to the end) and bounds what a killed
        recorder loses: the chunk it was writing.
    """

    dir: Path = Path("logs")
    path: Path | None = None
    chunk_size: int | None = None
    chunk_duration: float | None = 1.0


@dataclass(frozen=True)
class ConstraintConfig:
    """A ``[[controller.constraint]]`` as used: what was asked and what the keep-out rule chose.

    Attributes
    ----------
    name : str
    expr : str
        ``C(x)`` as written; ``C(x) <= 0`` is admissible.
    hold : str
        ``"hard"``.
    formulation : str
        As asked: ``"auto"``, ``"quadratic"`` or ``"barrier"``.
    choice : controller.keepout.Choice
        The penalty chosen (its parameters and the reasons in words).
    """

    name: str
    expr: str
    hold: str
    formulation: str
    choice: Choice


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
        Folder relative paths in the file were resolved against.
    description : str
    controller_model : ModelRef
        How the controller's model was named (for the log and for other processes).
    problem : OptimalControlProblem
        The controller's problem: model, weights, references, bounds, penalties, Ts, n.
    solver : SolverOptions
    plant : plants.spec.PlantSpec
        The plant, paths absolute.
    x0 : ndarray, shape (nx,)
        Initial state.
    duration : float
        Simulated time [s].
    mode : {"lockstep", "realtime"}
    transport : TransportConfig
    log : LogConfig
    source : str
        What :func:`load_scenario` was given: a shipped name (``"paper"``) or the file's
        absolute path; the name given to ``parse_scenario`` / ``scenario_from_mapping``.
    overrides : tuple of (str, value)
        The dotted overrides applied, in order, files made absolute (a ``plant``
        shorthand as the table it became); ``load_scenario(source, dict(overrides))``
        rebuilds this scenario.
    document : mapping
        The TOML document as read, before the overrides.
    uncertainty : plants.uncertainty.Uncertainty
        Measurement noise, disturbances, what is measured and how late (``[plant.noise]``,
        ``[[plant.disturbance]]``, ``[plant.measurement]``); applied by the plant.
    estimator : controller.estimator.EKFSpec or None
        ``[controller.estimator]``; None: the controller takes the measurement as its state.

    constraints : tuple of ConstraintConfig
        The keep-out constraints; their penalties are the last entries of ``problem.penalties``.
    """

    name: str
    source_text: str
    base_dir: Path
    description: str
    controller_model: ModelRef
    problem: OptimalControlProblem
    solver: SolverOptions
    plant: PlantSpec
    x0: np.ndarray
    duration: float
    mode: str
    transport: TransportConfig
    log: LogConfig
    source: str = ""
    overrides: tuple[tuple[str, Any], ...] = ()
    document: Mapping[str, Any] = field(default_factory=dict, repr=False)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    estimator: EKFSpec | None = None

    constraints: tuple[ConstraintConfig, ...] = ()

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in order."""
        return tuple(self.problem.model.state_names)

    @property
    def constraint_names(self) -> tuple[str, ...]:
        """Names of the constraints ``C_i(x) <= 0``, in the order the controller reports their values."""
        return tuple(penalty.name for penalty in self.problem.penalties)

    @property
    def output_names(self) -> tuple[str, ...]:
        """What the plant measures, in order (the states unless ``[plant.measurement] outputs``)."""
        return self.uncertainty.measurement.names(self.state_names)

    @property
    def signal_names(self) -> tuple[str, ...]:
        """The plant's outputs it logs beside its states: a system's component outputs behind no
        state (``component.variable``, :func:`cosim.system.signal_names`); none for other plants."""
        if self.plant.kind != "ssp":
            return ()
        from cosim.system import signal_names

        return signal_names(self.plant.path, self.plant.states)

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

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A new scenario: this one's document with ``overrides`` applied after its own, re-validated.

        Parameters
        ----------
        overrides : mapping of str to value
            Dotted keys into the TOML document, e.g. ``{"run.duration": 1.0,
            "controller.penalty.0.a": 1e4, "plant": "fmu:lv.fmu"}`` (see
            :mod:`cosim.scenario.overrides`). This scenario is unchanged.

        Raises
        ------
        ConfigError
            A key or value is wrong, with the same message as in a file.
        """
        from cosim.scenario.load import scenario_from_document  # load builds Scenario objects
        from cosim.scenario.overrides import override_items

        return scenario_from_document(
            self.document, base_dir=self.base_dir, name=self.name, source=self.source,
            source_text=self.source_text, overrides=self.overrides + override_items(overrides),
        )  # fmt: skip

    def resolved(self) -> dict[str, Any]:
        """Every value as used, defaults included, as strict JSON data (:mod:`cosim.jsonable`).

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
            "Q": p.Q,
            "R": p.R,
            "P": p.P,
            "x_ref": _reference_out(p.x_ref),
            "u_ref": "zero" if p.u_ref is None else p.u_ref if isinstance(p.u_ref, str) else _reference_out(p.u_ref),
            "u_min": p.u_min,
            "u_max": p.u_max,
            "penalty": [_penalty_out(k) for k in p.penalties[: len(p.penalties) - len(self.constraints)]],
            "constraint": [_constraint_out(c) for c in self.constraints],
            "solver": self.solver,
        }
        if self.estimator is not None:
            controller["estimator"] = _estimator_out(self.estimator)
        t = self.transport
        transport: dict[str, Any] = {"listen": t.listen, "connect": t.connect, "timeout_s": t.timeout_s}
        if t.tls is not None:
            transport["tls"] = _without_none(t.tls)
        if t.auth is not None:
            transport["auth"] = _without_none(t.auth)
        # Only the keys of the plant's kind, so that the output reads back as a [plant] table.
        plant = {k: v for k, v in dataclasses.asdict(self.plant).items() if k in PLANT_KEYS[self.plant.kind]}
        plant |= _uncertainty_out(self.uncertainty)
        return to_jsonable({
            "name": self.name,
            "state_names": self.state_names,
            "input_names": self.input_names,
            "Tp": p.Tp,
            "description": self.description,
            "plant": plant,
            "controller": controller,
            "run": {"x0": self.x0, "duration": self.duration, "mode": self.mode},
            "transport": transport,
            "log": _without_none(self.log),
        })


def _reference_out(value: Any) -> list[Any]:
    if isinstance(value, TimeVector):
        return list(value.texts)
    return [float(v) for v in np.asarray(value, dtype=float)]


def _penalty_out(penalty: Penalty) -> dict[str, Any]:
    text = penalty.constraint.text if isinstance(penalty.constraint, StateExpression) else repr(penalty.constraint)
    if isinstance(penalty, GaussianPenalty):
        return {"kind": "gaussian", "name": penalty.name, "constraint": text, "a": penalty.a, "b": penalty.b}
    if isinstance(penalty, BarrierPenalty):
        return {"kind": "barrier", "name": penalty.name, "constraint": text, "mu": penalty.mu, "delta": penalty.delta,
                "cutoff": penalty.cutoff}
    return {"kind": "quadratic", "name": penalty.name, "constraint": text, "weight": penalty.weight, "margin": penalty.margin}


def _uncertainty_out(u: Uncertainty) -> dict[str, Any]:
    """The ``[plant]`` sub-tables of ``u`` that are set, as they read back."""
    out: dict[str, Any] = {}
    if u.std:
        out["noise"] = {"std": list(u.std), "seed": u.seed}
    if u.disturbances:
        out["disturbance"] = [_without_none(d) for d in u.disturbances]
    m = u.measurement
    if m.outputs or m.delay:
        out["measurement"] = {"delay": m.delay, **({"outputs": list(m.outputs)} if m.outputs else {})}
    return out


def _estimator_out(spec: EKFSpec) -> dict[str, Any]:
    return {"kind": "ekf", "Qw": spec.Qw, "Rv": spec.Rv, "x0": spec.x0, "P0": spec.P0, "implementation": spec.implementation}

def _constraint_out(constraint: ConstraintConfig) -> dict[str, Any]:
    """A ``[[controller.constraint]]`` that loads back to the same penalty: the choice as its ``chosen`` table."""
    choice = constraint.choice
    return {"name": constraint.name, "expr": constraint.expr, "hold": constraint.hold,
            "formulation": constraint.formulation, "chosen": {"formulation": choice.formulation, **choice.parameters}}


def _without_none(config: Any) -> dict[str, Any]:
    return {k: v for k, v in dataclasses.asdict(config).items() if v is not None}
