"""The live view (`--foxglove`): the flight log's topics and bytes over the Foxglove WebSocket protocol, a client
that comes and goes, a port in use, a stuck or failing publisher: the loop flies on. (tests/hil/test_harness.py
watches a HIL flight live.)"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import FP, FoxgloveClient, make_daemon, random_states, require, wait_for

from hypergnc.runtime import ros2log
from hypergnc.runtime.flightlog import TOPICS


@pytest.fixture(autouse=True)
def _needs_the_live_extra():
    require("foxglove")
    require("websockets")


def _fly(d, tr, k0, n):
    """``n`` cycles of ``d`` (driven here, not by its loop), each with a fresh state; returns the next k."""
    for k, s in enumerate(random_states(n, seed=k0), start=k0):
        s.t_rx = 1000.0 + k * d.wall_period_s
        tr.push(s)
        d.cycle(s.t_rx + 1e-3)
    return k0 + n


def _states_in_log(path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [(m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages(topics=["/hypergnc/state"])]


def test_live_topics_are_the_logs_and_a_client_may_leave_and_come_back(policy, tmp_path):
    """Every topic of the flight log advertised with its ROS 2 schema (ros2msg, CDR) and no capability a client
    could act through; a subscribed client receives each state with the log's bytes and log time; a client that
    drops its connection mid-flight costs the loop nothing and a new one is served."""
    log = tmp_path / "flight.mcap"
    d, tr = make_daemon(policy, arm_on_start=True, log_path=str(log), foxglove_port=0)
    d.open_log()
    d.open_live()
    url = d.live_view["url"]
    assert url.startswith("ws://127.0.0.1:") and not url.endswith(":0")  # loopback, the free port chosen
    client = FoxgloveClient(url, ["/hypergnc/state", "/rosout"])
    client.receive(until=lambda c: len(c.subscribed) == 2)
    assert client.server_info["capabilities"] == []  # no client publish, services or parameters: watch only
    advertised = {ch["topic"]: ch for ch in client.channels.values()}
    assert {t: ch["schemaName"] for t, ch in advertised.items()} == TOPICS
    for topic, ch in advertised.items():
        assert (ch["encoding"], ch["schemaEncoding"], ch["schema"]) == ("cdr", "ros2msg",
                                                                       ros2log.schema_text(TOPICS[topic]))
    sink = d._live._records.channels["/hypergnc/state"]
    wait_for(sink.has_sinks, timeout=10)  # the subscription has reached the server
    k = _fly(d, tr, 0, 10)
    client.receive(until=lambda c: len(c.on("/hypergnc/state")) >= 10, timeout=20)
    client.ws.socket.close()  # gone without a close handshake, as a viewer that crashes
    k = _fly(d, tr, k, 10)
    again = FoxgloveClient(url, ["/hypergnc/state"])
    again.receive(until=lambda c: len(c.subscribed) == 1)
    wait_for(sink.has_sinks, timeout=10)
    _fly(d, tr, k, 5)
    again.receive(until=lambda c: len(c.on("/hypergnc/state")) >= 5, timeout=20)
    again.close()
    d.close_log()
    d.close_live()
    assert d.counters["policy_refused"] == 0 and d.safe_reason is None and len(d.records) == 25
    logged = _states_in_log(log)
    assert len(logged) == 25
    first, second = client.on("/hypergnc/state")[:10], again.on("/hypergnc/state")[:5]
    assert first == logged[:10] and second == logged[20:25]  # the log's log times and bytes
    state = ros2log.deserialize("nav_msgs/msg/Odometry", first[0][1])
    assert state["child_frame_id"] == "base_link" and state["header"]["frame_id"] == "world"
    assert d.live_view["error"] is None and d.live_view["dropped"] == 0 and d.live_view["published"] >= 15


def test_a_port_in_use_is_reported_and_the_flight_goes_on(policy):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        d, tr = make_daemon(policy, arm_on_start=True, foxglove_port=port)
        d.open_live()
        _fly(d, tr, 0, 5)
    notes = [e for _, e in d.events if e.startswith("live view")]
    assert len(notes) == 1 and f"cannot serve on 127.0.0.1:{port}" in notes[0], notes
    assert "the flight goes on without it" in notes[0] and "in use" in d.live_view["error"]
    assert len(d.records) == 5 and d.safe_reason is None and d.report()["live_view"]["url"] is None


class _Stuck:
    """Stands in for the publisher's encoder: a client listens, and each record blocks (or fails)."""

    def __init__(self, fail: bool = False) -> None:
        self.channels = {"/x": SimpleNamespace(has_sinks=lambda: True)}
        self.published = 0
        self.entered, self.release, self.fail = threading.Event(), threading.Event(), fail

    def cycle(self, rec):
        self.entered.set()
        if self.fail:
            raise ValueError("no encoding for this")
        self.release.wait(30)


def test_a_stuck_publisher_never_holds_the_loop_and_drops_what_does_not_fit():
    from hypergnc.runtime.liveview import LiveView

    live = LiveView(port=0, queue_size=4)
    live._records = stuck = _Stuck()
    rec = {"command": np.zeros(8), "obstacles": []}
    live.cycle(rec)
    assert stuck.entered.wait(10)  # the publisher holds one record and will not return
    for _ in range(100):
        live.cycle(rec)  # put_nowait: the loop's call returns whatever the publisher does
    assert live.dropped == 96  # 4 queued, the rest dropped and counted
    stuck.release.set()
    live.close()
    assert live.report()["error"] is None


def test_a_failing_publisher_is_reported_once_and_the_loop_goes_on():
    from hypergnc.runtime.liveview import LiveView

    told = []
    live = LiveView(port=0, on_error=told.append)
    live._records = failing = _Stuck(fail=True)
    live.cycle({"command": np.zeros(8)})
    assert failing.entered.wait(10)
    live.close()
    for _ in range(3):
        live.cycle({"command": np.zeros(8)})  # after the failure: ignored, never raised into the loop
    assert told == ["live view: publishing stopped (ValueError: no encoding for this); the flight goes on without it"]
    assert live.error.startswith("publishing stopped")


def test_run_reports_a_busy_port_and_flies_on(tmp_path):
    """`hypergnc run --foxglove PORT` with the port taken: the message names it, the daemon runs its duration."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "hypergnc.cli", "run", "--model", str(FP), "--mavlink",
                            "udpin:127.0.0.1:0", "--duration", "1", "--foxglove", str(port)],
                           capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-2000:]
    assert f"live view: cannot serve on 127.0.0.1:{port}" in out and "stopped after" in out, out[-2000:]
