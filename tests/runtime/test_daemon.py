"""The flight daemon over the loopback transport: parity with the policy, failsafes, mission walk."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import FP, make_daemon, random_states

from hypergnc.runtime import Policy
from hypergnc.runtime.daemon import Daemon, DaemonCfg
from hypergnc.runtime.observation import Mission, ObservationBuilder, RobotState
from hypergnc.runtime.transport import ArmRequest, LoopbackTransport, MissionRequest, StateSample


def test_daemon_commands_equal_the_policy_on_the_same_states(policy):
    d, tr = make_daemon(policy, arm_on_start=True)
    ref = Policy.load(FP)
    ref.set_embedding(policy.spec.task("docking").embedding_mean())
    builder = ObservationBuilder(policy.spec)
    mission = Mission("docking", goal_pos_w=np.array([0.5, 0.3]), goal_att=0.5)
    prev = np.zeros(8)
    t = time.monotonic()
    for k, s in enumerate(random_states(40)):
        s.t_rx = t + k * d.wall_period_s
        tr.push(s)
        cmd = d.cycle(s.t_rx + 1e-3)
        expected = ref.act(builder.build(RobotState(s.pos_w, s.att, s.lin_vel_w, s.ang_vel_b), mission, prev))
        assert np.array_equal(cmd, expected)
        assert np.array_equal(tr.sent[-1][1], expected)
        prev = expected
    assert len(tr.sent) == 40


def test_link_loss_turns_thrusters_off_within_one_period_of_the_stale_threshold(policy):
    d, tr = make_daemon(policy, arm_on_start=True, stale_periods=3)
    T = d.wall_period_s
    t0 = 1000.0
    (s,) = random_states(1)
    s.t_rx = t0
    tr.push(s)
    d.cycle(t0)
    cmds = []
    for k in range(1, 8):
        d.cycle(t0 + k * T)
        cmds.append(tr.sent[-1][1])
    # fresh for ages 1T..3T (threshold: more than 3 periods), all-off from the first cycle past it, every cycle.
    first_off = next(k for k, c in enumerate(cmds, start=1) if not c.any() and d.records[k][2] == "no fresh state")
    assert first_off == 4  # age 4T: the first cycle after the 3T threshold
    assert all(d.records[k][2] == "no fresh state" and not tr.sent[k][1].any() for k in range(4, 8))
    # fresh state again: flying resumes
    (s2,) = random_states(1, seed=1)
    s2.t_rx = t0 + 8 * T
    tr.push(s2)
    d.cycle(t0 + 8 * T)
    assert d.safe_reason is None


def test_bad_states_are_dropped_counted_and_go_safe(policy):
    d, tr = make_daemon(policy, arm_on_start=True)
    t = time.monotonic()
    good = random_states(1)[0]
    good.t_rx = t
    tr.push(good)
    d.cycle(t)
    for bad in (StateSample(np.array([np.nan, 0.0]), 0.0, np.zeros(2), np.zeros(1), t_rx=t),
                StateSample(np.array([50.0, 0.0]), 0.0, np.zeros(2), np.zeros(1), t_rx=t),
                StateSample(np.zeros(3), 0.0, np.zeros(2), np.zeros(1), t_rx=t)):
        tr.push(bad)
        cmd = d.cycle(t + 0.01)
        assert not cmd.any() and d.safe_reason.startswith("bad state")
    assert d.counters["bad_states"] == 3


def test_disarmed_sends_nothing_and_shutdown_sends_all_off(policy):
    d, tr = make_daemon(policy)
    for s in random_states(3):
        tr.push(s)
        assert d.cycle() is None
    assert tr.sent == []
    tr.push(ArmRequest(True, token="a"))
    tr.push(random_states(1, seed=3)[0])
    d.cycle()
    assert d.armed and tr.replies[-1] == ("a", True, "armed") and len(tr.sent) == 1
    report = d.run(cycles=3)
    assert not tr.sent[-1][1].any() and "shutdown: all thrusters off" in [e["event"] for e in report["events"]]
    assert report["counters"]["cycles"] == 3


def test_mission_switch_takes_effect_on_the_next_cycle(policy):
    d, tr = make_daemon(policy, arm_on_start=True)
    new = (0.85, 0.95, 0.0, 0.82, 0.0)  # inside docking's range (validated), not its middle
    states = random_states(3)
    t = time.monotonic()
    for k, s in enumerate(states[:2]):
        s.t_rx = t + k * 0.01
        tr.push(s)
        d.cycle(s.t_rx)
    tr.push(MissionRequest(embedding=new, token="m"))
    states[2].t_rx = t + 0.02
    tr.push(states[2])
    cmd = d.cycle(states[2].t_rx)
    assert tr.replies[-1][:2] == ("m", True) and np.allclose(policy.embedding, new)
    ref = Policy.load(FP)
    ref.set_embedding(new)
    s = states[2]
    obs = ObservationBuilder(policy.spec).build(RobotState(s.pos_w, s.att, s.lin_vel_w, s.ang_vel_b),
                                                Mission("docking", np.array([0.5, 0.3]), 0.5), d.records[-2][3])
    assert np.array_equal(cmd, ref.act(obs))
    tr.push(MissionRequest(embedding=(2.0, 0, 0, 0, 0), token="bad"))
    d.cycle()
    assert tr.replies[-1][:2] == ("bad", False) and "outside" in tr.replies[-1][2]
    failed = next(i for i, t in enumerate(policy.spec.tasks) if t.validated is False)  # a zero-shot task
    tr.push(MissionRequest(task_index=failed, token="t"))
    d.cycle()
    assert tr.replies[-1][:2] == ("t", False) and "did not pass evaluation" in tr.replies[-1][2]
    d.cfg.allow_unvalidated = True
    tr.push(MissionRequest(task_index=1, token="t2"))  # track_velocities: the mission has no targets for it
    d.cycle()
    assert tr.replies[-1][:2] == ("t2", False) and "needs goals" in tr.replies[-1][2]


def test_watchdog_forces_all_off_when_the_loop_stalls(policy):
    d, tr = make_daemon(policy, arm_on_start=True, rate_hz=50, watchdog_periods=2)
    window: list[float] = []
    real_cycle = d.cycle

    def cycle(now=None):
        if d.counters["cycles"] == 3 and not window:
            window.append(time.monotonic())
            time.sleep(0.3)  # the loop hangs for 15 periods
            window.append(time.monotonic())
        return real_cycle(now)

    d.cycle = cycle
    sends: list[tuple[float, np.ndarray]] = []
    real_send = tr.send_command
    tr.send_command = lambda c: (sends.append((time.monotonic(), np.array(c))), real_send(c))
    report = d.run(cycles=6)
    assert report["counters"]["watchdog_trips"] >= 1
    assert any("WATCHDOG" in e["event"] for e in report["events"])
    # All-off frames went out *during* the stall, from the watchdog thread (the loop itself was asleep).
    during = [c for t, c in sends if window[0] < t < window[1]]
    assert len(during) >= 2 and not any(c.any() for c in during), (window, [t for t, _ in sends])


def test_log_appends_across_restarts_and_a_rate_mismatch_warns(policy, tmp_path):
    log = tmp_path / "flight.csv"
    for _ in range(2):
        d, tr = make_daemon(policy, log_path=str(log))
        d.run(cycles=2)
    lines = log.read_text().splitlines()
    assert lines[0].startswith("t_monotonic") and len(lines) == 1 + 4
    assert sum(ln.startswith("t_monotonic") for ln in lines) == 1
    assert make_daemon(policy)[0].warnings == []
    assert "differs from the policy's control period" in make_daemon(policy, rate_hz=20)[0].warnings[0]


# ------------------------------------------------------------------- daemon: mission phases and state checks
PHASES = [{"task": "docking", "goal": [0.5, 0.3], "goal_att": 0.5, "duration_s": 1.0},
          {"task": "stabilization", "duration_s": 0.6},
          {"task": "navigation_obstacles", "goal": [-1.0, 0.2], "duration_s": 0.4,
           "embedding": [0.85, 0.0, 0.0, 0.95, 0.8]}]


def _feed(d, tr, t, pos=(0.1, -0.2)):
    s = StateSample(np.array(pos, dtype=float), 0.3, np.zeros(2), np.zeros(1), t_rx=t)
    tr.push(s)
    return d.cycle(t + 1e-3)


def test_daemon_walks_the_phases_fills_the_hold_goal_and_jumps_on_request(policy):
    tr = LoopbackTransport()
    d = Daemon(policy, tr, PHASES, DaemonCfg(arm_on_start=True, allow_unvalidated=True))
    T = d.wall_period_s  # 0.2 s: docking 5 cycles, stabilization 3, navigation 2
    t = 100.0
    seen = []
    for k in range(12):
        pos = (0.1 + 0.01 * k, -0.2)
        _feed(d, tr, t + k * T, pos)
        goal = d.mission.goal_pos_w
        seen.append((d.phase_index, d.mission.task, None if goal is None else goal.copy()))
    # (the phase in force after each cycle)
    assert [p for p, _, _ in seen] == [0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2]
    # the stabilization phase holds where it began (its first state, cycle 6), not where the robot drifts to
    assert seen[4][1] == "stabilization" and seen[4][2] is None
    for _, task, goal in seen[5:7]:
        assert task == "stabilization" and np.allclose(goal, [0.15, -0.2])
    assert np.allclose(seen[7][2], [-1.0, 0.2])
    np.testing.assert_allclose(d.embedding, [0.85, 0.0, 0.0, 0.95, 0.8])  # the phase's own embedding
    assert d.mission_complete and any("mission complete" in e for _, e in d.events)
    # go to a phase: back to docking with its goal and the table embedding, the mission no longer complete
    tr.push(MissionRequest(phase_index=0, token="go"))
    _feed(d, tr, t + 12 * T)
    assert tr.replies[-1] == ("go", True, "phase 1")
    assert d.phase_index == 0 and not d.mission_complete and np.allclose(d.mission.goal_pos_w, [0.5, 0.3])
    np.testing.assert_allclose(d.embedding, policy.spec.task("docking").embedding_mean())
    tr.push(MissionRequest(phase_index=3, token="bad"))
    _feed(d, tr, t + 13 * T)
    assert tr.replies[-1][0] == "bad" and not tr.replies[-1][1] and "does not exist" in tr.replies[-1][2]
    assert d.counters["requests_rejected"] == 1 and d.phase_index == 0
    # a second pass through stabilization takes a fresh hold point
    tr.push(MissionRequest(phase_index=1, token="hold"))
    _feed(d, tr, t + 14 * T, pos=(-0.4, 0.6))
    assert d.mission.task == "stabilization" and np.allclose(d.mission.goal_pos_w, [-0.4, 0.6])
    assert policy.spec.task("stabilization").embedding_mean() == tuple(d.embedding)


def test_daemon_rejects_out_of_range_and_source_stale_states(policy):
    d, tr = make_daemon(policy, arm_on_start=True)
    T = d.wall_period_s
    t = 200.0
    _feed(d, tr, t)
    assert d.safe_reason is None
    cases = [
        (StateSample(np.array([25.0, 0.0]), 0.0, np.zeros(2), np.zeros(1)), "position"),  # |p| > 20 m
        (StateSample(np.array([0.1, 0.0]), 0.0, np.array([2.5, 0.0]), np.zeros(1)), "speed"),  # > 2 m/s
        (StateSample(np.array([0.1, 0.0]), 0.0, np.zeros(2), np.array([-6.5])), "rate"),  # > 6 rad/s
    ]
    for k, (s, word) in enumerate(cases, start=1):
        s.t_rx = t + k * T
        tr.push(s)
        cmd = d.cycle(s.t_rx + 1e-3)
        assert np.array_equal(cmd, np.zeros(8)) and np.array_equal(tr.sent[-1][1], np.zeros(8)), word
        assert d.safe_reason.startswith("bad state") and word in d.safe_reason
        assert d.counters["bad_states"] == k
    # a state stamped by a synchronized source more than 3 periods ago is old even if it arrived just now
    k = len(cases) + 1
    now = t + k * T
    s = StateSample(np.array([0.1, -0.2]), 0.3, np.zeros(2), np.zeros(1), t_rx=now, t_src=now - 3 * T - 0.01)
    tr.push(s)
    cmd = d.cycle(now + 1e-3)
    assert np.array_equal(cmd, np.zeros(8)) and "old" in d.safe_reason and d.counters["old_state_cycles"] == 1
    s = StateSample(np.array([0.1, -0.2]), 0.3, np.zeros(2), np.zeros(1), t_rx=now + T, t_src=now + T - 2 * T)
    tr.push(s)
    d.cycle(now + T + 1e-3)
    assert d.safe_reason is None, "a state two periods old still flies"


def test_daemon_events_go_to_python_logging(policy, caplog):
    """Arming logs at info, a failsafe at warning, on the hypergnc.daemon logger (journald under systemd)."""
    import logging

    caplog.set_level(logging.INFO, logger="hypergnc")
    d, tr = make_daemon(policy, arm_on_start=True)
    d.cycle(time.monotonic())  # armed, no state yet: safe
    recs = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "hypergnc.daemon"]
    assert any(lvl == logging.INFO and msg.endswith("armed") for lvl, msg in recs)
    assert any(lvl == logging.WARNING and "SAFE: no fresh state" in msg for lvl, msg in recs)


def test_latency_is_the_state_in_hand_to_its_command_and_the_phase_wait_is_apart(policy):
    """A state that waited 150 ms for the loop's tick: the latency is the daemon's reaction (state in hand ->
    command sent, well under the wait), the wait is reported on its own, and a state flown again in the next
    cycle (no fresh one) adds no latency sample (the old figure counted the wait and every reuse)."""
    d, tr = make_daemon(policy)
    tr.push(ArmRequest(True))
    d.cycle(time.monotonic())
    (s,) = random_states(1, seed=5)
    now = time.monotonic()
    s.t_rx = now - 0.150
    tr.push(s)
    t_call = time.monotonic()
    d.cycle(now)
    reaction_bound = (time.monotonic() - now) * 1e6  # the cycle's own length bounds the reaction
    (lat,), (wait,) = list(d.latency_us), list(d.state_wait_us)
    assert wait == pytest.approx(150e3, abs=1.0)
    assert 0.0 <= lat <= reaction_bound and lat < wait, (lat, wait, t_call - now)
    d.cycle(now + d.wall_period_s)  # the same state again: flown, not timed again
    assert len(d.latency_us) == len(d.state_wait_us) == 1
    r = d.report()
    assert r["latency_us"]["max"] == lat and r["state_wait_us"]["p50"] == wait
