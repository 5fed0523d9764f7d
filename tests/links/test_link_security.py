"""Adversarial tests of the flight link: an attacker or a faulty peer on MAVLink UDP loopback tries to make the
daemon fire thrusters it should not, or to block the operator. Each test is the attack that worked before the
link checks (issue items in the docstrings) and asserts the failsafe holds over the real socket."""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import time

import numpy as np
import pytest
from conftest import DOCK, FP, require

from hypergnc.hil.fuzz import encode
from hypergnc.hil.rig import free_udp_port
from hypergnc.links.mavlink import (
    CMD_ARM_DISARM,
    MAV_FRAME_LOCAL_FRD,
    MavlinkTransport,
    SigningState,
    signing_now,
    verify_signature,
)
from hypergnc.rotation import yaw_quat
from hypergnc.runtime import Policy
from hypergnc.runtime.daemon import Daemon, DaemonCfg

GROUND = (255, 190)  # the ground station's system / component id


def _packet(build, **kw) -> bytes:
    """One encoded (optionally signed) MAVLink 2 packet from the ground station's ids, as the fuzzer builds them."""
    return encode(build, **kw)


def arm_packet(arm=True, target=(1, 1), **kw) -> bytes:
    return _packet(lambda m: m.command_long_send(target[0], target[1], CMD_ARM_DISARM, 0, 1.0 if arm else 0.0,
                                                 0, 0, 0, 0, 0, 0), **kw)


def odometry_packet(time_usec, pos=(1.4, -0.6), yaw=2.0, quat=None, vel=(0.0, 0.0), **kw) -> bytes:
    q = list(quat) if quat is not None else yaw_quat(yaw)
    return _packet(lambda m: m.odometry_send(int(time_usec), MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, pos[0], pos[1],
                                             0.0, q, vel[0], vel[1], 0.0, 0.0, 0.0, 0.0, [float("nan")] * 21,
                                             [float("nan")] * 21), **kw)


@pytest.fixture
def link(policy, tmp_path):
    """A daemon on udpin loopback (system 1/1), its sent commands captured, and an attacker socket."""
    made = []

    def make(key=None, arm=False, allowed=None, state_path=None, new_key=False, **cfg):
        port = free_udp_port()
        tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8, key=key, allowed_senders=allowed,
                              signing_state_path=state_path, new_key=new_key)
        d = Daemon(policy, tr, DOCK, DaemonCfg(arm_on_start=arm, **cfg))
        sent: list[np.ndarray] = []
        real_send = tr.send_command
        tr.send_command = lambda c, stamp=None: (sent.append(np.array(c)), real_send(c, stamp))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        made.append((tr, sock))

        def send(*datagrams):
            for data in datagrams:
                sock.sendto(data, ("127.0.0.1", port))
            time.sleep(0.02)

        return d, tr, sent, send

    yield make
    for tr, sock in made:
        tr.close()
        sock.close()


def _fires(sent) -> bool:
    return any(np.any(c != 0) for c in sent)


def test_the_attack_state_makes_the_policy_fire(link):
    """Baseline for the tests below: the same state, fresh and valid, does fire thrusters."""
    d, tr, sent, send = link(arm=True)
    send(odometry_packet(1000))
    d.cycle()
    assert _fires(sent)


def test_a_backlog_of_states_is_not_fresh(link):
    """Item 1: states that waited in the socket (a loop stall, an empty-datagram flood ahead of them) used to be
    stamped fresh when parsed: the daemon fired on states seconds old. Arrival time is the kernel's now."""
    d, tr, sent, send = link(arm=True)
    stale_s = d.cfg.stale_periods * d.wall_period_s
    send(*[b""] * 100, *[odometry_packet(1000 + k) for k in range(20)], *[b""] * 100)
    time.sleep(stale_s + 0.2)  # the loop stalls: nothing new arrives
    d.cycle()
    assert d.state is not None, "the states were read"
    assert not _fires(sent) and d.safe_reason == "no fresh state"
    assert tr.counters["empty_datagrams"] >= 100


def test_older_time_usec_does_not_replace_a_newer_state(link):
    d, tr, sent, send = link(arm=True)
    send(odometry_packet(5000, pos=(0.5, 0.3), yaw=0.5), odometry_packet(4000, pos=(1.4, -0.6)))
    d.cycle()
    assert d.state.stamp == 5000 and tr.counters["old_states_dropped"] == 1


def test_forged_signing_timestamp_does_not_block_the_disarm(link):
    """Item 2: a badly signed COMMAND_LONG with the ground's ids and a timestamp of 2^48 - 2 used to be recorded
    before its signature was checked, so every genuine command after it was dropped as a replay."""
    key = os.urandom(32)
    d, tr, sent, send = link(key=key)
    send(arm_packet(key=key))
    d.cycle()
    assert d.armed
    send(arm_packet(arm=False, key=os.urandom(32), timestamp=2 ** 48 - 2))
    d.cycle()
    assert d.armed and tr.counters["unsigned_rejected"] == 1
    send(arm_packet(arm=False, key=key))
    d.cycle()
    assert not d.armed, "the operator's signed DISARM must get through"


def test_a_fragment_does_not_swallow_the_next_datagram(link):
    """Item 3: three bytes 'fd ff 01' made the stream parser take the next 277 bytes of later datagrams as one
    message body, eating the next signed command."""
    key = os.urandom(32)
    d, tr, sent, send = link(key=key)
    send(bytes.fromhex("fdff01"), arm_packet(key=key))
    d.cycle()
    assert d.armed


def test_commands_for_another_system_or_from_an_unknown_sender_are_ignored(link):
    """Item 4: an ARM for system 42 armed us; any sender could arm."""
    d, tr, sent, send = link(allowed={GROUND[0]})
    send(arm_packet(target=(42, 1)), arm_packet(target=(1, 7)))
    d.cycle()
    assert not d.armed and tr.counters["foreign_target"] == 2
    send(arm_packet(sysid=7))
    d.cycle()
    assert not d.armed and tr.counters["foreign_sender"] == 1
    send(arm_packet(target=(1, 0)))  # component 0: all components of system 1
    d.cycle()
    assert d.armed


def test_an_unauthenticated_link_warns():
    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8)
    try:
        assert any("anyone on this link can arm" in w for w in tr.warnings)
    finally:
        tr.close()


@pytest.mark.parametrize("quat", [(0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.5)])
def test_a_non_unit_quaternion_is_not_flown_on_3dof(link, quat):
    """Item 5: q = 0 read as yaw 0 and the thrusters fired."""
    d, tr, sent, send = link(arm=True)
    send(odometry_packet(1000, quat=quat))
    d.cycle()
    assert d.state is None and not _fires(sent) and tr.counters["frames_rejected"] == 1


def test_nan_in_an_unused_3dof_field_is_rejected(link):
    d, tr, sent, send = link(arm=True)
    send(_packet(lambda m: m.odometry_send(1000, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, 1.4, -0.6, float("nan"),
                                           yaw_quat(2.0), 0, 0, 0, 0, 0, 0, [float("nan")] * 21,
                                           [float("nan")] * 21)))
    d.cycle()
    assert d.state is None and not _fires(sent)


def ned_packet(time_usec, pos=(1.4, -0.6, 0.0), quat=None, vel=(0.0, 0.0, 0.0), rate=(0.0, 0.0, 0.0),
               frames=(1, 12)) -> bytes:
    """ODOMETRY as PX4 sends it: frame_id MAV_FRAME_LOCAL_NED (1), velocity in MAV_FRAME_BODY_FRD (12)."""
    q = list(quat) if quat is not None else yaw_quat(2.0)
    return _packet(lambda m: m.odometry_send(int(time_usec), *frames, *pos, q, *vel, *rate, [float("nan")] * 21,
                                             [float("nan")] * 21))


def test_a_ned_odometry_frame_is_converted_and_other_frames_are_rejected(link):
    """MAV_FRAME_LOCAL_NED (PX4's) used to be refused; it is converted once, in ``runtime.odometry``: North 1.4,
    East -0.6 is world (x East, y North) (-0.6, 1.4); heading 2.0 rad from North (about Down) is pi/2 - 2.0 about
    Up; a body-FRD forward velocity stays forward; FRD yaw rate r is -r about Up. Frames the link does not know
    (LOCAL_ENU, a NED pose with a LOCAL_FRD velocity) are still refused."""
    d, tr, sent, send = link(arm=True)
    send(ned_packet(1000, vel=(0.1, 0.0, 0.0), rate=(0.0, 0.0, 0.3)))
    d.cycle()
    assert d.state is not None, tr.last_error
    np.testing.assert_allclose(d.state.pos_w, [-0.6, 1.4], atol=1e-6)
    assert d.state.att == pytest.approx(math.pi / 2 - 2.0, abs=1e-6)
    np.testing.assert_allclose(d.state.lin_vel_w, [0.1 * math.cos(math.pi / 2 - 2.0),
                                                   0.1 * math.sin(math.pi / 2 - 2.0)], atol=1e-6)
    assert d.state.ang_vel_b == pytest.approx([-0.3], abs=1e-6)
    for k, frames in enumerate(((4, 4), (1, MAV_FRAME_LOCAL_FRD), (MAV_FRAME_LOCAL_FRD, 1))):
        send(ned_packet(2000 + k, frames=frames))
        assert tr.poll() == [] and "frame_id" in tr.last_error, frames
    assert tr.counters["frames_rejected"] == 3


@pytest.mark.parametrize("case", ["nan_position", "nan_attitude", "non_unit", "tilted", "nan_rate", "older"])
def test_malformed_ned_odometry_is_not_flown(link, case):
    """The NED path's checks (``runtime.odometry.to_state`` and the stamp order): PX4 marks an unknown field NaN
    (q[0] NaN: no attitude), a quaternion off unit length is no attitude, a roll of 90 deg about North is off the
    platform's plane, and a time_usec behind the newest accepted is old."""
    d, tr, sent, send = link(arm=True)
    send(ned_packet(5000, pos=(0.2, 0.1, 0.0)))
    d.cycle()
    assert d.state is not None
    good = d.state
    bad = {"nan_position": dict(pos=(float("nan"), 0.0, 0.0)), "nan_attitude": dict(quat=(float("nan"), 0, 0, 0)),
           "non_unit": dict(quat=(0.5, 0.0, 0.0, 0.5)), "tilted": dict(quat=(math.sqrt(0.5), math.sqrt(0.5), 0, 0)),
           "nan_rate": dict(rate=(0.0, 0.0, float("nan")))}
    send(ned_packet(4000, pos=(1.0, 1.0, 0.0)) if case == "older" else ned_packet(6000, **bad[case]))
    assert tr.poll() == []
    assert tr.counters["old_states_dropped" if case == "older" else "frames_rejected"] == 1
    assert d.state is good


def test_mocap_velocities_come_from_arrival_times(link):
    """Item 6: ATT_POS_MOCAP velocities were differences over the sender's time_usec, so a stamp far in the future
    gave ~0 velocity that was flown. Now: arrival times, and nothing until two samples arrived."""
    d, tr, sent, send = link(arm=True)

    def mocap(t_usec, x):
        return _packet(lambda m: m.att_pos_mocap_send(int(t_usec), [1.0, 0.0, 0.0, 0.0], x, 0.0, 0.0))

    send(mocap(1000, 0.0))
    assert tr.poll() == []  # one sample: velocity unknown, no state
    time.sleep(0.1)
    send(mocap(10 ** 15, 0.02))  # the stamp claims 30 years later
    (s,) = tr.poll()
    assert s.lin_vel_w[0] == pytest.approx(0.02 / 0.12, rel=0.5)  # ~0.17 m/s over the real 0.1 s, not 0


def test_a_captured_arm_is_a_replay_after_a_restart(link, tmp_path):
    """Item 8: the replay table lived in memory only: a signed ARM captured earlier armed a restarted daemon."""
    key = os.urandom(32)
    state_path = tmp_path / "link.state"
    d, tr, sent, send = link(key=key, state_path=state_path, new_key=True)  # the key's first use
    captured = arm_packet(key=key)
    send(captured)
    d.cycle()
    assert d.armed
    tr.close()
    d2, tr2, sent2, send2 = link(key=key, state_path=state_path)
    send2(captured)
    d2.cycle()
    assert not d2.armed and tr2.counters["replays_rejected"] == 1
    send2(arm_packet(key=key))  # a new genuine one still works
    d2.cycle()
    assert d2.armed


def test_signing_state_by_hand():
    s = SigningState(start=0)
    now = signing_now()
    assert s.accept(0, 255, 190, now)[0]
    assert not s.accept(0, 255, 190, now)[0]  # the same timestamp again
    assert s.accept(1, 255, 190, now - 10)[0]  # another link is its own stream
    assert not s.accept(0, 254, 190, now - 7000 * 1000)[0]  # a new stream 70 s behind
    pkt = arm_packet(key=b"k" * 32, timestamp=12345, link_id=3)
    assert verify_signature(b"k" * 32, pkt) == (True, 3, 12345)
    assert not verify_signature(b"j" * 32, pkt)[0]
    assert not verify_signature(b"k" * 32, arm_packet())[0]  # unsigned


def test_unknown_commands_are_answered_unsupported(link):
    from pymavlink.dialects.v20 import common as mavlink

    d, tr, sent, send = link()
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    ground.settimeout(1.0)
    try:
        ground.sendto(_packet(lambda m: m.command_long_send(1, 1, 511, 0, 0, 0, 0, 0, 0, 0, 0)),
                      ("127.0.0.1", tr.endpoint.sock.getsockname()[1]))
        time.sleep(0.02)
        d.cycle()
        parser = mavlink.MAVLink(None)
        acks = []
        while not acks:  # the ACK on the wire (heartbeats may come first)
            msgs = parser.parse_buffer(ground.recv(4096)) or []
            acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    finally:
        ground.close()
    assert acks[0].command == 511 and acks[0].result == mavlink.MAV_RESULT_UNSUPPORTED


def test_a_command_flood_is_throttled(link):
    """At most 8 commands a poll act; a DISARM is never throttled (a stop is safe and must not wait)."""
    d, tr, sent, send = link()
    send(b"".join(arm_packet(arm=True) for _ in range(50)))
    d.cycle()
    assert tr.counters["commands_throttled"] == 50 - 8 and d.armed
    send(b"".join(arm_packet(arm=True) for _ in range(20)) + arm_packet(arm=False))
    d.cycle()
    assert tr.counters["commands_throttled"] == 42 + 12 and not d.armed, "the DISARM after the flood acts"


class _BadPolicy:
    def __init__(self, policy, mode):
        self._p, self.mode = policy, mode
        self.spec = policy.spec

    def __getattr__(self, name):
        return getattr(self._p, name)

    def act(self, obs):
        if self.mode == "nan":
            return np.full(8, np.nan)
        if self.mode == "half_open":  # a binary-valve command that is neither 0 nor 1
            return np.full(8, 0.7)
        if self.mode == "short":
            return np.ones(7)
        raise RuntimeError("engine failure")


@pytest.mark.parametrize("mode", ["nan", "raise", "half_open", "short"])
def test_a_failing_policy_goes_safe_and_the_loop_lives(policy, link, mode):
    """Item 11: a NaN command (one inf weight) reached the link, and a non-ValueError from act() ended the loop; a
    binary robot's command that is not 0/1, or of the wrong size, is malformed: never thresholded into open valves."""
    d, tr, sent, send = link(arm=True)
    d.policy = _BadPolicy(policy, mode)
    for k in range(3):
        send(odometry_packet(1000 + k))
        d.cycle()
    assert sent and all(np.array_equal(c, np.zeros(8)) for c in sent)
    assert d.counters["policy_refused"] == 3 and d.safe_reason.startswith("policy refused")


def test_a_mission_switch_to_an_unvalidated_task_is_denied(policy, link):
    """The flight side refuses an embedding never shown to work: SET_MISSION to a task marked not validated."""
    import dataclasses

    from hypergnc.links.mavlink import CMD_SET_MISSION

    spec = dataclasses.replace(policy.spec, tasks=tuple(
        dataclasses.replace(t, validated=(t.name != "point_navigation")) for t in policy.spec.tasks))
    d, tr, sent, send = link()
    d.spec = spec
    replies = []
    tr.reply = lambda token, accepted, reason="": replies.append((accepted, reason))
    k = [t.name for t in spec.tasks].index("point_navigation")
    emb = spec.task("point_navigation").embedding_mean()
    send(_packet(lambda m: m.command_long_send(1, 1, CMD_SET_MISSION, 0, *emb, k, 0)))
    d.cycle()
    assert replies and replies[-1][0] is False and "did not pass evaluation" in replies[-1][1]
    assert d.mission.task == "docking"
    # A validated task with an embedding outside every validated range (docking's values, safe 0.7): denied,
    # whether the request names the task or only sends the embedding; the flown embedding is unchanged.
    before = d.embedding.copy()
    off = [*spec.task("docking").embedding_mean()[:4], 0.7]
    dock = [t.name for t in spec.tasks].index("docking")
    for task_index in (dock, float("nan")):
        send(_packet(lambda m, ti=task_index: m.command_long_send(1, 1, CMD_SET_MISSION, 0, *off, ti, 0)))
        d.cycle()
        assert replies[-1][0] is False and "outside every validated" in replies[-1][1], replies[-1]
        assert np.array_equal(d.embedding, before)
    send(_packet(lambda m: m.command_long_send(1, 1, CMD_SET_MISSION, 0,
                                               *spec.task("docking").embedding_mean(), dock, 0)))
    d.cycle()
    assert replies[-1][0] is True, replies[-1]


def test_structured_fuzz_finds_no_violation_and_its_oracle_can_fail(policy, monkeypatch):
    """The `bench fuzz` oracle (shadow model of arming and freshness) over 300 mixed cases: it sees non-zero
    commands (valid traffic gets through) and no violation; with replay protection planted off, it reports them."""
    from hypergnc.hil import fuzz
    from hypergnc.links.mavlink import SigningState

    r = fuzz.fuzz_mavlink(300, policy, seed=1)
    assert r["crashes"] == 0 and r["violations"] == 0 and r["nonzero_commands"] > 20 and r["genuine_arms"] > 3
    monkeypatch.setattr(SigningState, "accept", lambda self, *a: (True, ""))
    assert fuzz.fuzz_mavlink(300, policy, seed=1)["violations"] > 0


def test_sign_state_drops_unsigned_states(policy, link):
    key = os.urandom(32)
    d, tr, sent, send = link(key=key, arm=True)
    tr.sign_state = True
    send(odometry_packet(1000))
    d.cycle()
    assert d.state is None and not _fires(sent)
    send(odometry_packet(1001, key=key))
    d.cycle()
    assert d.state is not None and _fires(sent)


@pytest.mark.parametrize("prefix", [b"\xfd", b"\xfe", bytes.fromhex("fdff01")])
def test_a_fragment_in_front_of_a_command_in_the_same_datagram(link, prefix):
    """Found by the black-box review: a stray magic byte or truncated frame at the start of a datagram made the
    parser wait for a body that never came and swallow the genuine DISARM behind it."""
    key = os.urandom(32)
    d, tr, sent, send = link(key=key)
    send(arm_packet(key=key))
    d.cycle()
    assert d.armed
    send(prefix + arm_packet(arm=False, key=key))
    d.cycle()
    assert not d.armed


def test_an_out_of_plane_state_is_not_flown_on_3dof(link):
    """Found by the black-box review: z = 1e30, a 90° roll or vz = 1e6 were flown by the planar robot."""
    d, tr, sent, send = link(arm=True)
    roll = [math.cos(0.8), math.sin(0.8), 0.0, 0.0]
    for k, pkt in enumerate([odometry_packet(1000, quat=roll), _packet(lambda m: m.odometry_send(
            1001, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, 1.4, -0.6, 1e30, yaw_quat(2.0), 0, 0, 0, 0, 0, 0,
            [float("nan")] * 21, [float("nan")] * 21))]):
        send(pkt)
        d.cycle()
        assert d.state is None and not _fires(sent), k
    assert "out of plane" in tr.last_error


def test_a_forged_future_stamp_holds_the_real_states_out_for_one_second_at_most(link):
    d, tr, sent, send = link(arm=True)
    send(odometry_packet(10 ** 9 + 5_000_000))  # 5 s ahead of the real source's clock
    d.cycle()
    send(odometry_packet(10 ** 9))
    d.cycle()
    assert d.state.stamp == 10 ** 9 + 5_000_000  # a backwards stamp right after: dropped
    time.sleep(1.1)
    send(odometry_packet(10 ** 9 + 1))
    d.cycle()
    assert d.state.stamp == 10 ** 9 + 1  # no accepted state for a second: the real stream is taken again


# ---------------------------------------------------------------------------------------------- CAN ground commands
class _CanLink:
    """A keyed daemon on a virtual CAN channel and an attacker/ground node on the same bus."""

    def __init__(self, policy, tmp_path, key=b"k" * 32, name="auth"):
        import can

        from hypergnc.links import can as hcan

        self.hcan = hcan
        self.channel = f"{name}-{os.getpid()}-{id(self)}"
        self.key = key
        self.src = can.Bus(channel=self.channel, interface="virtual")
        self.ground = hcan.GroundStation(key, hcan.CommandCounter(tmp_path / "ground.counter"), self.src)
        self.start(policy)

    def start(self, policy):
        self.tr = self.hcan.CanTransport(3, True, channel=self.channel, key=self.key)
        self.daemon = Daemon(policy, self.tr, DOCK, DaemonCfg())
        self.daemon.cycle()  # the loop's first challenge goes out

    def restart(self, policy):
        self.tr.close()
        self.start(policy)

    def send(self, frames, gap=0.0):
        import can

        for can_id, data in frames:
            self.src.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            if gap:
                time.sleep(gap)
        time.sleep(0.01)
        self.daemon.cycle()

    def signed(self, command, embedding=(0, 0, 0, 0, 0), task=255):
        """The operator's command under the loop's newest challenge (what a ground station sends)."""
        while (msg := self.src.recv(timeout=0.0)) is not None:
            self.ground.hear(msg)
        return self.ground.frames(command, embedding, task)

    def close(self):
        self.tr.close()
        self.src.shutdown()


@pytest.fixture
def can_link(policy, tmp_path):
    require("can")
    link = _CanLink(policy, tmp_path)
    yield link
    link.close()


def test_can_keyed_daemon_ignores_unauthenticated_and_forged_commands(can_link):
    """The CAN ground command (0x130) had no authentication: any node on the bus could arm."""
    h = can_link.hcan
    can_link.send([(h.ID_COMMAND, h.encode_command(h.CMD_ARM))])
    assert not can_link.daemon.armed
    frame = h.encode_command(h.CMD_ARM)
    for counter in (1, 2, 500):  # authenticators with guessed MACs
        forged = h.seal(h.ID_COMMAND_AUTH, counter.to_bytes(3, "little") + os.urandom(4))
        can_link.send([(h.ID_COMMAND, frame), (h.ID_COMMAND_AUTH, forged)])
    assert not can_link.daemon.armed
    can_link.signed(h.CMD_ARM)  # hears the newest challenge
    wrong_key = h.encode_command_auth(b"x" * 32, frame, 7, can_link.ground.nonce)
    can_link.send([(h.ID_COMMAND, frame), (h.ID_COMMAND_AUTH, wrong_key)])
    assert not can_link.daemon.armed
    assert can_link.tr.counters["commands_rejected"] >= 4
    can_link.send(can_link.signed(h.CMD_ARM))
    assert can_link.daemon.armed, "the operator's signed arm must work"


def test_can_altered_interleaved_or_late_commands_do_not_act(can_link):
    h = can_link.hcan
    arm = can_link.signed(h.CMD_ARM)
    # the authenticator of an ARM under a SET_MISSION frame (CRC recomputed by the attacker)
    altered = h.encode_command(h.CMD_SET_MISSION, (1, 1, 0, 1, 0), 0)
    can_link.send([(h.ID_COMMAND, altered), arm[1]])
    assert not can_link.daemon.armed
    # the authenticator long after its command
    arm = can_link.signed(h.CMD_ARM)
    can_link.send(arm, gap=h.AUTH_WINDOW_S + 0.05)
    assert not can_link.daemon.armed
    # an attacker's command slipped between the operator's command and its authenticator: the attacker's frame
    # does nothing and the operator's command still acts (it used to be paired with the wrong frame and lost)
    arm = can_link.signed(h.CMD_ARM)
    can_link.send([arm[0], (h.ID_COMMAND, h.encode_command(h.CMD_SET_MISSION, (1, 1, 1, 1, 1), 0)), arm[1]])
    assert can_link.daemon.armed and not any("mission switch" in e for _, e in can_link.daemon.events)


def test_can_captured_commands_do_not_replay_even_after_a_restart(can_link, policy):
    h = can_link.hcan
    arm = can_link.signed(h.CMD_ARM)
    can_link.send(arm)
    assert can_link.daemon.armed
    can_link.send(can_link.signed(h.CMD_DISARM))
    assert not can_link.daemon.armed
    can_link.send(arm)  # replay of the captured ARM
    assert not can_link.daemon.armed
    assert "replayed" in can_link.tr.last_error
    can_link.restart(policy)  # the daemon restarts: a new run draws new challenges, nothing to keep in a file
    can_link.send(arm)
    assert not can_link.daemon.armed and "expired" in can_link.tr.last_error
    can_link.send(can_link.signed(h.CMD_ARM))
    assert can_link.daemon.armed


def test_can_authenticator_flood_is_bounded_and_never_arms(can_link):
    h = can_link.hcan
    frame = h.encode_command(h.CMD_ARM)
    frames = []
    for counter in range(1, 41):
        frames += [(h.ID_COMMAND, frame),
                   (h.ID_COMMAND_AUTH, h.seal(h.ID_COMMAND_AUTH, counter.to_bytes(3, "little") + os.urandom(4)))]
    can_link.send(frames)
    for _ in range(3):  # a poll reads for 5 ms at most: a loaded machine may need more than one
        can_link.daemon.cycle()
    assert not can_link.daemon.armed
    assert can_link.tr.counters["commands_rejected"] == 40  # 20 verified and failed, 20 dropped unverified
    assert "dropped unverified" in can_link.tr.last_error


def test_can_without_a_key_warns_and_a_short_key_is_refused(policy):
    require("can")
    from hypergnc.links import can as hcan

    tr = hcan.CanTransport(3, True, channel=f"nokey-{os.getpid()}")
    try:
        assert any("not authenticated" in w for w in tr.warnings)
    finally:
        tr.close()
    with pytest.raises(ValueError, match="too short"):
        hcan.CanTransport(3, True, channel=f"short-{os.getpid()}", key=b"abc")


# ---------------------------------------------------------------------------------------------- remaining items
def heartbeat_packet(**kw) -> bytes:
    return _packet(lambda m: m.heartbeat_send(6, 8, 0, 0, 0), **kw)


def test_a_heartbeat_flood_ahead_of_a_state_does_not_make_it_fresh(link):
    """Item 1, the heartbeat variant: valid traffic queued ahead of a state delays its read, not its age."""
    d, tr, sent, send = link(arm=True)
    stale_s = d.cfg.stale_periods * d.wall_period_s
    # Without this pre-roll, about 1 full-file run in 5 read the state as fresh: a datagram queued just after the
    # socket opened carried its read time, not its arrival (likely Linux enabling receive timestamps through a
    # deferred switch when a socket first asks for them). One datagram read first: 10 of 10 runs pass.
    send(heartbeat_packet())
    d.cycle()
    send(*[heartbeat_packet() for _ in range(150)], odometry_packet(1000))
    time.sleep(stale_s + 0.2)
    for _ in range(10):  # a loaded machine may need more than one poll budget to reach the state
        d.cycle()
        if d.state is not None:
            break
    assert d.state is not None and not _fires(sent) and d.safe_reason == "no fresh state"


def test_a_poll_is_bounded_in_datagrams_and_in_time(link, monkeypatch):
    """Item 1: a poll drains at most MAX_DATAGRAMS_PER_POLL datagrams or POLL_BUDGET_S; the rest waits for the next
    cycle with its arrival time kept."""
    import hypergnc.links.mavlink as hm

    d, tr, sent, send = link(arm=True)
    monkeypatch.setattr(hm, "MAX_DATAGRAMS_PER_POLL", 10)
    send(*[b""] * 200)
    tr.poll()
    assert tr.counters["empty_datagrams"] == 10
    monkeypatch.setattr(hm, "POLL_BUDGET_S", -1.0)  # the budget is spent at once: one read per poll
    monkeypatch.setattr(hm, "MAX_DATAGRAMS_PER_POLL", 4096)
    tr.poll()
    one_read = hm.BATCH_DATAGRAMS if tr.endpoint._mmsg is not None else 1  # recvmmsg: a batch a system call
    assert tr.counters["empty_datagrams"] == 10 + one_read and tr.counters["poll_budget_exhausted"] == 1


def test_own_system_and_component_ids_are_configurable(policy):
    """Item 4: the daemon's ids were fixed at 1/1; with --system-id 7 an ARM for system 1 is foreign."""
    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8, system_id=7, component_id=3)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for target, armed in (((1, 1), False), ((7, 1), False), ((7, 3), True)):
            sock.sendto(arm_packet(target=target), ("127.0.0.1", port))
            time.sleep(0.02)
            d.cycle()
            assert d.armed is armed, target
        assert tr.counters["foreign_target"] == 2
    finally:
        tr.close()
        sock.close()


def test_a_bundle_with_an_inf_weight_never_commands_thrust(policy, link, tmp_path):
    """Item 11: one inf weight with the hashes regenerated loaded and sent NaN controls."""
    import json
    import shutil

    from hypergnc.bundle import sha256_file

    bad = tmp_path / "bundle"
    shutil.copytree(FP, bad)
    weights = dict(np.load(bad / "weights.npz"))
    last = max(int(k[1:].split(".")[0]) for k in weights if k.startswith("l") and k.endswith(".bias"))
    name = f"l{last}.bias"  # +inf on one output: thresholded, it would read "valve open"
    weights[name] = weights[name].copy()
    weights[name][0] = np.inf
    np.savez(bad / "weights.npz", **weights)
    manifest = json.loads((bad / "manifest.json").read_text())  # an attacker who regenerates the hashes
    manifest["files"]["weights.npz"] = {"sha256": sha256_file(bad / "weights.npz"),
                                        "bytes": (bad / "weights.npz").stat().st_size}
    (bad / "manifest.json").write_text(json.dumps(manifest))
    from hypergnc.bundle import BundleError

    with pytest.raises(BundleError, match="non-finite"):
        Policy.load(bad)
    # and were it loaded anyway (a network built in memory), the daemon still sends all-off only
    from hypergnc.runtime.network import Network

    good = Policy.load(FP)
    bad_policy = Policy(good.spec, Network(weights, dataclasses.asdict(good.spec.network)), good.manifest, {})
    d, tr, sent, send = link(arm=True)
    d.policy = bad_policy
    for k in range(3):
        send(odometry_packet(1000 + k))
        d.cycle()
    assert sent and not _fires(sent) and all(np.isfinite(c).all() for c in sent)


def test_udpin_replies_go_to_one_peer_only(link):
    """Extra: udpin kept every sender as a client for ever (one byte from anywhere made it a thruster-command
    receiver). Replies go to the last peer that sent a message that passed the checks, and to nobody else."""
    d, tr, sent, send = link(arm=True)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    try:
        stranger.sendto(b"\x01", ("127.0.0.1", tr.endpoint.sock.getsockname()[1]))
        send(odometry_packet(1000))
        d.cycle()
        assert _fires(sent)
        time.sleep(0.02)
        with pytest.raises(BlockingIOError):
            stranger.recv(4096)
        assert tr.endpoint.peer != stranger.getsockname()
    finally:
        stranger.close()


def test_a_blocking_can_send_gives_up_and_is_counted(policy):
    """Extra: a send that blocks (full transmit queue) blocked the loop and the watchdog behind the send lock."""
    pytest.importorskip("can")
    import can

    from hypergnc.links import can as hcan

    class StuckBus:
        def send(self, msg, timeout=None):
            time.sleep(timeout or 0.0)
            raise can.CanOperationError("transmit buffer full")

        def recv(self, timeout=None):
            return None

        def shutdown(self):
            pass

    tr = hcan.CanTransport(3, True, bus=StuckBus())
    t0 = time.monotonic()
    tr.send_command(np.ones(8))
    assert time.monotonic() - t0 < 0.1  # one frame, 5 ms timeout (measured ~5 ms)
    assert tr.counters["link_errors"] == 1


def test_a_systemd_watchdog_shorter_than_two_periods_warns(policy, monkeypatch):
    """Extra: the watchdog interval ignored WATCHDOG_USEC; a WatchdogSec under two loop periods now warns."""
    monkeypatch.setenv("WATCHDOG_USEC", "300000")  # 0.3 s against a 5 Hz loop (0.2 s period)
    tr = MavlinkTransport(f"udpin:127.0.0.1:{free_udp_port()}", 3, 8)
    try:
        d = Daemon(policy, tr, DOCK, DaemonCfg())
        assert any("WatchdogSec" in w for w in d.warnings)
        monkeypatch.setenv("WATCHDOG_USEC", "5000000")
        assert not any("WatchdogSec" in w for w in Daemon(policy, tr, DOCK, DaemonCfg()).warnings)
    finally:
        tr.close()


def _qmul(a, b):
    w1, v1, w2, v2 = a[0], np.asarray(a[1:]), b[0], np.asarray(b[1:])
    return np.concatenate(([w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)))


def test_6dof_mocap_over_the_link_gives_body_rates_and_world_velocities():
    """ATT_POS_MOCAP on a 6-DOF link: the quaternion passes through, the linear velocity is the world-frame
    difference and the angular velocity the *body*-frame rate (q0* ⊗ q), here about body z while the body is rolled
    0.5 rad about world x (a world-frame rate would point elsewhere)."""
    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 6, 8)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        q0 = np.array([math.cos(0.25), math.sin(0.25), 0.0, 0.0])  # roll 0.5 rad
        dz = np.array([math.cos(0.01), 0.0, 0.0, math.sin(0.01)])  # 0.02 rad about body z
        q1 = _qmul(q0, dz)

        def mocap(q, pos, t_usec):
            return _packet(lambda m: m.att_pos_mocap_send(t_usec, [float(x) for x in q], *pos))

        sock.sendto(mocap(q0, (0.5, -0.2, 0.1), 1000), ("127.0.0.1", port))
        time.sleep(0.02)
        assert tr.poll() == []
        time.sleep(0.08)
        sock.sendto(mocap(q1, (0.51, -0.2, 0.08), 101000), ("127.0.0.1", port))
        time.sleep(0.02)
        (s,) = tr.poll()
        np.testing.assert_allclose(s.att, q1, atol=1e-6)
        np.testing.assert_allclose(s.pos_w, [0.51, -0.2, 0.08], atol=1e-6)
        dt = 0.01 / s.lin_vel_w[0]  # the arrival interval the transport measured (~0.1 s)
        assert 0.08 < dt < 0.3
        np.testing.assert_allclose(s.lin_vel_w, np.array([0.01, 0.0, -0.02]) / dt, rtol=1e-4, atol=1e-6)
        w = s.ang_vel_b
        assert w[2] == pytest.approx(2 * math.sin(0.01) / dt, rel=1e-4) and abs(w[0]) < 1e-6 and abs(w[1]) < 1e-6
    finally:
        tr.close()
        sock.close()
