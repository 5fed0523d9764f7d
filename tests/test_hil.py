"""Daemon, MAVLink and CAN bridges, and the HIL harness (shipped Floating Platform bundle, NumPy runtime)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import require
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hypergnc.hil import can_board
from hypergnc.links import can as hcan
from hypergnc.runtime import Policy
from hypergnc.runtime.daemon import Daemon, DaemonCfg
from hypergnc.runtime.observation import Mission, ObservationBuilder, RobotState
from hypergnc.runtime.transport import ArmRequest, LoopbackTransport, MissionRequest, StateSample

ROOT = Path(__file__).resolve().parent.parent
FP = ROOT / "models" / "floating_platform" / "bundle"
DOCK = [{"task": "docking", "goal": [0.5, 0.3], "goal_att": 0.5, "duration_s": 30}]


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    return [StateSample(rng.uniform(-1, 1, 2), float(rng.uniform(-3, 3)), rng.uniform(-0.2, 0.2, 2),
                        rng.uniform(-0.3, 0.3, 1)) for _ in range(n)]


# ---------------------------------------------------------------------------------------------- codecs
def test_crc8_check_value_and_golden_frames():
    assert hcan.crc8(b"123456789") == 0x4B  # CRC-8/SAE-J1850 check value
    assert [d.hex() for d in hcan.encode_thruster_cmd([1, 0, 0, 1, 0, 0, 0, 1], 7, 500, True)] == ["0007328900000023"]
    assert [d.hex() for d in hcan.encode_thruster_cmd([1, .5, 0, .25, 0, 0, .75, 1], 8, 200, False)] == [
        "010814ff8000405a", "0208140000bfffa7"]
    frames = hcan.encode_state([0.1, -0.2, 0.3], [1, 0, 0, 0], [0.01, 0.02, -0.03], [0.1, 0, -0.1], 5)
    assert [(i, d.hex()) for i, d in frames] == [
        (0x120, "f40118fcdc0505a6"), (0x121, "0000000000000513"), (0x122, "14002800c4ff053d"),
        (0x123, "640000009cff0592")]
    assert hcan.encode_command(hcan.CMD_SET_MISSION, (0.9, 0.9, 0, 0.9, 0), 0).hex() == "03e1e100e1000070"


def test_can_codec_round_trips_and_agrees_with_the_dbc():
    db = hcan.load_dbc()
    # who sends what to whom, and the cyclic frames' periods (candump / CANalyzer read them from the DBC)
    routes = {m.frame_id: (tuple(m.senders), {r for sig in m.signals for r in sig.receivers}, m.cycle_time)
              for m in db.messages}
    assert routes[hcan.ID_THRUSTER_CMD] == (("hgnc",), {"board"}, 200)
    assert routes[hcan.ID_BOARD_STATUS][:2] == (("board",), {"hgnc"})
    assert routes[hcan.ID_COMMAND][:2] == routes[hcan.ID_COMMAND_AUTH][:2] == (("ground",), {"hgnc"})
    assert all(routes[i] == (("mocap",), {"hgnc"}, 50) for i in hcan.STATE_IDS)
    cmd = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.1, 0.9]
    lo, hi = hcan.encode_thruster_cmd(cmd, 200, 300, binary=False)
    f_lo, f_hi = hcan.decode_thruster_cmd(lo), hcan.decode_thruster_cmd(hi)
    assert np.allclose(f_lo.values + f_hi.values, cmd, atol=0.5 / 255)
    assert f_lo.seq == 200 and f_lo.ttl_ms == 300
    d = db.decode_message(hcan.ID_THRUSTER_CMD, hi)
    assert d["mode"] == "duty_hi" and d["seq"] == 200 and d["ttl"] == 300
    assert np.allclose([d[f"duty{i}"] for i in range(4, 8)], cmd[4:], atol=0.5 / 255)
    assert d["crc"] == hi[7]
    (valves,) = hcan.encode_thruster_cmd([1, 0, 1, 0, 0, 0, 0, 1], 3, 500, binary=True)
    assert db.decode_message(hcan.ID_THRUSTER_CMD, valves)["valve_mask"] == 0b10000101
    frames = hcan.encode_state([1.2, -0.5, 0.25], [0.9, 0.1, -0.2, 0.3], [0.1, -0.05, 0.02], [0.3, -0.2, 0.1], 9)
    for can_id, data in frames:
        seq, vec = hcan.decode_state_frame(can_id, data)
        dbc = db.decode_message(can_id, data)
        assert seq == 9 == dbc["seq"]
        assert np.allclose(vec, [v for k, v in dbc.items() if k not in ("seq", "crc")], atol=1e-9)
    status = hcan.BoardStatus(0x81, 4, hcan.BOARD_ACTIVE, 2, 1, 0, 77)
    assert hcan.decode_status(hcan.encode_status(status)) == status
    bad = bytearray(valves)
    bad[3] ^= 1
    with pytest.raises(hcan.FrameError, match="CRC"):
        hcan.decode_thruster_cmd(bytes(bad))
    with pytest.raises(ValueError, match="range"):
        hcan.encode_state([10.0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 1)


def test_board_emulator_ttl_sequence_and_bad_frames():
    b = can_board.BoardEmulator()
    (f1,) = hcan.encode_thruster_cmd([1] * 8, 1, 100, True)
    assert b.receive(f1, 0.0) and b.outputs == [1.0] * 8
    assert not b.receive(f1, 10.0) and b.outputs == [0.0] * 8  # replayed seq: rejected, all off
    (f2,) = hcan.encode_thruster_cmd([1] * 8, 2, 100, True)
    assert b.receive(f2, 20.0)
    b.tick(119.0)
    assert b.outputs == [1.0] * 8
    b.tick(120.0)  # time-to-live passed
    assert b.outputs == [0.0] * 8 and b.state == hcan.BOARD_EXPIRED and b.expired == 1


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(min_size=0, max_size=12))
def test_fuzzed_frames_never_set_board_outputs_unless_valid(data):
    b = can_board.BoardEmulator()
    accepted = b.receive(data, 0.0)
    try:
        hcan.decode_thruster_cmd(data)
        valid = True
    except hcan.FrameError:
        valid = False
    assert accepted == valid
    if not valid:
        assert b.outputs == [0.0] * 8


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cmd=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8), seq=st.integers(0, 255),
       ttl=st.integers(1, 2550), binary=st.booleans(),
       flip=st.none() | st.tuples(st.integers(0, 7), st.integers(1, 255)))
def test_structured_board_fuzz_valid_frames_fly_and_any_byte_error_goes_all_off(cmd, seq, ttl, binary, flip):
    """Valid frames with extreme fields (every seq, TTL 1 ms-2.55 s, duties 0-1 or valve masks), against an oracle
    built from the command itself, not the board's decoder. One corrupted byte (any position, any value) is a burst
    of at most 8 bits, which CRC-8 always detects: the board, live beforehand, must go all-off."""
    b = can_board.BoardEmulator()
    (warm,) = hcan.encode_thruster_cmd([1.0] * 8, (seq - 1) & 0xFF, 1000, True)
    assert b.receive(warm, 0.0) and b.outputs == [1.0] * 8
    frames = hcan.encode_thruster_cmd(cmd, seq, ttl, binary)
    if flip is None:
        assert all(b.receive(f, 1.0) for f in frames)
        expected = [1.0 if v > 0.5 else 0.0 for v in cmd] if binary else cmd
        assert np.allclose(b.outputs, expected, atol=0.5 / 255 + 1e-9), (b.outputs, expected)
        ttl_ms = min(max(-(-ttl // hcan.TTL_UNIT_MS), 1), 255) * hcan.TTL_UNIT_MS  # rounded up to the unit
        b.tick(1.0 + ttl_ms - 0.5)
        assert np.allclose(b.outputs, expected, atol=0.5 / 255 + 1e-9), "alive until its TTL"
        b.tick(1.0 + ttl_ms)
        assert b.outputs == [0.0] * 8, "off at its TTL"
    else:
        k, x = flip
        bad = bytearray(frames[0])
        bad[k] ^= x
        assert not b.receive(bytes(bad), 1.0)
        assert b.outputs == [0.0] * 8 and b.rejected == 1


def test_mavlink_odometry_round_trip():
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import MavlinkTransport
    from hypergnc.rotation import yaw_quat

    port = free_udp_port()
    plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8)
    tr = MavlinkTransport(f"udpout:127.0.0.1:{port}", 3, 8)
    try:
        tr.send_command(np.zeros(8))  # the plant learns our address from the first datagram
        _wait(lambda: (plant.poll(0.0), plant.commands_rx)[1] > 0)
        plant.send_state(123456, [0.4, -0.3], yaw_quat(0.7), [0.05, -0.02], [0.1])
        events = _wait(tr.poll)
        (s,) = events
        assert np.allclose(s.pos_w, [0.4, -0.3], atol=1e-6) and abs(s.att - 0.7) < 1e-6
        assert np.allclose(s.lin_vel_w, [0.05, -0.02], atol=1e-7) and np.allclose(s.ang_vel_b, [0.1], atol=1e-7)
        assert s.stamp == 123456
    finally:
        tr.close()
        plant.close()


def _wait(fn, timeout=2.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        out = fn()
        if out:
            return out
        time.sleep(0.005)
    raise AssertionError("timed out waiting for the link")


# ---------------------------------------------------------------------------------------------- daemon
@pytest.fixture(scope="module")
def policy():
    return Policy.load(FP)


def _daemon(policy, **cfg):
    tr = LoopbackTransport()
    d = Daemon(policy, tr, DOCK, DaemonCfg(**cfg))
    return d, tr


def test_daemon_commands_equal_the_policy_on_the_same_states(policy):
    d, tr = _daemon(policy, arm_on_start=True)
    ref = Policy.load(FP)
    ref.set_embedding(policy.spec.task("docking").embedding_mean())
    builder = ObservationBuilder(policy.spec)
    mission = Mission("docking", goal_pos_w=np.array([0.5, 0.3]), goal_att=0.5)
    prev = np.zeros(8)
    t = time.monotonic()
    for k, s in enumerate(_states(40)):
        s.t_rx = t + k * d.wall_period_s
        tr.push(s)
        cmd = d.cycle(s.t_rx + 1e-3)
        expected = ref.act(builder.build(RobotState(s.pos_w, s.att, s.lin_vel_w, s.ang_vel_b), mission, prev))
        assert np.array_equal(cmd, expected)
        assert np.array_equal(tr.sent[-1][1], expected)
        prev = expected
    assert len(tr.sent) == 40


def test_link_loss_turns_thrusters_off_within_one_period_of_the_stale_threshold(policy):
    d, tr = _daemon(policy, arm_on_start=True, stale_periods=3)
    T = d.wall_period_s
    t0 = 1000.0
    (s,) = _states(1)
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
    (s2,) = _states(1, seed=1)
    s2.t_rx = t0 + 8 * T
    tr.push(s2)
    d.cycle(t0 + 8 * T)
    assert d.safe_reason is None


def test_bad_states_are_dropped_counted_and_go_safe(policy):
    d, tr = _daemon(policy, arm_on_start=True)
    t = time.monotonic()
    good = _states(1)[0]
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
    d, tr = _daemon(policy)
    for s in _states(3):
        tr.push(s)
        assert d.cycle() is None
    assert tr.sent == []
    tr.push(ArmRequest(True, token="a"))
    tr.push(_states(1, seed=3)[0])
    d.cycle()
    assert d.armed and tr.replies[-1] == ("a", True, "armed") and len(tr.sent) == 1
    report = d.run(cycles=3)
    assert not tr.sent[-1][1].any() and "shutdown: all thrusters off" in [e["event"] for e in report["events"]]
    assert report["counters"]["cycles"] == 3


def test_mission_switch_takes_effect_on_the_next_cycle(policy):
    d, tr = _daemon(policy, arm_on_start=True)
    new = (0.5, 0.9, 0.2, 0.6, 0.0)
    states = _states(3)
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
    d, tr = _daemon(policy, arm_on_start=True, rate_hz=50, watchdog_periods=2)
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


# ---------------------------------------------------------------------------------------------- links
def test_daemon_over_mavlink_matches_the_policy_and_rejects_unsigned_commands(policy, tmp_path):
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links import read_key
    from hypergnc.links.mavlink import CMD_ARM_DISARM, MavlinkTransport
    from hypergnc.rotation import yaw_quat

    key_file = tmp_path / "k.key"
    key_file.write_text(os.urandom(32).hex())
    key = read_key(key_file)
    port = free_udp_port()
    plant_unsigned = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8)
    tr = MavlinkTransport(f"udpout:127.0.0.1:{port}", 3, 8, key=key)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    try:
        tr.send_status({"armed": False, "command": np.zeros(8)})
        _wait(lambda: (plant_unsigned.poll(0.0), plant_unsigned.last_heartbeat or True)[1])
        plant_unsigned.send_command_long(CMD_ARM_DISARM, 1.0)
        time.sleep(0.05)
        d.cycle()
        assert not d.armed and tr.counters["unsigned_rejected"] >= 1
        plant_unsigned.close()
        plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8, key=key)
        tr.send_status({"armed": False, "command": np.zeros(8)})
        _wait(lambda: (plant.poll(0.0), True)[1])
        plant.send_command_long(CMD_ARM_DISARM, 1.0)
        time.sleep(0.05)
        d.cycle()
        assert d.armed
        _wait(lambda: (plant.poll(0.0), plant.acks)[1])
        assert plant.acks[-1] == (CMD_ARM_DISARM, 0)  # MAV_RESULT_ACCEPTED
        ref = Policy.load(FP)
        ref.set_embedding(policy.spec.task("docking").embedding_mean())
        builder = ObservationBuilder(policy.spec)
        mission = Mission("docking", goal_pos_w=np.array([0.5, 0.3]), goal_att=0.5)
        prev = np.zeros(8)
        for k, s in enumerate(_states(10, seed=5)):
            plant.send_state(1000 + k, s.pos_w, yaw_quat(s.att), s.lin_vel_w, s.ang_vel_b)
            time.sleep(0.02)
            cmd = d.cycle()
            got = _wait(lambda k=k: (plant.poll(0.0), plant.echo_stamps and plant.echo_stamps[-1][1] == 1000 + k)[1])
            assert got
            # the daemon saw float32 state values (MAVLink fields are float32)
            f32 = RobotState(np.float32(s.pos_w).astype(float), float(np.float32(s.att)),
                             np.float32(s.lin_vel_w).astype(float), np.float32(s.ang_vel_b).astype(float))
            expected = ref.act(builder.build(f32, mission, prev))
            assert np.array_equal(cmd, expected) and np.array_equal(plant.outputs(), expected)
            prev = expected
    finally:
        tr.close()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from([0x100, 0x101, 0x120, 0x121, 0x122, 0x123, 0x130, 0x7FF]),
                          st.binary(min_size=0, max_size=8)), min_size=1, max_size=20))
def test_fuzzed_can_frames_never_crash_the_daemon_or_reach_the_thrusters(policy, frames):
    import can

    channel = f"fuzz-{os.getpid()}"
    src = can.Bus(channel=channel, interface="virtual")
    tr = hcan.CanTransport(3, True, channel=channel)
    d = Daemon(policy, tr, DOCK, DaemonCfg(arm_on_start=True))
    sent = []
    tr.send_command = lambda c: sent.append(np.array(c))
    try:
        for can_id, data in frames:
            src.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        d.cycle()
        # random bytes never make a valid 4-frame state, so nothing but all-off may go out
        assert all(not c.any() for c in sent)
    finally:
        tr.close()
        src.shutdown()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=10))
def test_fuzzed_mavlink_datagrams_never_crash_the_daemon(policy, datagrams):
    import socket

    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import MavlinkTransport

    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8)
    d = Daemon(policy, tr, DOCK, DaemonCfg(arm_on_start=True))
    sent = []
    tr.send_command = lambda c: sent.append(np.array(c))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data in datagrams:
                s.sendto(b"\xfd" + data, ("127.0.0.1", port))
        time.sleep(0.01)
        d.cycle()
        assert all(not c.any() for c in sent)
    finally:
        tr.close()


# ---------------------------------------------------------------------------------------------- harness
# Measured (4 runs per link, time scale 4, shipped platform policy): time to all-off 0.30-0.35 s for a link drop (the
# board's TTL), 0.60-0.80 s for corrupted frames and 0.60-0.75 s for 1 s-late states (the daemon's 3-period stale
# limit, 0.6 s, plus up to one cycle); docking e_p 0.006-0.010 m after the faults (0.009-0.056 m with the previous
# policy). A daemon whose stale limit doubled (1.2 s) fails these.
TIME_TO_SAFE_S = 1.05
DELAY_TO_SAFE_S = 1.05
FAULTED_DOCKING_E_P = 0.10


@pytest.mark.parametrize("link", ["mavlink", "can"])
def test_harness_flies_and_every_fault_ends_safe(link):
    from hypergnc.hil.harness import parse_fault, run_hil

    mission = [{"task": "docking", "goal": [0.6, 0.4], "goal_att": 0.8, "duration_s": 24}]
    faults = [parse_fault("link_drop:6:2"), parse_fault("corrupt:12:2")]
    r = run_hil(FP, link, "sim", mission, faults, seed=0, time_scale=4.0, echo=lambda *_: None)
    assert r["daemon"]["mission_complete"]
    for f in r["faults"]:
        assert f["ended_safe"] and f["recovered"], f
        assert f["time_to_safe_s"] <= TIME_TO_SAFE_S, f
    assert r["frames_rejected"] > 0  # the corrupted frames
    assert r["latency_us"]["p50"] is not None and r["metrics"]["phases"][0]["task"] == "docking"
    assert r["metrics"]["phases"][0]["e_p"] < FAULTED_DOCKING_E_P


@pytest.mark.parametrize("link", ["mavlink", "can"])
def test_harness_flies_intball2_over_the_link(link):
    """6-DOF over the real codecs: quaternion state in (MAVLink ODOMETRY / CAN state frames), 8 duties out.
    Measured (3 runs per link): e_p 0.7-1.0 mm, e_o 1-3 mrad, once on MAVLink 9.9 mm / 0.10 rad (the loop's own
    thread timing); a wrong 6-DOF decode misses by metres and radians."""
    from hypergnc.hil.harness import run_hil

    mission = [{"task": "docking", "goal": [0.6, 0.4, -0.3], "goal_att": [0.9553, 0.0, 0.2955, 0.0],
                "duration_s": 30}]
    r = run_hil(ROOT / "models" / "intball2" / "bundle", link, "sim", mission, [], seed=0, time_scale=4.0,
                echo=lambda *_: None)
    assert r["mission_ok"] and r["daemon"]["mission_complete"]
    (phase,) = r["metrics"]["phases"]
    assert phase["e_p"] < 0.03 and phase["e_o"] < 0.3, phase
    c = r["daemon"]["counters"]
    assert c.get("bad_states", 0) == 0 and c.get("safe_cycles", 0) == 0 and c["states"] >= 4 * c["cycles"] - 8


def test_harness_delay_goes_safe_on_the_source_clock_and_a_stuck_valve_is_flown_against():
    from hypergnc.hil.harness import parse_fault, run_hil

    mission = [{"task": "docking", "goal": [0.6, 0.4], "goal_att": 0.8, "duration_s": 36}]
    faults = [parse_fault("delay:6:3:1.0"), parse_fault("stuck_thruster:16:2:2")]
    r = run_hil(FP, "mavlink", "sim", mission, faults, seed=0, time_scale=4.0, echo=lambda *_: None)
    delay, stuck = r["faults"]
    # states 1 s late carry their source stamps: the daemon sees them age past 3 periods and goes all-off
    assert delay["ended_safe"] and delay["recovered"], delay
    assert delay["time_to_safe_s"] <= DELAY_TO_SAFE_S, delay
    assert r["daemon"]["counters"].get("old_state_cycles", 0) + r["daemon"]["counters"].get("stale_cycles", 0) > 0
    # a valve stuck open cannot be switched off: the loop flies against it and docks again afterwards
    assert stuck["ended_safe"] and stuck["max_speed_mps"] < 1.0, stuck
    assert stuck["recovered"] and stuck["goal_error_after_m"] <= 0.15, stuck
    assert r["daemon"]["mission_complete"]


def test_parse_fault_errors():
    from hypergnc.hil.harness import HilError, parse_fault

    assert parse_fault("stuck_thruster:1:2:3").arg == 3
    for bad, msg in (("link_drop:1", "expected"), ("boom:1:2", "kind"), ("delay:a:2", "numbers"),
                     ("corrupt:1:2:5", "fraction"), ("link_drop:1:0", "DURATION")):
        with pytest.raises(HilError, match=msg):
            parse_fault(bad)


def test_run_command_flies_against_the_plant(tmp_path):
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.rotation import yaw_quat

    port = free_udp_port()
    plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8)
    log = tmp_path / "cycles.csv"
    proc = subprocess.Popen([sys.executable, "-m", "hypergnc.cli", "run", "--model", str(FP), "--mavlink",
                             f"udpout:127.0.0.1:{port}", "--arm", "--rate", "20", "--duration", "4", "--log",
                             str(log), "--mission", str(_mission_file(tmp_path))], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 60:
            plant.poll(time.monotonic())
            plant.send_state(int(time.monotonic() * 1e6), [0.0, 0.0], yaw_quat(0.0), [0.0, 0.0], [0.0])
            time.sleep(0.02)
        out, _ = proc.communicate(timeout=30)
        for _ in range(20):
            plant.poll(time.monotonic())
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
        plant.close()
    assert proc.returncode == 0, out
    rows = [ln.split(",") for ln in log.read_text().splitlines()[1:]]
    flown = [r for r in rows if r[4] == "1" and r[5] == "" and any(float(c) > 0 for c in r[7].split())]
    assert len(flown) > 10, "the daemon must actually fly (not sit in safe mode): " + out[-500:]
    assert plant.commands_rx > 10 and plant.heartbeats >= 1
    assert plant.last_heartbeat.type == 45  # MAV_TYPE_SPACECRAFT_ORBITER
    assert not plant.outputs().any()  # the last command: all off
    assert "stopped after" in out and log.read_text().count("\n") > 10


def _mission_file(tmp_path):
    import json

    path = tmp_path / "m.json"
    path.write_text(json.dumps(DOCK))
    return path


def test_board_one_duty_half_does_not_keep_the_other_half_alive():
    """Issue item 7: only the 0-3 half arriving kept 4-7 firing for as long as it arrived."""
    b = can_board.BoardEmulator()
    lo, hi = hcan.encode_thruster_cmd([1.0] * 8, 1, 100, binary=False)
    assert b.receive(lo, 0.0) and b.receive(hi, 0.0)
    for k in range(2, 10):  # only the low half keeps coming, every 50 ms
        lo_k, _ = hcan.encode_thruster_cmd([1.0] * 8, k, 100, binary=False)
        assert b.receive(lo_k, 50.0 * (k - 1))
        b.tick(50.0 * (k - 1))
    assert b.outputs[:4] == [1.0] * 4 and b.outputs[4:] == [0.0] * 4 and b.state == hcan.BOARD_ACTIVE
    assert b.expired == 1


def test_board_obeys_a_restarted_loop_once_its_outputs_are_off():
    """Issue item 10: a restarted loop counting seq from 1 was refused for up to ~25 s (no control, though safe)."""
    b = can_board.BoardEmulator()
    for k in range(1, 101):
        b.receive(hcan.encode_thruster_cmd([1] * 8, k, 100, binary=True)[0], 10.0 * k)
    b.tick(2000.0)  # the loop dies: every output expires
    assert b.state == hcan.BOARD_EXPIRED and b.outputs == [0.0] * 8
    assert b.receive(hcan.encode_thruster_cmd([1] * 8, 1, 100, binary=True)[0], 2010.0)  # seq 1 again: taken
    assert b.outputs == [1.0] * 8
    # while live, the window still holds: a duplicate is refused and turns everything off
    assert not b.receive(hcan.encode_thruster_cmd([1] * 8, 1, 100, binary=True)[0], 2020.0)
    assert b.outputs == [0.0] * 8


def test_extended_ids_never_reach_the_daemon_or_the_board(policy):
    """Issue item 9: a 29-bit id whose low bits read 0x130 armed the daemon."""
    import can

    channel = f"ext-{os.getpid()}"
    src = can.Bus(channel=channel, interface="virtual")
    tr = hcan.CanTransport(3, True, channel=channel)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    try:
        src.send(can.Message(arbitration_id=hcan.ID_COMMAND, data=hcan.encode_command(hcan.CMD_ARM),
                             is_extended_id=True))
        time.sleep(0.01)
        d.cycle()
        assert not d.armed and tr.counters["frames_rejected"] == 1
        src.send(can.Message(arbitration_id=hcan.ID_COMMAND, data=hcan.encode_command(hcan.CMD_ARM),
                             is_extended_id=False))
        time.sleep(0.01)
        d.cycle()
        assert d.armed
    finally:
        tr.close()
        src.shutdown()
    b = can_board.BoardEmulator()
    assert b.receive(hcan.encode_thruster_cmd([1] * 8, 1, 100, binary=True)[0], 0.0, extended=True) is None
    assert b.outputs == [0.0] * 8


def test_log_appends_across_restarts_and_a_rate_mismatch_warns(policy, tmp_path):
    log = tmp_path / "flight.csv"
    for _ in range(2):
        d, tr = _daemon(policy, log_path=str(log))
        d.run(cycles=2)
    lines = log.read_text().splitlines()
    assert lines[0].startswith("t_monotonic") and len(lines) == 1 + 4
    assert sum(ln.startswith("t_monotonic") for ln in lines) == 1
    assert _daemon(policy)[0].warnings == []
    assert "differs from the policy's control period" in _daemon(policy, rate_hz=20)[0].warnings[0]


def test_disarm_repeats_all_off_for_a_lost_datagram(policy):
    """After DISARM a single all-off frame went out; a lost one left the thrusters on until the board's TTL."""
    from hypergnc.runtime.daemon import DISARM_ALL_OFF_CYCLES

    d, tr = _daemon(policy, arm_on_start=True)
    tr.push(_states(1)[0])
    d.cycle()
    n0 = len(tr.sent)
    tr.push(ArmRequest(False))
    for _ in range(DISARM_ALL_OFF_CYCLES + 3):
        d.cycle()
    after = [c for _, c in tr.sent[n0:]]
    assert not d.armed and len(after) == 1 + DISARM_ALL_OFF_CYCLES and not any(c.any() for c in after)


def test_a_missing_socketcan_interface_says_what_to_do():
    require("can")
    try:
        bus = hcan.open_bus("hgnc-no-such-if0", "socketcan")
    except RuntimeError as exc:
        assert "cannot open CAN bus socketcan:hgnc-no-such-if0" in str(exc)
        assert "--can-interface virtual" in str(exc)
    else:  # pragma: no cover - a kernel that has an interface of that name
        bus.shutdown()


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
    for p, task, goal in seen[5:7]:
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
    d, tr = _daemon(policy, arm_on_start=True)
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


def test_can_6dof_state_keeps_the_rotation_for_any_quaternion_sign():
    """The state frames carry only the quaternion's vector part; the receiver rebuilds w ≥ 0. A w < 0 quaternion must
    therefore be sent as -q (the same rotation), or the robot reads another attitude. Through the transport's own
    decode, for both hemispheres and a rotation of nearly 2 pi."""
    tr = hcan.CanTransport(6, binary=False, channel="hgnc-test-quat", interface="virtual")
    try:
        for k, q in enumerate(([0.6, 0.0, 0.8, 0.0], [-0.6, 0.0, 0.8, 0.0], [-0.9, 0.3, -0.1, 0.3],
                               [math.cos(3.0), 0.0, 0.0, math.sin(3.0)])):
            q = np.asarray(q) / np.linalg.norm(q)
            ev = None
            for can_id, data in hcan.encode_state([0.1, 0.2, 0.3], q, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], k):
                ev = tr._decode(can_id, data) or ev
            assert ev is not None
            assert abs(abs(float(np.dot(ev.att, q))) - 1.0) < 1e-4, (q, ev.att)  # ±q: the same rotation
    finally:
        tr.close()


def test_hil_flight_log_is_mcap_with_state_command_and_events_and_plots(tmp_path):
    """`hil --log F.mcap`: the mcap library reads state, command, mission, timing and event channels with their
    JSON schemas; a second flight to the same name keeps the first; `hypergnc plot` draws the four PNGs."""
    from mcap.reader import make_reader

    from hypergnc.hil.harness import run_hil
    from hypergnc.logplot import plot_log

    log = tmp_path / "flight.mcap"
    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 3.0},
              {"task": "point_navigation", "goal": [0.0, 0.0], "duration_s": 2.0}]
    r = run_hil(FP, "can", "sim", phases, [], time_scale=4.0, echo=lambda *_: None, log_path=str(log))
    assert r["daemon"]["log_path"] == str(log)
    with open(log, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()}
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        msgs = [(c.topic, json.loads(m.data)) for _, c, m in reader.iter_messages()]
    assert {"/hypergnc/state", "/hypergnc/command", "/hypergnc/mission", "/hypergnc/events",
            "/hypergnc/timing"} <= topics and set(schemas.values()) == {"jsonschema"}
    assert counts["/hypergnc/command"] >= 20 and counts["/hypergnc/state"] >= 20
    events = [m["event"] for t, m in msgs if t == "/hypergnc/events"]
    assert "armed" in events and any(e.startswith("phase 2/2: point_navigation") for e in events)
    flown = [m for t, m in msgs if t == "/hypergnc/command" and m["safe"] is None and m["armed"]]
    assert flown and all(len(m["command"]) == 8 for m in flown)
    assert {m["task"] for t, m in msgs if t == "/hypergnc/mission"} == {"docking", "point_navigation"}
    r2 = run_hil(FP, "can", "sim", phases[:1], [], time_scale=4.0, echo=lambda *_: None, log_path=str(log))
    assert r2["daemon"]["log_path"] == str(tmp_path / "flight.1.mcap") and log.stat().st_size > 0
    pngs = plot_log(log, tmp_path / "plots")
    assert [p.name for p in pngs] == ["trajectory.png", "errors.png", "thrusters.png", "timing.png"]
    assert all(p.stat().st_size > 5000 for p in pngs)


def test_daemon_events_go_to_python_logging(policy, caplog):
    """Arming logs at info, a failsafe at warning, on the hypergnc.daemon logger (journald under systemd)."""
    import logging

    caplog.set_level(logging.INFO, logger="hypergnc")
    d, tr = _daemon(policy, arm_on_start=True)
    d.cycle(time.monotonic())  # armed, no state yet: safe
    recs = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "hypergnc.daemon"]
    assert any(lvl == logging.INFO and msg.endswith("armed") for lvl, msg in recs)
    assert any(lvl == logging.WARNING and "SAFE: no fresh state" in msg for lvl, msg in recs)


def test_hil_on_socketcan_says_how_to_make_a_vcan_where_the_kernel_has_none():
    """`hil --link can --can-interface socketcan --can-channel vcan0` flies on a real SocketCAN bus (candump can
    watch); where the kernel has no such interface the error says how to create one."""
    require("can")
    from hypergnc.hil.harness import HilError, run_hil

    with pytest.raises(HilError, match="needs --can-channel"):
        run_hil(FP, "can", "sim", DOCK, [], echo=lambda *_: None, can_bus=("socketcan", None))
    try:
        r = run_hil(FP, "can", "sim", [dict(DOCK[0], duration_s=4)], [], time_scale=4.0, echo=lambda *_: None,
                    can_bus=("socketcan", "hgncvcan9"))
    except RuntimeError as exc:
        assert "cannot open CAN bus socketcan:hgncvcan9" in str(exc) and "ip link add dev vcan0 type vcan" in str(exc)
    else:  # pragma: no cover - a kernel with that interface
        assert r["daemon"]["mission_complete"]
