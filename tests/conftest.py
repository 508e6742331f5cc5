"""Suite-wide settings, the test kinds and the shared fixtures.

Every test module says what its tests need with one mark (:data:`KINDS`): ``unit`` (this
process only), ``process`` (node processes, zenoh sessions, network namespaces, a browser) or
``cluster`` (a Ray cluster); ``python -m pytest -m unit`` is the quick run.

Hypothesis runs derandomized and without a per-example deadline: the suite gives the same
verdict on every run (CI lands or rejects on it), and a loaded 2-core machine does not turn a
slow example into a failure. Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random
examples (a counterexample found that way becomes an ``@example`` in the test).
"""
from __future__ import annotations

import os
import secrets
import shutil
import subprocess

import pytest
from credentials import Credentials, issue
from helpers import HOST_A, HOST_B
from hypothesis import settings

settings.register_profile("suite", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "suite"))


# ---- kinds: every test is unit, process or cluster ------------------------------------------

#: The marks a test module declares (``pytestmark``), one each: what the tests need to run.
KINDS = ("unit", "process", "cluster")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Refuse a test whose module does not say its kind, or says two (``pytest -m unit`` must hold
    every test that starts no process)."""
    wrong = [f"{item.nodeid}: {kinds or 'none'}" for item in items
             if len(kinds := [m.name for m in item.iter_markers() if m.name in KINDS]) != 1]
    if wrong:
        raise pytest.UsageError(f"each test module sets pytestmark to one of {KINDS}; not: {', '.join(wrong[:5])}")


# ---- shared fixtures -------------------------------------------------------------------------


@pytest.fixture(scope="session")
def creds(tmp_path_factory) -> Credentials:
    """The suite's CA, node certificate (127.0.0.1 and host B), impostor and passwords (:mod:`credentials`)."""
    return issue(tmp_path_factory.mktemp("creds"))


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


@pytest.fixture
def hosts():
    """Two network namespaces, hosts A (:data:`helpers.HOST_A`) and B (:data:`helpers.HOST_B`),
    joined by a veth pair: the nodes' namespaces by node name; removed again by the finalizer."""
    if shutil.which("ip") is None:
        pytest.skip("the iproute2 'ip' command is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs the tests as root)")
    tag = secrets.token_hex(3)
    a, b = f"cosimA{tag}", f"cosimB{tag}"
    made = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
    except subprocess.CalledProcessError as exc:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.strip()}")
    try:
        _ip("link", "add", f"va{tag}", "netns", a, "type", "veth", "peer", "name", f"vb{tag}", "netns", b)
        for ns, dev, address in ((a, f"va{tag}", HOST_A), (b, f"vb{tag}", HOST_B)):
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield {"plant": a, "controller": b, "recorder": b}
    finally:
        # Deleting a namespace deletes its end of the veth pair, and with it the other end.
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
