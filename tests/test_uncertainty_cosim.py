"""Noise, disturbances, delay and the EKF over zenoh: three node processes equal the in-process loop bit
for bit; one seed twice gives identical logs, another seed another; logs of schema version 1 still read."""
from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
from mcap.writer import Writer

import cosim
from cosim import messages
from cosim.log.reader import read_log

pytestmark = pytest.mark.process

OVERRIDES = {
    "run.duration": 0.05,
    "plant.measurement": {"outputs": ["predator"], "delay": 2},
    "plant.noise": {"std": [0.5], "seed": 3},
    "plant.disturbance": [
        {"target": "u_prey", "shape": "step", "value": 0.2, "at": 0.02},
        {"target": "dx:predator", "shape": "white", "value": 2.0},
    ],
}


@pytest.fixture(scope="module")
def scenario():
    return cosim.load_scenario("paper_predator_ekf", overrides=OVERRIDES)


@pytest.fixture(scope="module")
def reference(scenario):
    return cosim.simulate(scenario)


def test_lockstep_over_zenoh_equals_the_in_process_loop_bit_for_bit(scenario, reference, tmp_path):
    summary = cosim.run(scenario.with_overrides({"log.path": str(tmp_path / "run.mcap")}))
    assert summary.ok, summary
    log = read_log(summary.log)
    K = len(reference.u)
    assert np.array_equal(log.x, reference.x)
    assert np.array_equal(log.y, reference.y)
    assert np.array_equal(log.u[:K], reference.u)
    assert np.array_equal(log.x_est[:K], reference.x_est)
    assert np.array_equal(log.p_diag[:K], np.array([e.p_diag for e in reference.estimates]))
    assert np.array_equal(log.innovation[:K], np.array([e.innovation for e in reference.estimates]))
    assert log.schema_version == messages.SCHEMA_VERSION and log.output_names == ("predator",)
    # The in-process log holds the same.
    saved = read_log(reference.save(tmp_path / "inprocess.mcap"))
    for name in ("x", "y", "u", "x_est", "p_diag", "innovation"):
        assert np.array_equal(getattr(saved, name), getattr(log, name), equal_nan=True), name


def test_the_controller_nodes_logged_solve_time_covers_the_estimators_update(scenario, tmp_path):
    # The node's clock runs from the state's receipt to the command: the EKF's update is inside it.
    # Called through CasADi the EKF takes several times the solve (benchmarks/estimator.txt), so
    # a solve time that left the estimator out would fall below the estimator's own time.
    slow = scenario.with_overrides({"controller.estimator.implementation": "casadi",
                                    "log.path": str(tmp_path / "run.mcap")})
    summary = cosim.run(slow)
    assert summary.ok, summary
    log = read_log(summary.log)
    K = len(log.k) - 1
    assert np.all(log.estimate_time[:K] > 0)
    assert np.all(log.solve_time[:K] > log.estimate_time[:K]), np.flatnonzero(log.solve_time[:K] <= log.estimate_time[:K])


def test_one_seed_twice_is_identical_and_another_seed_differs(scenario, reference):
    again = cosim.simulate(scenario)
    other = cosim.simulate(scenario.with_overrides({"plant.noise.seed": 4}))
    assert np.array_equal(again.x, reference.x) and np.array_equal(again.y, reference.y)
    assert np.array_equal(again.x_est, reference.x_est)
    assert not np.array_equal(other.y, reference.y) and not np.array_equal(other.x, reference.x)


def test_the_controller_receives_the_measurement_of_d_samples_before(reference):
    x, y = reference.x, reference.y
    noise = y[2:, 0] - x[:-2, 1]  # y_k = x2_{k-2} + v_{k-2}
    assert np.all(np.abs(noise) < 5 * 0.5) and np.std(noise) > 0.1
    assert np.array_equal(y[:2], np.repeat(y[:1], 2, axis=0))


def test_a_log_of_schema_version_1_still_reads(tmp_path):
    # The schema before version 2: today's without PlantState.y and .signals, and the Estimate message.
    schema = {name: [f for f in fields if f[0] not in ("y", "signals")] for name, fields in messages.SCHEMA.items()
              if name != "Estimate"}
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    proto = messages._file_descriptor(schema)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    state_class = message_factory.GetMessageClass(pool.FindMessageTypeByName("cosim.PlantState"))
    buffer = io.BytesIO()
    writer = Writer(buffer)
    writer.start()
    schema_data = descriptor_pb2.FileDescriptorSet(file=[proto]).SerializeToString()
    schema_id = writer.register_schema("cosim.PlantState", "protobuf", schema_data)
    channel = writer.register_channel("cosim/old/plant/state", "protobuf", schema_id)
    for k in range(3):
        state = state_class(run_id="old", k=k, t_ns=k * 1_000_000, x=[40.0 + k, 41.0])
        writer.add_message(channel, log_time=k * 1_000_000, data=state.SerializeToString(), publish_time=k * 1_000_000)
    writer.finish()
    path = tmp_path / "old.mcap"
    path.write_bytes(buffer.getvalue())
    log = read_log(path)
    assert log.schema_version == 1
    assert np.array_equal(log.x, [[40.0, 41.0], [41.0, 41.0], [42.0, 41.0]])
    # states only: y is state-side (3 rows); x_est is control-side, which ends before the final state
    assert log.y.shape == (3, 0) and log.x_est.shape == (2, 0) and log.output_names == ()
    assert log.signals.shape == (3, 0) and log.signal_names == ()


def test_cosim_check_refuses_a_bad_uncertainty_before_anything_starts(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "check", "paper", "--set", "plant.measurement.delay=-1"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
    )
    assert done.returncode == 2
    assert "[plant.measurement] delay must be an integer number of samples >= 0, got int -1" in done.stderr
    assert not (tmp_path / "logs").exists()


def test_replay_shows_true_measured_and_estimated_states_together(reference, tmp_path):
    import rerun.chunk as rrc

    from cosim.cli import main as cli

    log_path = reference.save(tmp_path / "run.mcap", run_id="ekf")
    out = tmp_path / "run.rrd"
    assert cli(["replay", str(log_path), "--save", str(out)]) == 0
    rows: dict[str, int] = {}
    values: dict[str, dict[int, list]] = {}
    for chunk in rrc.RrdReader(str(out)).store().stream().to_chunks():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if "Scalars:scalars" in batch.schema.names:
            values.setdefault(chunk.entity_path, {}).update(zip(batch.column("sample").to_pylist(),
                                                                batch.column("Scalars:scalars").to_pylist()))
    K = len(reference.x)
    for entity in ("state", "measured", "estimate", "estimation_error", "phase/estimate"):
        assert rows[f"/ekf/{entity}"] == K, entity
    estimate = np.array([values["/ekf/estimate"][k] for k in range(K - 1)])
    np.testing.assert_array_equal(estimate, reference.x_est)
    np.testing.assert_array_equal(np.array([values["/ekf/measured"][k] for k in range(K)]), reference.y)


def test_inspect_reports_both_parameter_sets_and_the_estimation_errors(reference, tmp_path):
    from controller.estimator import EstimationErrors
    from cosim.log.inspect import format_summary, summarize

    summary = summarize(read_log(reference.save(tmp_path / "run.mcap")))
    assert summary.parameters == {"plant": {"alpha": 0.2625, "beta": 0.25, "gamma": 0.008, "delta": 0.008},
                                  "controller": {"alpha": 0.25, "beta": 0.25, "gamma": 0.008, "delta": 0.008}}
    estimates = reference.estimates
    expected = EstimationErrors.of(reference.x[:-1], reference.x_est, np.array([e.p_diag for e in estimates]),
                                   ("prey", "predator"))
    assert summary.estimation == expected
    e = reference.x_est - reference.x[:-1]
    np.testing.assert_allclose(expected.rms, np.sqrt(np.mean(e**2, axis=0)), rtol=1e-12)
    text = format_summary(summary)
    assert "measured          predator; noise std [0.5] (seed 3); 2 samples late" in text
    assert f"  prey            rms {expected.rms[0]:.4g}" in text


def test_the_run_summary_names_the_plants_and_the_controllers_parameters(scenario):
    from cosim.scenario.build import check_plant

    line = check_plant(scenario)
    assert line.startswith("Python model plants.lotka_volterra:LotkaVolterra params {'alpha': 0.2625")
    assert "controller's model params {'alpha': 0.25," in line


def test_real_time_mode_applies_the_same_noise_and_delay_in_samples(scenario, tmp_path):
    from plants.uncertainty import NOISE_STREAM, stream

    realtime = scenario.with_overrides({"run.mode": "realtime", "run.duration": 0.2, "plant.disturbance": [],
                                        "log.path": str(tmp_path / "rt.mcap")})
    summary = cosim.run(realtime)
    assert summary.ok, summary
    log = read_log(summary.log)
    # y_k = x2_{k-2} + v_{k-2}, v from the noise stream in sample order, whatever the pacing did.
    v = 0.5 * stream(3, NOISE_STREAM).standard_normal((log.samples, 1))[:, 0]
    measured = log.x[:, 1] + v
    np.testing.assert_array_equal(log.y[2:, 0], measured[:-2])
    np.testing.assert_array_equal(log.y[:2, 0], measured[[0, 0]])
