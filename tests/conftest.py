"""Shared by every test: thread count, the strict-install switch, and the shipped platform bundle with the helpers
the link, daemon and rig tests fly it with."""

import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch

# One torch thread per pytest-xdist worker (`make test` runs two): the suite's tensors are small, and two threads
# per worker on two cores wait on each other (an eval of 3 episodes took 256 s beside a training, 53 s on one thread).
THREADS = os.environ.get("HYPERGNC_TEST_THREADS") or ("1" if os.environ.get("PYTEST_XDIST_WORKER") else "2")
torch.set_num_threads(int(THREADS))

STRICT = os.environ.get("HYPERGNC_REQUIRE_ALL") == "1"
"""Set by `make test` (and so by CI): what `make setup` installs must be importable and a C compiler must be there —
a broken install fails the suite instead of silently skipping the tests that need it."""


def require(module: str):
    """``pytest.importorskip`` outside `make test`; a hard import under it."""
    if STRICT:
        import importlib

        return importlib.import_module(module)
    return pytest.importorskip(module)


# Not in `make test-quick` (pytest -m "not slow"): whole files that train, compile, export, fly long real-time
# missions or build firmware, and the named tests elsewhere that train. Everything else is the quick set.
SLOW_FILES = ("train/", "export/", "twin/", "sim/", "tasks/", "hil/test_harness.py", "links/test_link_attacks.py",
              "test_models.py", "test_mutants.py")
SLOW_TESTS = ("test_cli.py::test_bench_train_times_methods_against_the_bare_reference_and_profiles",
              "test_cli.py::test_resume_honours_no_compile", "test_cli.py::test_init_fine_tunes_a_checkpoint",
              "test_cli.py::test_resume_and_init_keep_the_task_parameters", "test_cli.py::test_scripted_demo_runs",
              "test_cli.py::test_bench_sim_writes_json", "test_cli.py::test_bench_env_writes_json",
              "test_architecture.py::test_a_new_task_is_one_description")


# The tests that fly the daemon's loop, a link or the HIL rig on the wall clock (marked realtime): what
# `benchmarks/steadiness.py` runs again and again under CPU hogs. They judge real-time behaviour from timestamps and
# rates (a cycle's work time, a command's arrival), never from counts a stall can shave.
REALTIME_FILES = ("hil/test_harness.py", "links/", "runtime/test_daemon.py", "runtime/test_daemon_files.py",
                  "runtime/test_liveview.py", "runtime/test_flightlog.py")
REALTIME_TESTS = ("twin/test_twin.py::test_twin_plant_in_the_hil_harness",)


def pytest_collection_modifyitems(config, items):
    slow, realtime = pytest.mark.slow, pytest.mark.realtime
    for item in items:
        rel = Path(str(item.fspath)).resolve().relative_to(Path(__file__).resolve().parent).as_posix()
        node = f"{rel}::{item.name}"
        if rel.startswith(SLOW_FILES) or node.startswith(SLOW_TESTS):
            item.add_marker(slow)
        if rel.startswith(REALTIME_FILES) or node.startswith(REALTIME_TESTS):
            item.add_marker(realtime)
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


ROOT = Path(__file__).resolve().parent.parent
FP = ROOT / "models" / "floating_platform" / "bundle"
DOCK = [{"task": "docking", "goal": [0.5, 0.3], "goal_att": 0.5, "duration_s": 30}]


@pytest.fixture(scope="module")
def policy():
    """The shipped Floating Platform policy (NumPy runtime), one per test module."""
    from hypergnc.runtime import Policy

    return Policy.load(FP)


def make_daemon(policy, **cfg):
    """A daemon flying DOCK over a loopback transport: (daemon, transport)."""
    from hypergnc.runtime.daemon import Daemon, DaemonCfg
    from hypergnc.runtime.transport import LoopbackTransport

    tr = LoopbackTransport()
    return Daemon(policy, tr, DOCK, DaemonCfg(**cfg)), tr


def random_states(n, seed=0):
    """``n`` random in-range 3-DOF state samples."""
    from hypergnc.runtime.transport import StateSample

    rng = np.random.default_rng(seed)
    return [StateSample(rng.uniform(-1, 1, 2), float(rng.uniform(-3, 3)), rng.uniform(-0.2, 0.2, 2),
                        rng.uniform(-0.3, 0.3, 1)) for _ in range(n)]


def wait_for(fn, timeout=2.0):
    """``fn()`` polled until it returns something truthy (returned); AssertionError after ``timeout`` seconds."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        out = fn()
        if out:
            return out
        time.sleep(0.005)
    raise AssertionError("timed out waiting for the link")


class FoxgloveClient:
    """A Foxglove WebSocket client (the test's own, from the protocol's text): connects, subscribes to ``topics``
    as the server advertises them and collects their binary message data as (topic, log time [ns], payload)."""

    SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's name for it, and the older one

    def __init__(self, url: str, topics) -> None:
        import contextlib

        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(url, subprotocols=self.SUBPROTOCOLS, open_timeout=10))
        self.topics = set(topics)
        self.channels: dict[int, dict] = {}  # channel id -> the advertised channel
        self.subscribed: dict[int, str] = {}  # subscription id -> topic
        self.server_info: dict | None = None
        self.messages: list[tuple[str, int, bytes]] = []

    def receive(self, until=lambda client: False, timeout: float = 60.0) -> bool:
        """Read until ``until(self)`` (True) or the server closes the connection (False); AssertionError after
        ``timeout`` seconds."""
        import json
        import struct

        from websockets.exceptions import ConnectionClosed

        t0 = time.monotonic()
        while not until(self):
            left = timeout - (time.monotonic() - t0)
            if left <= 0:
                raise AssertionError(f"no end after {timeout} s: {len(self.messages)} messages")
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            except ConnectionClosed:
                return False
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    self.server_info = msg
                elif msg["op"] == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        self.channels[ch["id"]] = ch
                        if ch["topic"] in self.topics:
                            sub = len(self.subscribed) + 1
                            self.subscribed[sub] = ch["topic"]
                            subs.append({"id": sub, "channelId": ch["id"]})
                    if subs:
                        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == 1:  # message data: subscription id (u32), log time (u64), payload
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                self.messages.append((self.subscribed[sub], log_time, bytes(frame[13:])))
        return True

    def on(self, topic: str) -> list[tuple[int, bytes]]:
        return [(t, data) for tt, t, data in self.messages if tt == topic]

    def close(self) -> None:
        self._stack.close()
