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

    def send_plant_state(self, state, quat, corrupt=False):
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
