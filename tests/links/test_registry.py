"""The link registry (``hypergnc.links.LINKS``): the one list of links that `hypergnc run`, `hypergnc hil` and the HIL
rig read. A link added to it alone (its module in one file, its line in LINKS) is flown by all three."""

from __future__ import annotations

import importlib
import json
import sys

import pytest
from click.testing import CliRunner
from conftest import FP

from hypergnc.links import LINKS, LinkInfo

# One file: a link of the test's own. The daemon's end is an in-process queue; the rig's end pushes each plant state
# as the full odometry record, projected by the runtime like every other link's, and takes the commands sent.
QUEUE_LINK = '''
"""An in-process link: the daemon's end and the rig's end share a queue."""

import time

import numpy as np

from hypergnc.runtime.odometry import Odometry, to_state
from hypergnc.runtime.transport import ArmRequest, LoopbackTransport

opened = []


class QueueTransport(LoopbackTransport):
    name = "queue"

    def __init__(self, dof, target=None):
        super().__init__()
        self.dof, self.target = dof, target


def open_transport(spec, target, options):
    transport = QueueTransport(spec.dof, target)
    opened.append((transport, options))
    return transport


def _xyz(v):
    return np.array(list(v) + [0.0] * (3 - len(v)), dtype=float)


class QueuePlant:
    def __init__(self, transport, n):
        self.t, self.out = transport, np.zeros(n)

    def arm(self):
        self.t.push(ArmRequest(True))

    def send_plant_state(self, state, quat, corrupt=False, t_measured=None):
        pos, _, vel, rate = state
        rate = [0.0, 0.0, float(rate[0])] if len(rate) == 1 else list(rate)
        odom = Odometry(_xyz(pos), np.asarray(quat, dtype=float), _xyz(vel), np.asarray(rate, dtype=float),
                        t_rx=time.monotonic())
        self.t.push(to_state(odom, self.t.dof))

    def advance(self, now_s):
        if self.t.sent:
            self.out = self.t.sent[-1][1].copy()

    def drain(self):
        pass

    def outputs(self):
        return self.out.copy()

    def gone_safe(self):
        return False

    def roundtrip_us(self):
        return []

    def close(self):
        pass


def rig_pair(spec, key=None, clock_synced=True):
    transport = open_transport(spec, "rig", {})
    return transport, QueuePlant(transport, spec.action.num_thrusters)
'''


@pytest.fixture
def queue_link(tmp_path, monkeypatch):
    (tmp_path / "hgnc_queue_link.py").write_text(QUEUE_LINK)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(LINKS, "queue", LinkInfo(
        "queue", "hgnc_queue_link", "QueueTransport", "an in-process queue (a test's own link)", "--queue NAME",
        "Fly over the test's in-process queue NAME.", "hgnc_queue_link:rig_pair"))
    module = importlib.import_module("hgnc_queue_link")
    yield module
    sys.modules.pop("hgnc_queue_link", None)


def test_every_registered_link_names_what_exists():
    for name, info in LINKS.items():
        module = importlib.import_module(info.module)
        assert info.name == name and hasattr(module, info.transport) and callable(getattr(module, info.opener))
        rig_module, _, rig_function = info.rig.partition(":")
        assert callable(getattr(importlib.import_module(rig_module), rig_function)), name
        assert info.flag.startswith("--") and info.help and info.requires


def test_a_link_added_to_the_registry_alone_is_flown_by_run_and_hil(queue_link, tmp_path):
    from hypergnc.cli import main

    out = tmp_path / "run.json"
    r = CliRunner().invoke(main, ["run", "--model", str(FP), "--queue", "bench-a", "--arm", "--duration", "0.3",
                                  "--json", str(out)])
    assert r.exit_code == 0, r.output
    assert "link queue" in r.output and json.loads(out.read_text())["counters"]["cycles"] >= 1
    ((transport, options),) = queue_link.opened
    assert transport.target == "bench-a" and options["key_file"] is None and "namespace" in options
    assert "--queue NAME" in CliRunner().invoke(main, ["run", "--help"]).output

    mission = tmp_path / "mission.yaml"
    mission.write_text("phases:\n  - {task: docking, goal: [0.3, 0.2], goal_att: 0.0, duration_s: 4}\n")
    report = tmp_path / "hil.json"
    r = CliRunner().invoke(main, ["hil", "--link", "queue", "--plant", "sim", "--mission", str(mission),
                                  "--time-scale", "4", "--no-events", "--json", str(report)])
    assert r.exit_code == 0, r.output
    flown = json.loads(report.read_text())
    assert flown["daemon"]["mission_complete"] and flown["daemon"]["counters"]["states"] > 10
    assert queue_link.opened[-1][0].target == "rig" and len(queue_link.opened[-1][0].sent) > 5


def test_run_names_every_registered_link_when_none_or_two_are_given(queue_link):
    from hypergnc.cli import main

    for args in ([], ["--queue", "a", "--ros2"]):
        r = CliRunner().invoke(main, ["run", "--model", str(FP), *args])
        assert r.exit_code != 0
        assert all(info.option in r.output for info in LINKS.values()), r.output


def test_a_links_user_errors_are_one_line_and_its_bugs_keep_their_traceback(queue_link, tmp_path, monkeypatch):
    """The links' own errors are ``UserError``s (``LinkConfigError``: a key, URL, peer or state file the operator
    gave; ``LinkUnavailable``: a bus or socket that will not open), which the CLI prints as one line; anything else a
    link raises is a fault in the code and keeps its traceback (the CLI used to turn every ValueError and
    RuntimeError of a link's opener into one line)."""
    from hypergnc.cli import main
    from hypergnc.errors import UserError
    from hypergnc.links import LinkConfigError, LinkUnavailable

    assert issubclass(LinkConfigError, UserError) and issubclass(LinkConfigError, ValueError)
    assert issubclass(LinkUnavailable, UserError) and issubclass(LinkUnavailable, RuntimeError)
    cases = [(["--mavlink", "udpin:127.0.0.1:nope"], "the port must be a number"),
             (["--mavlink", "udpin:127.0.0.1:0", "--key", str(tmp_path / "missing.key")], "does not exist"),
             (["--mavlink", "serial:/dev/null", "--peer", "127.0.0.1:1"], "--peer is for UDP links")]
    for args, message in cases:
        r = CliRunner().invoke(main, ["run", "--model", str(FP), *args, "--duration", "0.1"])
        assert r.exit_code == 1 and message in r.output and "Traceback" not in r.output, (args, r.output)
        assert isinstance(r.exception, SystemExit), (args, r.exception)

    (tmp_path / "short.key").write_bytes(b"x" * 5)
    r = CliRunner().invoke(main, ["hil", "--link", "mavlink", "--key", str(tmp_path / "short.key")])
    assert r.exit_code == 1 and "a signing key is 32 bytes" in r.output, r.output

    def broken(spec, target, options):
        raise RuntimeError("a bug in the link")

    monkeypatch.setattr(queue_link, "open_transport", broken)
    r = CliRunner().invoke(main, ["run", "--model", str(FP), "--queue", "a", "--duration", "0.1"])
    assert isinstance(r.exception, RuntimeError) and "a bug in the link" in str(r.exception), r.output


def test_run_prints_its_events_off_the_loop_so_a_stuck_stdout_stalls_no_cycle(queue_link, tmp_path, monkeypatch):
    """`hypergnc run`'s event lines are printed by a thread of their own: with a terminal that takes 0.8 s per event
    line (a full pipe, a stopped pager) the loop's cycles still take milliseconds (judged from the daemon's own work
    timestamps), and every event is still printed, in order, before the final report."""
    import time as _time

    import click

    import hypergnc.cli.flight as flight
    from hypergnc.cli import main

    printed, echo = [], click.echo

    def stuck_echo(message=None, **kw):
        if str(message).startswith("[") and "s]" in str(message):  # an event line: "[    0.0 s] armed"
            _time.sleep(0.8)
        printed.append(str(message))
        return echo(message, **kw)

    monkeypatch.setattr(flight.click, "echo", stuck_echo)
    out = tmp_path / "run.json"
    r = CliRunner().invoke(main, ["run", "--model", str(FP), "--queue", "q", "--arm", "--duration", "1.5",
                                  "--json", str(out)])
    assert r.exit_code == 0, r.output
    report = json.loads(out.read_text())
    events = [e["event"] for e in report["events"]]
    assert events, "the run noted events (else this test shows nothing)"
    assert report["work_us"]["max"] < 400e3, report["work_us"]  # old code: the echo inside a cycle, >= 0.8 s
    lines = [p for p in printed if p.startswith("[")]
    assert [line.split("] ", 1)[1] for line in lines] == events
    assert printed.index(lines[-1]) < next(i for i, p in enumerate(printed) if p.startswith("stopped after"))
