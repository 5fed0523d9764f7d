"""The mission runner's end-of-phase result: the median over the phase's last second, not one sample."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FP

from hypergnc.runtime import Policy
from hypergnc.runtime.mission import MissionError, MissionRunner, parse_phases
from hypergnc.runtime.observation import RobotState
from hypergnc.tasks import PHASE_WINDOW_S, TASKS

PHASE = {"task": "docking", "goal": [0.5, 0.3], "goal_att": 0.0, "duration_s": 30}


@pytest.fixture(scope="module")
def spec():
    return Policy.load(FP).spec


def _state(yaw, pos=(0.5, 0.3)):
    return RobotState(np.array(pos, dtype=np.float64), float(yaw), np.zeros(2), np.array([0.4]))


def test_a_limit_cycle_is_judged_by_its_median_not_by_the_sample_it_ends_on(spec):
    """Docked, with the yaw swinging through the tolerance (0.15 rad) for 1 in 5 samples: ok, with the median error;
    a sustained error beyond the tolerance: not ok. A phase result taken from the last sample alone fails the first
    case (its last sample is the one out of tolerance)."""
    runner = MissionRunner(spec, parse_phases([PHASE], spec))
    n = runner.window.maxlen
    assert n == round(PHASE_WINDOW_S / spec.control_dt)
    yaws = [0.02, 0.05, -0.03, 0.04, 0.30] * (n // 5 + 2)
    for yaw in yaws:
        runner.observe(_state(yaw), np.zeros(8))
    r = runner.result()
    assert r["ok"] and r["e_o"] == pytest.approx(np.median(np.abs(yaws[-n:])))
    assert r["e_p"] == pytest.approx(0.0) and r["e_w"] == pytest.approx(0.4)
    for _ in range(n // 2 + 1):  # more than half the window out of tolerance
        runner.observe(_state(0.3), np.zeros(8))
    assert not runner.result()["ok"]


def test_the_window_holds_copies_and_restarts_with_each_phase(spec):
    """The demo passes views of the simulator's tensors; the window must not change when they do. A new phase starts
    an empty window; a result before any state of the phase is an error, not a stale pass."""
    runner = MissionRunner(spec, parse_phases([PHASE, dict(PHASE, goal=[-1.0, 0.0])], spec))
    pos = np.array([0.5, 0.3])
    for _ in range(3):
        runner.observe(RobotState(pos, 0.0, np.zeros(2), np.zeros(1)), np.zeros(8))
    pos[:] = 9.0  # the caller's array moves on
    assert runner.result()["e_p"] == pytest.approx(0.0)
    # the state after the last command counts too: it is the phase's final sample
    far = (np.array([0.5, 1.3]), 0.0, np.zeros(2), np.zeros(1))
    assert runner.result(far)["e_p"] == pytest.approx(0.0)  # median of 0, 0, 0, 1
    runner.start(1)
    with pytest.raises(MissionError, match="no state observed"):
        runner.result()
    assert runner.result(far)["e_p"] == pytest.approx(np.hypot(1.5, 1.3))


def test_phase_result_of_one_state_and_of_a_window_agree_on_a_constant_state():
    info = TASKS["docking"]
    from hypergnc.runtime.observation import Mission

    m = Mission("docking", np.array([0.5, 0.3]), 0.2)
    s = (np.array([0.45, 0.3]), 0.1, np.array([0.03, 0.04]), np.array([0.2]))
    one, many = info.phase_result(3, m, s), info.phase_result(3, m, [s] * 7)
    assert one == many and one["e_p"] == pytest.approx(0.05) and one["e_v"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="at least one state"):
        info.phase_result(3, m, [])
