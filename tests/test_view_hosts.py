"""The live view from another host: the viewer in one network namespace, the run in another.

Uses the two-hosts fixture of ``tests/test_two_hosts.py`` (two namespaces joined by a veth
pair; skipped with its reason where namespaces cannot be made). The run's three nodes
listen on host B's address; the viewer on host A is given their endpoints (with one, zenoh's
gossip was seen not to link the others on a loaded machine). The nodes wait for the viewer,
so it must show every sample.
"""
from __future__ import annotations

import numpy as np
import pytest
from helpers import HOST_A, HOST_B
from viewing import finish, rrd_columns, start_run, viewer_process

from cosim.log.reader import read_log

pytestmark = pytest.mark.process


def test_a_viewer_on_another_host_shows_every_sample_of_the_run(tmp_path, hosts):
    a, b = hosts["plant"], hosts["recorder"]
    run_id = "viewhosts" + a[-6:]
    procs, ports = start_run(tmp_path, 0.3, True, run_id, prefix=["ip", "netns", "exec", b], host=HOST_B)
    viewer = viewer_process(run_id, [f"tcp/{HOST_B}:{port}" for port in ports.values()], tmp_path / "live.rrd",
                     prefix=["ip", "netns", "exec", a])
    try:
        codes = finish(procs)
        assert viewer.wait() == 0, viewer.lines[-10:]
    finally:
        viewer.kill()
    assert codes == {"plant": 0, "controller": 0, "recorder": 0}, {n: p.lines[-5:] for n, p in procs.items()}
    assert HOST_A != HOST_B
    run = read_log(tmp_path / "run.mcap")
    temporal, _ = rrd_columns(tmp_path / "live.rrd")
    state = temporal[f"/{run_id}/state"]
    assert state["sample"] == run.k.tolist()
    np.testing.assert_array_equal(np.array(state["Scalars:scalars"]), run.x)
