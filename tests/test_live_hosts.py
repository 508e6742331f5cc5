"""``cosim run --listen`` on one host, ``cosim view`` joining it from another, as printed.

Uses the ``hosts`` fixture of ``conftest.py`` (two network namespaces joined by a veth pair;
skipped with its reason where namespaces cannot be made) and the suite's credentials
(``creds``). ``cosim run`` runs in namespace B, listening on B's address; the test reads the join command from the block it
prints before the first sample and runs it in namespace A. The viewer must show every sample,
the run's log must equal a run without a viewer in every message but the wall-clock fields,
and a viewer with a wrong password must be told so in one line while the run still waits.
"""
from __future__ import annotations

import shlex
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from credentials import secured_scenario
from helpers import HOST_B
from viewing import rrd_columns

from cosim.log.reader import iter_decoded, read_log

pytestmark = pytest.mark.process

DURATION = 0.3
#: Fields set from a wall clock (publication times, solve times, the estimator's step time)
#: and the run id, which differs between two runs.
UNEQUAL_FIELDS = ("run_id", "wall_time_ns", "solve_time_ns", "time_ns")


class _Run:
    """``cosim run`` in a namespace: its output (stderr, then the summary) read on a thread, the
    join command it prints."""

    def __init__(self, ns: str, args: list[str]) -> None:
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "cosim.cli", "run", *args],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.lines: list[str] = []
        self.joined = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if "follow it live:" in line:
                self.joined.set()
        self.joined.set()

    def join_command(self) -> list[str]:
        """The printed ``cosim view ...`` command, as argv for this interpreter."""
        assert self.joined.wait(60), self.lines
        printed = [line for line in self.lines if "follow it live:" in line]
        assert printed, self.lines
        argv = shlex.split(printed[0].split("follow it live:", 1)[1])
        assert argv[:2] == ["cosim", "view"], argv
        return [sys.executable, "-m", "cosim.cli", *argv[1:]]

    def finish(self, timeout: float = 120) -> int:
        try:
            self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self._thread.join(5)
        return self.proc.returncode


def _messages(log: Path) -> list[tuple[str, int, bytes]]:
    """(message type, log time, message without :data:`UNEQUAL_FIELDS`) of every cosim message."""
    out = []
    for schema, _, message, decoded in iter_decoded(log):
        if decoded is None:
            continue
        for name in UNEQUAL_FIELDS:
            if name in decoded.DESCRIPTOR.fields_by_name:
                decoded.ClearField(name)
        out.append((schema.name, message.log_time, decoded.SerializeToString(deterministic=True)))
    return sorted(out)


def test_a_viewer_on_another_host_joins_cosim_run_with_the_printed_command(tmp_path, hosts):
    a, b = hosts["plant"], hosts["recorder"]
    live_log, ref_log, live = tmp_path / "live.mcap", tmp_path / "ref.mcap", tmp_path / "live.rrd"
    run = _Run(b, ["--duration", str(DURATION), "--listen", HOST_B, "--from-start", "--log", str(live_log)])
    try:
        command = run.join_command()
        assert all(e.startswith(f"tcp/{HOST_B}:") for e in command[command.index("--connect") + 1::2]), command
        viewer = subprocess.run(["ip", "netns", "exec", a, *command, "--save", str(live), "--timeout", "60"],
                                capture_output=True, text=True, timeout=120)
    finally:
        code = run.finish()
    assert code == 0, run.lines[-10:]
    assert viewer.returncode == 0, viewer.stderr[-800:]
    block = run.lines[:run.lines.index(next(line for line in run.lines if "follow it live:" in line)) + 1]
    assert [line.split()[0] for line in block[1:4]] == ["recorder", "controller", "plant"], block
    # A run of the same scenario without a viewer, on this host's loopback.
    subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--duration", str(DURATION), "--log", str(ref_log)],
                   check=True, capture_output=True, text=True, timeout=120)
    logged = read_log(live_log)
    temporal, _ = rrd_columns(live)
    state = temporal[f"/{logged.run_id}/state"]
    assert state["sample"] == logged.k.tolist() == list(range(int(round(DURATION / logged.Ts)) + 1))
    np.testing.assert_array_equal(np.array(state["Scalars:scalars"]), logged.x)
    ours, ref = _messages(live_log), _messages(ref_log)
    assert len(ours) >= 3 * (logged.samples - 1) and len(ours) == len(ref) and ours == ref


def test_a_viewer_with_a_wrong_password_is_told_in_one_line_while_the_run_still_waits(tmp_path, hosts, creds):
    a, b = hosts["plant"], hosts["recorder"]
    barrier_s = 30.0
    right, wrong = (secured_scenario(tmp_path / f"{which}.toml", creds, tls=False, wrong_password=which == "wrong",
                                     timeout_s=barrier_s) for which in ("right", "wrong"))
    run = _Run(b, [str(right), "--duration", str(DURATION), "--listen", HOST_B, "--from-start",
                   "--log", str(tmp_path / "run.mcap")])
    try:
        command = run.join_command()
        assert command[-2:] == ["--scenario", str(right)], command
        command[-1] = str(wrong)
        viewer = subprocess.Popen(["ip", "netns", "exec", a, *command, "--save", str(tmp_path / "x.rrd"),
                                   "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # A generous cap, yet short of the nodes' barrier (30 s): they still wait for a viewer.
        _, err = viewer.communicate(timeout=25)
        still_waiting = run.proc.poll() is None
    finally:
        run.proc.terminate()
        run.finish()
    assert viewer.returncode != 0
    # Only the refusal, unless the viewer was up before the nodes listened (then it said so first).
    lines = [line for line in err.strip().splitlines() if not line.startswith("viewer: nothing listens on")]
    assert len(lines) == 1 and lines[0].startswith("cosim view: error: viewer: tcp/10.231.7.2:"), err
    assert "refused the zenoh handshake: wrong user or password (user 'cosim'" in lines[0], err
    assert ".rs:" not in err
    assert still_waiting, run.lines[-5:]


def test_a_viewer_on_another_host_joins_a_run_over_tls_with_a_password(tmp_path, hosts, creds):
    a, b = hosts["plant"], hosts["recorder"]
    scenario = secured_scenario(tmp_path / "secure.toml", creds, timeout_s=30.0)
    live_log, live = tmp_path / "live.mcap", tmp_path / "live.rrd"
    run = _Run(b, [str(scenario), "--duration", str(DURATION), "--listen", HOST_B, "--from-start",
                   "--log", str(live_log)])
    try:
        command = run.join_command()
        assert command[-2:] == ["--scenario", str(scenario)], command
        assert all(e.startswith(f"tls/{HOST_B}:") for e in command[command.index("--connect") + 1:-2:2]), command
        viewer = subprocess.Popen(["ip", "netns", "exec", a, *command, "--save", str(live), "--timeout", "60"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _, err = viewer.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            viewer.kill()
            _, err = viewer.communicate()
    finally:
        code = run.finish()
    assert code == 0 and viewer.returncode == 0, "\n".join(run.lines[-12:]) + "\n" + err[-1500:]
    logged = read_log(live_log)
    state = rrd_columns(live)[0][f"/{logged.run_id}/state"]
    assert state["sample"] == logged.k.tolist() == list(range(int(round(DURATION / logged.Ts)) + 1))
    np.testing.assert_array_equal(np.array(state["Scalars:scalars"]), logged.x)


def test_listen_takes_a_host_or_an_endpoint_and_refuses_an_address_of_no_interface_here():
    from cosim.errors import ConfigError
    from cosim.scenario import load_scenario
    from cosim.service.launch import listen_endpoints

    scenario = load_scenario(None)
    assert listen_endpoints(scenario, "tcp/127.0.0.1:7000") == {
        "recorder": "tcp/127.0.0.1:7000", "controller": "tcp/127.0.0.1:7001", "plant": "tcp/127.0.0.1:7002"}
    picked = listen_endpoints(scenario, "127.0.0.1")
    assert len(set(picked.values())) == 3 and all(e.startswith("tcp/127.0.0.1:") for e in picked.values())
    assert not any(e.endswith(":0") for e in picked.values())
    with pytest.raises(ConfigError, match=r"^cannot listen on 192\.0\.2\.1: .*give an address of this host"):
        listen_endpoints(scenario, "192.0.2.1")  # TEST-NET-1: on no interface here
    with pytest.raises(ConfigError, match="give PROTO/HOST:PORT or HOST"):
        listen_endpoints(scenario, "tcp/127.0.0.1:x")
    two = scenario.with_overrides({"transport.listen": ["tcp/127.0.0.1:0", "tcp/127.0.0.1:0"]})
    with pytest.raises(ConfigError, match="cosim run listens on one address"):
        listen_endpoints(two)
