"""The MCAP log: round trips through the mcap library's own reader, crash safety, errors."""
from __future__ import annotations

import dataclasses

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from synthetic_log import CENTER, RADIUS, RESOLVED, TOML, payloads, synth, write_run

from cosim import messages
from cosim.cli import main as cli
from cosim.errors import LogError, TruncatedLogError
from cosim.inprocess import simulate
from cosim.log.inspect import summarize
from cosim.log.reader import read_log
from cosim.log.recover import recover
from cosim.log.regions import disks
from cosim.log.writer import MAGIC, RUN_RECORD, SCENARIO_RECORD, VERSIONS_RECORD, LogWriter
from cosim.scenario import load_scenario, scenario_from_mapping

pytestmark = pytest.mark.process

SYNTH = Path(__file__).with_name("synthetic_log.py")


@pytest.fixture(scope="module")
def run300():
    return synth(300)


@pytest.fixture(scope="module")
def log300(tmp_path_factory, run300):
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_run(str(path), run300)
    return path


def test_round_trip_bytes_and_fields_with_mcap_reader(tmp_path, run300):
    path = tmp_path / "rt.mcap"
    sent = []
    with LogWriter(path, "rt", {"mode": "lockstep"}, scenario_toml=TOML, scenario_resolved=RESOLVED) as log:
        for k in range(run300.t_ns.size):
            for message_type, t_ns, payload in payloads(run300, "rt", k):
                log.write(message_type, t_ns, payload, publish_time_ns=t_ns + 7)
                sent.append((message_type, t_ns, payload))
    with open(path, "rb") as file:
        reader = make_reader(file, decoder_factories=[DecoderFactory()])
        got = list(reader.iter_decoded_messages(log_time_order=False))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert len(got) == len(sent)
    for (message_type, t_ns, payload), (schema, channel, message, decoded) in zip(sent, got, strict=True):
        assert message.data == payload  # the very bytes, not re-encoded
        assert (message.log_time, message.publish_time) == (t_ns, t_ns + 7)
        assert schema.name == messages.full_name(message_type) and schema.encoding == "protobuf"
        assert schema.data == messages.file_descriptor_set()
        assert channel.topic == messages.key("rt", message_type) and channel.message_encoding == "protobuf"
        assert decoded.SerializeToString() == payload
    decoded_controls = [d for s, _, _, d in got if s.name == "cosim.Control"]
    np.testing.assert_array_equal([list(d.u) for d in decoded_controls], run300.u)
    assert meta[RUN_RECORD]["run_id"] == "rt" and meta[RUN_RECORD]["mode"] == "lockstep"
    assert int(meta[RUN_RECORD]["start_time_ns"]) > 0 and meta[RUN_RECORD]["host"]
    assert meta[SCENARIO_RECORD]["toml"] == TOML
    assert json.loads(meta[SCENARIO_RECORD]["resolved"]) == RESOLVED
    assert meta[VERSIONS_RECORD]["mcap"].startswith("1.")


def test_read_log_equals_what_was_written(log300, run300):
    log = read_log(log300)
    np.testing.assert_array_equal(log.k, np.arange(300))
    np.testing.assert_array_equal(log.t_ns, run300.t_ns)
    for name in ("x", "x_ref", "u", "constraint", "horizon_t", "x_hat", "lam", "u_hat"):
        np.testing.assert_array_equal(getattr(log, name), getattr(run300, name), err_msg=name)
    np.testing.assert_array_equal(log.solve_time, run300.solve_time_ns * 1e-9)
    assert log.status.tolist() == run300.status
    np.testing.assert_array_equal(log.fallback, np.array(run300.status) != "converged")
    np.testing.assert_array_equal(log.deadline_miss, np.arange(300) % 97 == 5)
    np.testing.assert_array_equal(log.iterations, 3 + np.arange(300) % 5)
    assert log.state_names == ("prey", "predator") and log.input_names == ("u_prey", "u_predator")
    assert log.run_id == "synth" and log.Ts == pytest.approx(1e-3, rel=1e-12)
    assert log.end is not None and log.end.samples == 300 and log.end.ok
    assert log.counts[messages.key("synth", "Control")] == 300
    [(center, radius)] = disks(log)
    np.testing.assert_array_equal(center, CENTER)
    assert radius == RADIUS


def test_chunks_hold_at_most_100_ms_of_samples(log300):
    with open(log300, "rb") as file:
        summary = make_reader(file).get_summary()
    assert len(summary.chunk_indexes) == 3  # 300 samples at 1 ms -> three 0.1 s chunks
    for chunk in summary.chunk_indexes:
        assert chunk.message_end_time - chunk.message_start_time < 100_000_000
        assert chunk.compression == "zstd"


def test_inspect_numbers_match_an_independent_computation(log300, run300, capsys):
    s = summarize(read_log(log300))
    m = s.metrics
    assert s.samples == 300 and s.duration == pytest.approx(0.299) and m.samples == 300
    assert m.tracking_error == pytest.approx(np.mean(np.hypot(*(run300.x - run300.x_ref).T)), rel=1e-12)
    assert m.constraint_margin == pytest.approx(-run300.constraint.max(), rel=1e-12)
    assert m.solve_time.p99 == pytest.approx(np.percentile(run300.solve_time_ns, 99) * 1e-9, rel=1e-12)
    assert m.solve_time.max == pytest.approx(run300.solve_time_ns.max() * 1e-9)
    assert m.fallbacks == sum(st != "converged" for st in run300.status)
    assert m.deadline_misses == int(np.sum(np.arange(300) % 97 == 5))
    assert cli(["inspect", str(log300), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["samples"] == 300 and printed["channels"][messages.key("synth", "HorizonSolution")] == 300


def test_writer_finish_is_idempotent_and_refuses_late_writes(tmp_path):
    log = LogWriter(tmp_path / "a" / "b.mcap", "idem")
    log.finish()
    log.finish()
    with pytest.raises(LogError, match="finished"):
        log.write("Control", 0, b"")
    assert read_metadata_names(tmp_path / "a" / "b.mcap") == {RUN_RECORD, SCENARIO_RECORD, VERSIONS_RECORD}
    with pytest.raises(LogError, match="set by the writer"):
        LogWriter(tmp_path / "c.mcap", "x", {"run_id": "other"})
    with pytest.raises(LogError, match="JSON"):
        LogWriter(tmp_path / "d.mcap", "x", scenario_resolved="{not json")
    with LogWriter(tmp_path / "e.mcap", "x") as w, pytest.raises(LogError, match="unknown message type"):
        w.write("Nope", 0, b"")


def read_metadata_names(path):
    with open(path, "rb") as file:
        return {m.name for m in make_reader(file).iter_metadata()}


def test_bad_logs_get_clear_errors(tmp_path, log300):
    with pytest.raises(LogError, match="no such log"):
        read_log(tmp_path / "missing.mcap")
    text = tmp_path / "text.mcap"
    text.write_text("hello")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_log(text)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log300.read_bytes()[:-100])
    with pytest.raises(TruncatedLogError, match="cosim recover"):
        read_log(cut)
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as file:
        writer = Writer(file)
        writer.start()
        schema = writer.register_schema("other.Thing", "jsonschema", b"{}")
        channel = writer.register_channel("/thing", "json", schema)
        writer.add_message(channel, log_time=0, data=b"{}", publish_time=0)
        writer.finish()
    with pytest.raises(LogError, match="no cosim messages"):
        read_log(foreign)
    assert cli(["inspect", str(cut)]) == 2


def _kill_writer(tmp_path, samples: int, hold: bool, stop_at: int | None = None):
    path = tmp_path / "killed.mcap"
    args = [sys.executable, str(SYNTH), str(path), str(samples)] + (["--hold"] if hold else [])
    child = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    last = -1
    try:
        for line in child.stdout:
            if line.strip() == "written":
                break
            last = int(line)
            if stop_at is not None and last >= stop_at:
                break
    finally:
        child.kill()  # SIGKILL: no finish(), no flush
        child.wait(timeout=10)
        child.stdout.close()
    return path, last


def test_kill9_then_recover_loses_at_most_the_last_chunk(tmp_path):
    path, _ = _kill_writer(tmp_path, 350, hold=True)
    with pytest.raises(TruncatedLogError):
        read_log(path)
    fixed = tmp_path / "fixed.mcap"
    assert cli(["recover", str(path), str(fixed)]) == 0
    log = read_log(fixed)
    # samples 0-299 sit in three complete 0.1 s chunks; 300-349 were in the open one
    np.testing.assert_array_equal(log.k, np.arange(300))
    reference = synth(350)
    np.testing.assert_array_equal(log.x, reference.x[:300])
    np.testing.assert_array_equal(log.lam, reference.lam[:300])
    assert log.run_id == "killed" and log.state_names == ("prey", "predator")
    report = recover(path, tmp_path / "again.mcap")
    assert not report.complete and report.messages == 900
    assert set(report.metadata) == {RUN_RECORD, SCENARIO_RECORD, VERSIONS_RECORD}


def test_salvage_reads_what_a_killed_writer_left_and_equals_the_recovered_file(tmp_path):
    path, _ = _kill_writer(tmp_path, 350, hold=True)
    salvaged = read_log(path, salvage=True)
    assert salvaged.truncated and salvaged.samples == 300  # three complete 0.1 s chunks
    recover(path, tmp_path / "fixed.mcap")
    fixed = read_log(tmp_path / "fixed.mcap")
    assert not fixed.truncated and fixed.metadata == salvaged.metadata
    np.testing.assert_array_equal(salvaged.x, fixed.x)
    np.testing.assert_array_equal(salvaged.u, fixed.u)


def test_a_damaged_chunk_names_cosim_recover_and_salvage_keeps_the_chunks_before_it(tmp_path, log300):
    data = bytearray(log300.read_bytes())
    # Flip a byte in the middle of the file: some chunk's CRC (or compression) no longer holds.
    middle = len(data) // 2
    data[middle] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogError, match=r"damaged.*cosim recover .* FIXED\.mcap"):
        read_log(bad)
    salvaged = read_log(bad, salvage=True)
    assert salvaged.truncated and 0 < salvaged.samples < 300
    good = read_log(log300)
    np.testing.assert_array_equal(salvaged.x, good.x[: salvaged.samples])


def test_kill9_while_writing_keeps_every_complete_chunk(tmp_path):
    path, last = _kill_writer(tmp_path, 3000, hold=False, stop_at=450)
    report = recover(path, tmp_path / "fixed.mcap")
    log = read_log(tmp_path / "fixed.mcap")
    n = log.samples
    np.testing.assert_array_equal(log.k, np.arange(n))  # a prefix, no holes
    assert n % 100 == 0 and n >= (last // 100) * 100  # whole chunks, all but the open one
    assert report.counts[messages.key("killed", "PlantState")] == n


def test_recover_of_a_complete_log_copies_it(tmp_path, log300):
    report = recover(log300, tmp_path / "copy.mcap")
    assert report.complete and report.bytes_salvaged == report.bytes_total
    a, b = read_log(log300), read_log(tmp_path / "copy.mcap")
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    assert a.metadata == b.metadata and a.end == b.end
    with pytest.raises(LogError, match="new file"):
        recover(log300, log300)


@pytest.fixture(scope="module")
def small_log_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("small") / "small.mcap"
    write_run(str(path), synth(30))
    return path.read_bytes()


@settings(max_examples=60, deadline=2000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_corrupt_files_raise_log_errors(small_log_bytes, tmp_path, data):
    blob = bytearray(small_log_bytes)
    for _ in range(data.draw(st.integers(1, 8))):
        position = data.draw(st.integers(0, len(blob) - 1))
        blob[position] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        blob = blob[: data.draw(st.integers(0, len(blob)))]
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(blob))
    try:
        log = read_log(path)
    except LogError:
        pass
    else:
        assert log.samples <= 30
    try:
        recover(path, tmp_path / "fixed.mcap")
    except LogError:
        pass


@settings(max_examples=40, deadline=2000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(garbage=st.lists(st.binary(max_size=64), min_size=1, max_size=6), kind=st.sampled_from(list(messages.SCHEMA)))
def test_malformed_payloads_raise_log_errors(tmp_path, garbage, kind):
    path = tmp_path / "garbage.mcap"
    with LogWriter(path, "garbage") as log:
        for i, payload in enumerate(garbage):
            log.write(kind, i * 1_000_000, payload)
    try:
        result = read_log(path)
    except LogError:
        return
    # bytes that happen to parse as the message are data, not damage
    assert result.samples <= len(garbage)


def test_rerun_mcap_convert_decodes_our_fields(tmp_path, log300):
    import rerun.chunk as rrc

    out = tmp_path / "converted.rrd"
    done = subprocess.run(["rerun", "mcap", "convert", str(log300), "-o", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    columns: dict[str, list] = {}
    for chunk in rrc.RrdReader(str(out)).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":message"):
                columns.setdefault(name, []).extend(batch.column(name).to_pylist())
    controls = [row[0] for row in columns["cosim.Control:message"]]
    assert len(controls) == 300
    assert sorted(c["k"] for c in controls) == list(range(300))
    first = min(controls, key=lambda c: c["k"])
    assert first["u"] == list(synth(1).u[0]) and first["status"] in ("converged", "max_iterations")
    horizons = [row[0] for row in columns["cosim.HorizonSolution:message"]]
    assert len(horizons) == 300 and len(horizons[0]["lam"]) == 22


@pytest.mark.parametrize("name", ["paper", "paper_keepout"])  # a Gaussian penalty; a keep-out constraint
def test_names_and_disk_come_from_the_shipped_scenario(tmp_path, run300, name):
    from cosim.scenario import load_scenario

    scenario = load_scenario(name)  # the paper's example
    path = tmp_path / "paper.mcap"
    with LogWriter(path, "paper", scenario_toml="x0 = [40, 40]", scenario_resolved=scenario.resolved()) as log:
        for k in range(5):
            for message_type, t_ns, payload in payloads(run300, "paper", k):
                log.write(message_type, t_ns, payload)
    run = read_log(path)
    assert run.state_names == tuple(scenario.state_names) and run.input_names == tuple(scenario.input_names)
    [(center, radius)] = disks(run)
    np.testing.assert_array_equal(center, [100.0, 51.5])
    assert radius == 5.0


def test_inspect_shows_the_scenario_as_run_which_loads_back_as_that_scenario(tmp_path, capsys):
    scenario = load_scenario("paper", {"plant": "fmu:builtin:lotka_volterra", "run.mode": "realtime",
                                       "run.duration": 0.005})
    path = simulate(scenario).save(tmp_path / "swapped.mcap")
    summary = summarize(read_log(path))
    assert 'kind = "fmu"' in summary.scenario and 'mode = "realtime"' in summary.scenario
    assert 'kind = "python"' in summary.scenario_given and 'mode = "lockstep"' in summary.scenario_given
    again = scenario_from_mapping(tomllib.loads(summary.scenario), base_dir=tmp_path, name="paper")
    assert again.resolved() == scenario.resolved()
    assert cli(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "scenario (as run: resolved)" in out and 'path = "builtin:lotka_volterra"' in out


def test_read_log_gives_what_simulate_gives(tmp_path):
    # an estimator too, so that the measured and estimated columns are compared as well
    res = simulate(load_scenario("paper_noise_ekf", {"run.duration": 0.05}))
    log = read_log(res.save(tmp_path / "run.mcap"))
    K = len(res.u)
    assert K == 50 and log.samples == K + 1 and type(log) is type(res)
    assert log.x.shape == (K + 1, 2) and log.u.shape == (K, 2) and log.solve_time.shape == (K,)
    assert log.lam.shape == (K, res.results[0].t.size, 2)  # the whole horizon
    # One shape and the same values, array for array: the same run, written and read. Only the
    # clocks differ: the log has the wall time of each state's publication, not the optimizer's.
    for f in dataclasses.fields(log):
        mine, read = getattr(res, f.name), getattr(log, f.name)
        if f.name in ("wall_time_ns", "optimizer_time", "results", "estimates", "metadata"):
            continue
        if isinstance(mine, np.ndarray):
            assert mine.dtype == read.dtype, f.name
            np.testing.assert_array_equal(read, mine, err_msg=f.name)
        else:
            assert read == mine, f.name
    assert np.isfinite(log.solve_time).all() and np.isnan(log.optimizer_time).all()
    assert (log.wall_time_ns > 0).all() and (res.wall_time_ns == 0).all()
    assert log.metrics == res.metrics
    # one row per sample k for views: the final state's row has no control
    rows = log.by_row()
    assert rows.u.shape == (K + 1, 2) and np.isnan(rows.u[K]).all() and rows.status[K] == "" and rows.x is log.x


def _chunk_offsets(data: bytes) -> list[int]:
    """Where each chunk record starts, by the records' framing (opcode, uint64 length)."""
    offsets, position = [], len(MAGIC)
    while position + 9 <= len(data) and data[position] != 0x02:  # up to the footer
        if data[position] == 0x06:
            offsets.append(position)
        position += 9 + int.from_bytes(data[position + 1:position + 9], "little")
    return offsets


def test_recover_keeps_every_intact_chunk_after_a_damaged_one_and_names_the_range_lost(tmp_path, capsys):
    good = tmp_path / "good.mcap"
    write_run(str(good), synth(1000))  # ten chunks of 0.1 s, 100 samples each
    data = bytearray(good.read_bytes())
    chunks = _chunk_offsets(bytes(data))
    assert len(chunks) == 10
    data[(chunks[5] + chunks[6]) // 2] ^= 0xFF  # one flipped byte inside chunk 5's compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    fixed = tmp_path / "fixed.mcap"
    assert cli(["recover", str(bad), str(fixed)]) == 0
    out = capsys.readouterr().out
    assert "lost a damaged chunk: messages logged at t = 0.5-0.599 s (bytes " in out and "every intact chunk after" in out
    log, whole = read_log(fixed), read_log(good)
    kept = np.r_[0:500, 600:1000]
    np.testing.assert_array_equal(log.k, kept)  # chunks 6-9 kept, after the damaged one
    np.testing.assert_array_equal(log.x, whole.x[kept])
    np.testing.assert_array_equal(log.x_hat, whole.x_hat[kept])
    assert log.end == whole.end and log.metadata == whole.metadata
    [lost] = recover(bad, tmp_path / "again.mcap").lost
    assert (lost.start_byte, lost.start_ns, lost.end_ns) == (chunks[5], 500_000_000, 599_000_000)


def test_read_log_reads_a_file_once_also_when_it_salvages(tmp_path, log300, monkeypatch):
    import builtins

    opened = []
    real_open = builtins.open

    def counting_open(file, *args, **kwargs):
        opened.append(str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", counting_open)
    log = read_log(log300)
    assert opened.count(str(log300)) == 1 and log.samples == 300 and not log.truncated
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log300.read_bytes()[:-100])  # no footer: refused without salvage, read once with it
    opened.clear()
    salvaged = read_log(cut, salvage=True)
    assert opened.count(str(cut)) == 1 and salvaged.truncated and salvaged.samples == 300
