"""The driver of a sweep: the folder, the tasks sent to Ray, the rows and logs coming back.

A sweep's folder, ``<[log] dir>/sweeps/<sweep-id>/`` (``logs/sweeps/...`` by default):

- ``sweep.toml``: the sweep file as given; ``sweep.json``: as resolved (the spec with
  defaults, the base scenario resolved, every run's id and values);
- ``parts/`` and ``results.parquet``: the table (:mod:`.results`);
- ``runs/<run-id>.mcap``: the logs ``[execution] logs`` keeps. Each worker sends its run's
  MCAP bytes back with the run's result (through Ray's object store), and the driver writes
  them here: on a cluster every log lands in the driver's folder, whichever node ran it,
  and no node needs a shared file system;
- ``ray.log``: what Ray's own driver-side logger said (a lost node's raylet log, warnings),
  kept off the terminal.

The folder is made once Ray runs: a cluster that cannot be joined leaves no empty folder.

:func:`run_sweep` plans, prepares the folder and runs; ``--resume`` re-opens a folder and
runs only the runs without a row (or whose task Ray gave up on).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cosim import jsonable
from cosim.errors import ConfigError
from cosim.scenario.overrides import toml_value
from cosim.sweep.plan import Plan, PlannedRun, make_plan, runs_to_make
from cosim.sweep.results import ResultWriter, cell, metric_fields, read_results, value_type
from cosim.sweep.spec import SweepSpec, load_sweep
from cosim.sweep.worker import RunOutcome, RunTask, make_run

GIVEN, RESOLVED, RUNS, RAY_LOG = "sweep.toml", "sweep.json", "runs", "ray.log"
#: Statuses of a finished run; a resumed sweep runs every other planned run again.
FINISHED = ("ok", "failed", "invalid")


def new_sweep_id() -> str:
    """A fresh sweep id: UTC date and time plus 6 random hex digits (as run ids)."""
    from cosim.service.launch import new_run_id

    return new_run_id()


@dataclass(frozen=True, eq=False)
class SweepResult:
    """A sweep as run (or as far as it got).

    Attributes
    ----------
    folder : Path
    plan : Plan
    rows : list of dict
        The table, one dict per run, in run order (see :mod:`.results` for the columns).
    wall_s : float
        Wall time of this invocation, Ray's start included [s].
    """

    folder: Path
    plan: Plan
    rows: list[dict[str, Any]]
    wall_s: float

    def counts(self) -> dict[str, int]:
        """Rows per status."""
        out: dict[str, int] = {}
        for row in self.rows:
            out[row["status"]] = out.get(row["status"], 0) + 1
        return out


class Sweep:
    """A planned sweep and its folder, ready to run (or to resume).

    Parameters
    ----------
    plan : Plan
    folder : Path
        Created with its ``sweep.toml`` and ``sweep.json`` if new; an existing folder must
        hold the same plan.
    given : str
        The sweep file's text as given.
    """

    def __init__(self, plan: Plan, folder: Path, given: str) -> None:
        self.plan, self.folder, self._given = plan, Path(folder), given
        self._resolved = _resolved(plan)
        stored = self.folder / RESOLVED
        if stored.exists() and _runs(json.loads(stored.read_text(encoding="utf-8"))) != _runs(json.loads(self._resolved)):
            raise ConfigError(f"{self.folder} holds another sweep (other runs or values) than this file; "
                              "resume it with its own sweep file (cosim sweep --resume DIR takes it from DIR)")
        self.value_types = {key: value_type([r.values.get(key) for r in plan.runs]) for key in plan.keys}

    def _make_folder(self) -> None:
        """The folder with its ``sweep.toml``, ``sweep.json`` and ``runs/`` (kept as they are when resumed)."""
        (self.folder / RUNS).mkdir(parents=True, exist_ok=True)
        if not (self.folder / RESOLVED).exists():
            (self.folder / GIVEN).write_text(self._given, encoding="utf-8")
            (self.folder / RESOLVED).write_text(self._resolved, encoding="utf-8")

    def done(self) -> set[str]:
        """Ids of the runs that already have a finished row."""
        return {row["run_id"] for row in read_results(self.folder) if row["status"] in FINISHED}

    def run(self, *, workers: int | None = None, address: str | None = None,
            runtime_env: dict[str, Any] | None = None, progress: bool = False,
            started: Callable[[], None] | None = None) -> SweepResult:
        """Make every run without a finished row; return the whole table.

        ``started`` is called once Ray runs and the folder is made, before the progress starts
        (``cosim sweep`` says there where the sweep goes). Ctrl-C (KeyboardInterrupt) cancels
        the tasks, keeps every row and log that arrived (the table is written) and propagates.
        """
        from cosim.sweep.engine import Engine, check_address
        from cosim.sweep.progress import SweepProgress

        start = time.perf_counter()
        plan, execution = self.plan, self.plan.spec.execution
        done = self.done()
        todo = runs_to_make(plan, done)
        batches = [todo[i:i + execution.batch] for i in range(0, len(todo), execution.batch)]
        already = {row["run_id"]: row["status"] for row in read_results(self.folder) if row["status"] in FINISHED}
        already |= {r.run_id: "invalid" for r in plan.runs if r.invalid}
        # Ray first: an address that cannot be joined fails before the folder exists.
        if batches:
            check_address(address)
        engine = (Engine(workers=workers, address=address, runtime_env=runtime_env, ray_log=self.folder / RAY_LOG)
                  if batches else contextlib.nullcontext())
        writer: ResultWriter | None = None
        try:
            with _folder_first(engine, self.folder) as ray:
                self._make_folder()
                if started is not None:
                    started()
                writer = ResultWriter(self.folder, self.value_types)
                for run in plan.runs:
                    if run.invalid and run.run_id not in done:
                        writer.add(self._row(run, RunOutcome(run.run_id, "invalid", run.invalid, _empty(), 0.0), ""))
                tasks = ([self.task(run) for run in batch] for batch in batches)
                with SweepProgress(len(plan.runs), already, progress) as bar:
                    for index, placement, outcomes in (ray.map_unordered(make_run, tasks, retries=execution.retries)
                                                       if batches else ()):
                        for run, outcome in zip(batches[index], outcomes, strict=True):
                            outcome = _placed(run, outcome, placement)
                            log = self._write_log(outcome)
                            writer.add(self._row(run, outcome, log))
                            bar.advance(outcome.status)
        finally:
            if writer is not None:
                writer.finish()
        return SweepResult(self.folder, plan, read_results(self.folder), time.perf_counter() - start)

    def task(self, run: PlannedRun) -> RunTask:
        """What a worker gets to make ``run``."""
        base, execution = self.plan.base, self.plan.spec.execution
        return RunTask(run.run_id, base.source, base.source_text, str(base.base_dir), run.overrides,
                       execution.mode, execution.logs)

    def _write_log(self, outcome: RunOutcome) -> str:
        if outcome.log is None:
            return ""
        relative = f"{RUNS}/{outcome.run_id}.mcap"
        staging = self.folder / f"{relative}.tmp"
        staging.write_bytes(outcome.log)
        staging.replace(self.folder / relative)
        return relative

    def _row(self, run: PlannedRun, outcome: RunOutcome, log: str) -> dict[str, Any]:
        values = {key: cell(run.values[key], kind) if key in run.values else None
                  for key, kind in self.value_types.items()}
        return {
            "run_id": run.run_id, "index": run.index, **values, "status": outcome.status,
            "message": outcome.message, "attempts": outcome.attempt, "wall_s": outcome.wall_s,
            "node_id": outcome.node_id, "node_ip": outcome.node_ip, "pid": outcome.pid, "built": outcome.built,
            "log": log, **metric_fields(outcome.metrics),
        }


@contextlib.contextmanager
def _folder_first(engine: Any, folder: Path) -> Iterator[Any]:
    """Enter ``engine`` with ``folder`` made for its Ray log; if Ray fails, remove what was made for it."""
    made = folder
    while not made.parent.exists():
        made = made.parent
    new = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    try:
        with engine as entered:
            yield entered
    except BaseException:
        if new and not any(p.name != RAY_LOG for p in folder.iterdir()):
            shutil.rmtree(made, ignore_errors=True)
        raise


def _empty() -> Any:
    from controller.metrics import RunMetrics

    return RunMetrics.empty()


def _placed(run: PlannedRun, outcome: Any, placement: Any) -> RunOutcome:
    from cosim.sweep.engine import Lost

    if isinstance(outcome, Lost):
        return RunOutcome(run.run_id, "lost", outcome.message, _empty(), float("nan"))
    return dataclasses.replace(outcome, node_id=placement.node_id, node_ip=placement.node_ip,
                               attempt=placement.attempt)


def _runs(record: Mapping[str, Any]) -> list[Any]:
    return [(run["run_id"], run["values"]) for run in record["runs"]]


def read_record(folder: str | Path) -> dict[str, Any]:
    """A sweep folder's ``sweep.json``: the spec, source, scenario, keys and runs as resolved."""
    path = Path(folder) / RESOLVED
    if not path.exists():
        raise ConfigError(f"{folder} is not a sweep folder (it has no {RESOLVED})")
    return json.loads(path.read_text(encoding="utf-8"))


def _resolved(plan: Plan) -> str:
    return jsonable.dumps({
        "spec": plan.spec.model_dump(mode="json"),
        "source": plan.base.source,
        "scenario": plan.base.resolved(),
        "keys": list(plan.keys),
        "runs": [{"run_id": r.run_id, "values": dict(r.values), "overrides": [list(o) for o in r.overrides],
                  "invalid": r.invalid} for r in plan.runs],
    }, indent=1)


def spec_toml(spec: SweepSpec) -> str:
    """``spec`` written as a sweep file (dotted keys quoted), for sweeps made from code."""
    lines = [f"scenario = {toml_value(spec.scenario)}"]
    if spec.grid:
        lines += ["", "[grid]", *(f"{toml_value(k)} = {toml_value(v)}" for k, v in spec.grid.items())]
    if spec.random is not None:
        lines += ["", "[random]", f"samples = {spec.random.samples}", f"seed = {spec.random.seed}"]
        lines += [f"{toml_value(k)} = {toml_value({d.kind: list(d.args)})}" for k, d in spec.random.keys.items()]
    execution = {k: v for k, v in spec.execution.model_dump().items() if v is not None}
    lines += ["", "[execution]", *(f"{k} = {toml_value(v)}" for k, v in execution.items())]
    return "\n".join(lines) + "\n"


def open_sweep(spec: SweepSpec | str | Path, *, given: str | None = None, resume: str | Path | None = None,
               root: str | Path | None = None) -> Sweep:
    """Plan ``spec`` (a :class:`SweepSpec` or a sweep file) and prepare its folder.

    Parameters
    ----------
    spec : SweepSpec, str or Path
        The sweep; a path is read with :func:`load_sweep`.
    given : str, optional
        The sweep file's text (default: the file's, or ``spec`` written as TOML).
    resume : path, optional
        An existing sweep folder to finish.
    root : path, optional
        Where new sweep folders go (default ``<[log] dir>/sweeps`` of the base scenario).

    Raises
    ------
    ConfigError
        A problem with the sweep file or any run's scenario (nothing has started).
    """
    if not isinstance(spec, SweepSpec):
        spec, given = load_sweep(spec)
    plan = make_plan(spec)
    if resume is not None:
        folder = Path(resume)
        if not (folder / RESOLVED).exists():
            raise ConfigError(f"{folder} is not a sweep folder (it has no {RESOLVED}); give the folder "
                              "cosim sweep printed, e.g. logs/sweeps/<sweep-id>")
    else:
        folder = Path(root if root is not None else Path(plan.base.log.dir) / "sweeps") / new_sweep_id()
    return Sweep(plan, folder, given if given is not None else spec_toml(spec))


def run_sweep(spec: SweepSpec | str | Path, *, workers: int | None = None, address: str | None = None,
              resume: str | Path | None = None, root: str | Path | None = None,
              runtime_env: dict[str, Any] | None = None, progress: bool = False) -> SweepResult:
    """Run a sweep on Ray and return its table: the Python API of ``cosim sweep``.

    Parameters
    ----------
    spec : SweepSpec, str or Path
        A sweep file or its spec (:func:`sweep_spec` builds one from code).
    workers : int, optional
        Local: the CPUs of the Ray started here (default: every core). Cluster: at most this
        many runs at once.
    address : str, optional
        An existing Ray cluster (``"HOST:6379"``, ``"ray://HOST:10001"``).
    resume, root : path, optional
        As for :func:`open_sweep`.
    runtime_env : dict, optional
        Ray's runtime environment for the workers.
    progress : bool
        Show the progress bar on stderr.

    Returns
    -------
    SweepResult
        ``.rows``: one dict per run (columns in :mod:`cosim.sweep.results`), ``.folder``.
    """
    sweep = open_sweep(spec, resume=resume, root=root)
    return sweep.run(workers=workers, address=address, runtime_env=runtime_env, progress=progress)


def sweep_spec(scenario: str, grid: Mapping[str, Sequence[Any]] | None = None,
               random: Mapping[str, Any] | None = None, **execution: Any) -> SweepSpec:
    """A sweep from code: ``sweep_spec("paper", {"run.x0": [[40, 40], [30, 45]]}, duration=0.3)``.

    ``random`` is the ``[random]`` table (``samples``, ``seed`` and the distributions);
    ``execution`` the ``[execution]`` keys.

    Raises
    ------
    ConfigError
        As the same sweep file would.
    """
    from pydantic import ValidationError

    from cosim.sweep.spec import problems

    document: dict[str, Any] = {"scenario": scenario, "execution": execution}
    if grid:
        document["grid"] = {k: list(v) for k, v in grid.items()}
    if random:
        document["random"] = dict(random)
    try:
        return SweepSpec.model_validate(jsonable.to_jsonable(document))
    except ValidationError as exc:
        raise ConfigError("\n".join(problems(exc))) from None
