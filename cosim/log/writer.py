"""Writing a run's MCAP log: :class:`LogWriter`, and :func:`write_closed_loop` for in-process runs.

One MCAP file per run. Each message type of :mod:`cosim.messages` has one channel whose
topic is its zenoh key, with the protobuf ``FileDescriptorSet`` as schema, so Rerun and
Foxglove decode the log natively. The writer stores the very bytes that travelled on
zenoh. Log times are integer ns from ``k * Ts`` (simulated time, not wall clock).

Crash safety: chunks are closed every ``chunk_duration_ns`` of simulated time (0.1 s
by default here, 1 s as the recorder writes: ``[log] chunk_duration``) or at ``chunk_bytes``
(1 MiB), whichever comes first, and pushed to the OS, so a writer killed with ``-9`` loses
at most the chunk in progress (the recorder closes each
chunk with :meth:`LogWriter.end_chunk` as soon as its last batch is written);
:func:`cosim.log.recover.recover` turns the rest into a valid file.

Metadata records written at open (``name: keys``):

- ``cosim.service.launch``: ``run_id``, ``start_time_ns`` and ``start_time`` (wall clock, UTC ISO
  8601), ``host``, ``platform``, ``python``, plus the caller's ``metadata`` items;
- ``cosim.scenario``: ``toml`` (the scenario as given) and ``resolved`` (as resolved, JSON);
- ``cosim.versions``: the versions of the packages that shaped the run.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import socket
import time
from collections.abc import Mapping
from importlib import metadata as _importlib_metadata
from types import TracebackType
from typing import TYPE_CHECKING, Any, BinaryIO

from mcap.writer import CompressionType, Writer

from cosim import jsonable, messages
from cosim.errors import LogError

if TYPE_CHECKING:
    from cosim.scenario import Scenario

#: The 8 bytes every MCAP file starts and ends with.
MAGIC = b"\x89MCAP0\r\n"
#: Metadata record names.
RUN_RECORD = "cosim.service.launch"
SCENARIO_RECORD = "cosim.scenario"
VERSIONS_RECORD = "cosim.versions"
#: Distributions whose versions are logged (``cosim.versions``).
PACKAGES = (
    "cosim-pmp", "numpy", "scipy", "casadi", "fmpy", "mcap", "mcap-protobuf-support",
    "protobuf", "rerun-sdk", "eclipse-zenoh", "matplotlib",
)
_RESERVED_RUN_KEYS = ("run_id", "start_time_ns", "start_time", "host", "platform", "python")


def package_versions() -> dict[str, str]:
    """Installed version of each of :data:`PACKAGES` (``"not installed"`` if absent)."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = _importlib_metadata.version(name)
        except _importlib_metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


class LogWriter:
    """Write one run's MCAP log; a context manager whose :meth:`finish` is idempotent.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mcap`` file to create (its parent directory is created).
    run_id : str
        The run id; channel topics are ``cosim/<run_id>/...``.
    metadata : mapping of str to str, optional
        Extra items for the ``cosim.service.launch`` record (e.g. ``mode``, ``plant``).
    scenario_toml : str
        The scenario as given (TOML text).
    scenario_resolved : str or mapping
        The scenario as resolved; a mapping is serialized to JSON, a str must be JSON.
    chunk_duration_ns : int
        Simulated time covered by one chunk [ns]; a killed writer loses at most this much.
    chunk_bytes : int
        Upper bound on the uncompressed size of a chunk [bytes].

    Notes
    -----
    The recorder should install SIGINT/SIGTERM handlers that call :meth:`finish`; after a
    ``kill -9`` use ``cosim recover``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        run_id: str,
        metadata: Mapping[str, str] | None = None,
        *,
        scenario_toml: str = "",
        scenario_resolved: str | Mapping[str, Any] = "",
        chunk_duration_ns: int = 100_000_000,
        chunk_bytes: int = 1 << 20,
    ) -> None:
        self.run_id = messages.check_run_id(run_id)
        self.path = os.fspath(path)
        if int(chunk_duration_ns) <= 0 or int(chunk_bytes) <= 0:
            raise LogError("chunk_duration_ns and chunk_bytes must be positive")
        self._chunk_duration_ns = int(chunk_duration_ns)
        run_record = _run_record(self.run_id, metadata)
        scenario_record = {"toml": str(scenario_toml), "resolved": _resolved_json(scenario_resolved)}

        parent = os.path.dirname(self.path)
        try:
            if parent:
                os.makedirs(parent, exist_ok=True)
            self._file: BinaryIO | None = open(self.path, "wb")
        except OSError as exc:
            raise LogError(f"cannot create log {self.path!r}: {exc.strerror}") from exc
        self._writer = Writer(self._file, chunk_size=int(chunk_bytes), compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"cosim/{package_versions()['cosim-pmp']}")
        schema_data = messages.file_descriptor_set()
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        for message_type in messages.LOGGED:
            schema_id = self._writer.register_schema(
                name=messages.full_name(message_type), encoding="protobuf", data=schema_data
            )
            self._channels[message_type] = self._writer.register_channel(
                topic=messages.key(self.run_id, message_type), message_encoding="protobuf", schema_id=schema_id
            )
            self._sequence[message_type] = 0
        self._writer.add_metadata(RUN_RECORD, run_record)
        self._writer.add_metadata(SCENARIO_RECORD, scenario_record)
        self._writer.add_metadata(VERSIONS_RECORD, package_versions())
        self._writer.flush()
        self._bucket: int | None = None
        self.counts: dict[str, int] = dict.fromkeys(messages.LOGGED, 0)

    def write(
        self, message_type: str, log_time_ns: int, payload: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Append one message: the serialized ``payload`` exactly as it travelled on zenoh.

        Parameters
        ----------
        message_type : str
            One of :data:`cosim.messages.LOGGED`, e.g. ``"Control"``.
        log_time_ns : int
            ``k * Ts`` of the sample [ns], >= 0.
        payload : bytes
            The protobuf bytes (not re-encoded here).
        publish_time_ns : int, optional
            Defaults to ``log_time_ns``.
        """
        if self._file is None:
            raise LogError(f"log {self.path!r} is finished; no more writes")
        channel_id = self._channels.get(message_type)
        if channel_id is None:
            raise LogError(f"unknown message type {message_type!r}; known: {', '.join(self._channels)}")
        log_time = int(log_time_ns)
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        if log_time < 0 or publish_time < 0:
            raise LogError(f"log and publish times must be >= 0 ns, got {log_time}, {publish_time}")
        # Close the chunk when simulated time enters a new bucket, so a crash loses at
        # most one bucket; a late message of an older bucket joins the current chunk.
        bucket = log_time // self._chunk_duration_ns
        if self._bucket is None:
            self._bucket = bucket
        elif bucket > self._bucket:
            self._writer.flush()
            self._bucket = bucket
        self._sequence[message_type] += 1
        self._writer.add_message(
            channel_id, log_time=log_time, data=bytes(payload), publish_time=publish_time,
            sequence=self._sequence[message_type] & 0xFFFFFFFF,
        )
        self.counts[message_type] += 1

    def end_chunk(self) -> None:
        """Close the chunk in progress now and push it to the OS (the recorder, after each batch).

        A writer killed afterwards loses nothing written so far.
        """
        if self._file is not None:
            self._writer.flush()

    def finish(self) -> None:
        """Write the summary and footer and close the file; later calls do nothing."""
        if self._file is None:
            return
        file, self._file = self._file, None
        try:
            self._writer.finish()
            file.flush()
            os.fsync(file.fileno())
        finally:
            file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.finish()


def run_metadata(scenario: Scenario, mode: str, **extra: str) -> dict[str, str]:
    """The ``cosim.run`` items every log of ``scenario`` carries (``mode``: how it ran).

    ``constraint_names`` (JSON) names the columns of the logged constraint values,
    ``output_names`` (JSON) those of the measurements, ``signal_names`` (JSON) a system
    plant's other component outputs; ``schema_version`` is :data:`cosim.messages.SCHEMA_VERSION`.
    """
    return {"scenario": scenario.name, "mode": mode, "Ts": repr(scenario.Ts),
            "constraint_names": jsonable.dumps(scenario.constraint_names),
            "schema_version": str(messages.SCHEMA_VERSION), "output_names": jsonable.dumps(scenario.output_names),
            "signal_names": jsonable.dumps(scenario.signal_names), **extra}


def _run_record(run_id: str, metadata: Mapping[str, str] | None) -> dict[str, str]:
    now_ns = time.time_ns()
    record = {
        "run_id": run_id,
        "start_time_ns": str(now_ns),
        "start_time": _dt.datetime.fromtimestamp(now_ns / 1e9, tz=_dt.UTC).isoformat(),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    for key, value in (metadata or {}).items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise LogError(f"metadata must map str to str, got {key!r}: {value!r}")
        if key in _RESERVED_RUN_KEYS:
            raise LogError(f"metadata key {key!r} is set by the writer; choose another name")
        record[key] = value
    return record


def _resolved_json(resolved: str | Mapping[str, Any]) -> str:
    if isinstance(resolved, Mapping):
        try:
            return jsonable.dumps(resolved, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise LogError(f"resolved scenario is not JSON-serializable: {exc}") from exc
    if resolved:
        try:
            json.loads(resolved)
        except json.JSONDecodeError as exc:
            raise LogError(f"resolved scenario must be JSON text: {exc}") from exc
    return str(resolved)


def write_closed_loop(path, run_id: str, Ts: float, run, *, metadata=None, scenario_toml: str = "",
                      scenario_resolved="") -> None:
    """Write an in-process run (a ``cosim.log.rows.RunLog`` that keeps its ``results``) as MCAP.

    The messages are those a zenoh run would carry for the same samples: states 0..K
    (the final state x_K too, uncontrolled), controls and horizons 0..K-1, one end-of-run;
    so ``cosim replay`` and ``cosim inspect`` treat both alike; with measurements and an
    estimator, the same ``PlantState.y`` and ``Estimate`` messages as the nodes send.
    """
    samples = len(run.results)
    measured, signalled = run.y.shape[1] > 0, run.signals.shape[1] > 0
    with LogWriter(path, run_id, metadata, scenario_toml=scenario_toml, scenario_resolved=scenario_resolved) as log:
        for k in range(samples + 1):
            t_ns = messages.sample_time_ns(k, Ts)
            held = None if k == 0 else run.u[k - 1]
            log.write("PlantState", t_ns, messages.plant_state(
                run_id, k, Ts, run.x[k], held_control=held, y=run.y[k] if measured else None,
                signals=run.signals[k] if signalled else None).SerializeToString())
            if k < samples:
                step = run.results[k]
                log.write("Control", t_ns, messages.control(run_id, k, Ts, step).SerializeToString())
                if run.estimates:
                    log.write("Estimate", t_ns, messages.estimate(run_id, k, Ts, run.estimates[k]).SerializeToString())
                log.write("HorizonSolution", t_ns, messages.horizon(run_id, k, Ts, step).SerializeToString())
        log.write("EndOfRun", messages.sample_time_ns(samples, Ts),
                  messages.end_of_run(run_id, samples, True, "completed", f"completed {samples} samples",
                                      "closed_loop").SerializeToString())
