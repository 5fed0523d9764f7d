"""Flight safety, round 3: each attack that used to succeed, tried again over the real link (UDP loopback, the
virtual CAN bus, real files) from outside the daemon, with a control that shows the attack could have worked.
Real-time claims are judged from timestamps (when the stop was sent, when the daemon acted), never from counts a
stall can shave."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import DOCK, FP

from hypergnc.hil.fuzz import encode
from hypergnc.hil.rig import free_udp_port
from hypergnc.links.mavlink import CMD_ARM_DISARM, MAV_FRAME_LOCAL_FRD, MavlinkTransport
from hypergnc.rotation import yaw_quat
from hypergnc.runtime.daemon import Daemon, DaemonCfg

ACTUATOR_TARGET = 139  # SET_ACTUATOR_CONTROL_TARGET


def arm_packet(arm=True, key=None, **kw) -> bytes:
    return encode(lambda m: m.command_long_send(1, 1, CMD_ARM_DISARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0),
                  key=key, **kw)


def state_packet(time_usec, key=None, sysid=2, compid=1) -> bytes:
    q = yaw_quat(2.0)
    return encode(lambda m: m.odometry_send(int(time_usec), MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, 1.4, -0.6, 0.0,
                                            q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [float("nan")] * 21,
                                            [float("nan")] * 21), sysid=sysid, compid=compid, key=key)


def heartbeat_packet() -> bytes:
    return encode(lambda m: m.heartbeat_send(6, 8, 0, 0, 0), sysid=66, compid=1)


class Peer:
    """A UDP socket on loopback that sends to the daemon and reads what comes back."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)

    @property
    def addr(self):
        return self.sock.getsockname()

    def send(self, *datagrams) -> None:
        for data in datagrams:
            self.sock.sendto(data, ("127.0.0.1", self.port))

    def received(self) -> list:
        """Every MAVLink message that reached this socket since the last call."""
        from pymavlink.dialects.v20 import common as mavlink

        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        out = []
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return out
            out += parser.parse_buffer(data) or []

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def udp(policy, tmp_path):
    """make(**transport kw) -> (daemon, transport, port); closes what it made."""
    made = []

    def make(arm=False, rate_hz=None, **kw):
        port = free_udp_port()
        tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8, **kw)
        d = Daemon(policy, tr, DOCK, DaemonCfg(arm_on_start=arm, rate_hz=rate_hz))
        made.append(tr)
        return d, tr, port

    yield make
    for tr in made:
        tr.close()


def _cycle_until(d, cond, n=40, dt=0.01) -> bool:
    """Cycle the daemon until ``cond()`` (at most ``n`` cycles): a loaded machine may deliver a datagram late."""
    for _ in range(n):
        time.sleep(dt)
        d.cycle()
        if cond():
            return True
    return False


def _thrust(msgs) -> list:
    return [m for m in msgs if m.get_msgId() == ACTUATOR_TARGET]


# ---------------------------------------------------------------------------------------------- 1: output hijack
@pytest.mark.parametrize("mode", ["key, signed states", "key, unsigned states", "no key"])
def test_unsigned_heartbeats_and_states_from_a_stranger_never_take_the_thruster_stream(udp, mode):
    """Attack 1: with udpin, replies and thruster commands went to the last peer of an accepted message, and an
    unsigned HEARTBEAT counted even with --key --sign-state --ground-system: a host without the key received the
    thruster commands and, after the operator's DISARM, the all-off frames. Now only a valid signed message (with a
    key) or the first accepted sender (without one) is the peer: the stranger receives nothing, ever (also where
    its unsigned states are accepted and flown, the documented limit without --sign-state)."""
    keyed = mode != "no key"
    key = os.urandom(32) if keyed else None
    sign_state = mode == "key, signed states"
    d, tr, port = udp(key=key, sign_state=sign_state, allowed_senders={255})
    plant, ground, stranger = Peer(port), Peer(port), Peer(port)
    try:
        if keyed:
            ground.send(arm_packet(key=key))
        else:
            d._arm(True)
        for k in range(20):
            plant.send(state_packet(1000 + k, key=key if sign_state else None))
            time.sleep(0.002)
            # the stranger: a burst of unsigned heartbeats and unsigned states after every genuine state
            stranger.send(*[heartbeat_packet()] * 25, state_packet(10 ** 9 + k, sysid=2))
            tr.wait(0.03, threading.Event())  # everything read in arrival order (a poll alone stops after 5 ms)
            d.cycle()
        ground.send(arm_packet(arm=False, key=key))  # without a key the stranger could not be told apart anyway
        time.sleep(0.01)
        for _ in range(3):
            stranger.send(*[heartbeat_packet()] * 25)
            time.sleep(0.005)
            d.cycle()
        assert not d.armed
        to_stranger = stranger.received()
        assert to_stranger == [], f"the stranger received {len(to_stranger)} messages"
        to_plant = _thrust(plant.received()) + _thrust(ground.received())
        assert any(any(c != 0 for c in m.controls) for m in to_plant), "control: the policy did fire, at the plant"
    finally:
        for p in (plant, ground, stranger):
            p.close()


def test_an_operator_chosen_peer_gets_every_command_and_reply(udp):
    """--peer HOST:PORT: thruster commands and replies go there, whoever sends valid signed messages."""
    key = os.urandom(32)
    board = Peer(0)
    d, tr, port = udp(key=key, arm=True, peer=f"127.0.0.1:{board.addr[1]}")
    ground = Peer(port)
    try:
        ground.send(state_packet(1000))
        ground.send(arm_packet(key=key))
        time.sleep(0.01)
        d.cycle()
        assert _thrust(board.received()) and not ground.received()
    finally:
        board.close()
        ground.close()


# ---------------------------------------------------------------------------------------------- 3: UDP flood
FLOOD = r"""
import socket, sys, time
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic(); n = 0
while True:
    t = time.monotonic() - t0
    if t > seconds:
        break
    while n < rate * t:
        try:
            s.sendto(b"", ("127.0.0.1", port))
        except OSError:
            pass
        n += 1
print(n / max(time.monotonic() - t0, 1e-9))
"""


def flood(port: int, rate: float, seconds: float) -> subprocess.Popen:
    """Empty datagrams at ``rate`` per second for ``seconds`` (a bounded loop in another process)."""
    return subprocess.Popen([sys.executable, "-c", FLOOD, str(port), str(rate), str(seconds)],
                            stdout=subprocess.PIPE, text=True)


def _disarm_latencies(d, ground, key, tries: int, timeout_s: float) -> list[float]:
    """Send ``tries`` signed DISARMs (re-arming in between); for each, seconds until the daemon had disarmed
    (inf if it never did within ``timeout_s``)."""
    out = []
    for _ in range(tries):
        t_end = time.monotonic() + 2.0
        while not d.armed and time.monotonic() < t_end:  # re-arm (not what is measured): retried
            ground.send(arm_packet(key=key))
            time.sleep(0.05)
        assert d.armed, "could not re-arm"
        time.sleep(0.05)
        t_sent = time.monotonic()
        ground.send(arm_packet(arm=False, key=key))
        while d.armed and time.monotonic() - t_sent < timeout_s:
            time.sleep(0.001)
        out.append(time.monotonic() - t_sent if not d.armed else float("inf"))
    return out


def test_a_signed_disarm_acts_within_one_period_under_an_empty_datagram_flood(udp):
    """Attack 3: ~100 k empty datagrams/s filled the socket buffer (~270 datagrams) between two 5 Hz polls and the
    kernel dropped the operator's signed DISARM: 0 of 10 acted. The loop now reads the socket while it waits for
    its deadline (and has a large buffer), and acts on a command at once. Here 20 k/s (the bench goes to 100 k/s)."""
    key = os.urandom(32)
    d, tr, port = udp(key=key)
    ground = Peer(port)
    thread = threading.Thread(target=d.run, kwargs={"duration_s": 8.0}, daemon=True)
    thread.start()
    proc = flood(port, 20_000, 4.0)
    try:
        time.sleep(0.5)
        lat = _disarm_latencies(d, ground, key, 3, timeout_s=1.0)
        assert max(lat) <= d.wall_period_s, f"DISARM latencies {lat} s (period {d.wall_period_s} s)"
    finally:
        out, _ = proc.communicate(timeout=10)
        d.stop()
        thread.join(timeout=5)
        ground.close()
    assert float(out) > 10_000, "control: the flood ran"
    assert tr.counters["empty_datagrams"] > 0


def test_a_datagram_longer_than_the_batch_buffer_is_dropped_and_counted(udp):
    import hypergnc.links.mavlink as hm

    d, tr, port = udp(arm=True)
    peer = Peer(port)
    try:
        peer.send(state_packet(1000) + b"\0" * hm.BATCH_DATAGRAM_BYTES, state_packet(1001))
        time.sleep(0.01)
        d.cycle()
        assert d.state is not None and d.state.stamp == 1001
        assert tr.counters["datagrams_too_long"] == (1 if tr.endpoint._mmsg is not None else 0)
    finally:
        peer.close()


# ---------------------------------------------------------------------------------------------- 4: write failure
def test_a_replay_state_that_cannot_be_written_refuses_arm_but_never_the_disarm(udp, tmp_path):
    """Attack 4: with KEY.state unwritable (here: a folder at its temporary path) the save raised before the
    command acted and the whole poll was discarded: thrust went on after three signed DISARMs. Now a DISARM is
    never held by a save, and an ARM is refused, loudly, while saving fails."""
    key = os.urandom(32)
    state = tmp_path / "k.state"
    d, tr, port = udp(key=key, signing_state_path=state, new_key=True)
    ground = Peer(port)
    try:
        ground.send(state_packet(1000), arm_packet(key=key))
        time.sleep(0.01)
        d.cycle()
        assert d.armed and state.is_file()
        (tmp_path / "k.state.tmp").mkdir()  # every save fails from now on
        ground.send(state_packet(1001))
        time.sleep(0.01)
        assert np.any(d.cycle() != 0), "control: armed and firing"
        ground.send(arm_packet(arm=False, key=key))
        time.sleep(0.01)
        d.cycle()
        assert not d.armed, "the signed DISARM acts although the replay state cannot be saved"
        ground.send(arm_packet(key=key), state_packet(1002))
        time.sleep(0.01)
        d.cycle()
        assert not d.armed and d.counters["arms_refused"] == 1
        assert any("ARM refused" in e and "cannot be saved" in e for _, e in d.events)
    finally:
        ground.close()


# ---------------------------------------------------------------------------------------------- 6, 9: lost state
def _an_arm_captured_then_the_state_deleted(udp, tmp_path):
    """A keyed daemon's first run: the operator's ARM acts (and is captured); the daemon stops; KEY.state is
    deleted. (key, state path, the captured ARM, the ground's socket)."""
    key = os.urandom(32)
    state = tmp_path / "k.state"
    d, tr, port = udp(key=key, signing_state_path=state, new_key=True)
    ground = Peer(port)
    captured = arm_packet(key=key)
    ground.send(captured)
    time.sleep(0.01)
    d.cycle()
    assert d.armed and state.is_file()
    tr.close()
    state.unlink()
    return key, state, captured, ground


@pytest.mark.parametrize("damage", ["deleted", "{}", '{"tx_timestamp": 0, "streams": {}}', "1e999",
                                    '{"tx_timestamp": 1e999}', "folder"])
def test_a_lost_replay_state_refuses_arm_and_says_why(udp, tmp_path, damage):
    """Attacks 6 and 9: deleting or resetting KEY.state reopened replay of a captured signed ARM (< 1 min old),
    and 1e999 or a folder there crashed the start with a traceback. Now the daemon starts, warns why, and refuses
    every ARM until restarted with --new-key; a captured ARM is refused in any case (signed before the start)."""
    key, state, captured, ground = _an_arm_captured_then_the_state_deleted(udp, tmp_path)
    if damage == "folder":
        state.mkdir()
    elif damage != "deleted":
        state.write_text(damage)
    d2, tr2, port2 = udp(key=key, signing_state_path=state)
    ground2 = Peer(port2)
    try:
        ground2.send(captured)
        time.sleep(0.01)
        d2.cycle()
        assert not d2.armed, "the captured ARM replayed"
        assert any("ARM refused" in w for w in tr2.warnings)
        ground2.send(arm_packet(key=key))  # even a fresh genuine one: the state cannot be trusted
        time.sleep(0.01)
        d2.cycle()
        assert not d2.armed and d2.counters["arms_refused"] == 1
    finally:
        ground.close()
        ground2.close()


def test_new_key_starts_a_fresh_replay_state_and_the_capture_is_still_refused(udp, tmp_path):
    key, state, captured, ground = _an_arm_captured_then_the_state_deleted(udp, tmp_path)
    d2, tr2, port2 = udp(key=key, signing_state_path=state, new_key=True)
    ground2 = Peer(port2)
    try:
        ground2.send(captured)
        time.sleep(0.01)
        d2.cycle()
        assert not d2.armed and "before this daemon started" in tr2.last_error
        ground2.send(arm_packet(key=key))
        time.sleep(0.01)
        d2.cycle()
        assert d2.armed
    finally:
        ground.close()
        ground2.close()


# ---------------------------------------------------------------------------------------------- CAN
class CanBus:
    """A keyed daemon on a fresh virtual CAN channel, and the other nodes: the operator's ground station, an
    attacker and a state source, all sending from one bus handle."""

    def __init__(self, policy, tmp_path, key=b"k" * 32, rate_hz=None) -> None:
        import can

        from hypergnc.links import can as hcan

        self.hcan = hcan
        self.channel = f"round3-{os.getpid()}-{id(self)}"
        self.node = can.Bus(channel=self.channel, interface="virtual")
        self.key = key
        self.tr = hcan.CanTransport(3, True, channel=self.channel, key=key)
        self.daemon = Daemon(policy, self.tr, DOCK, DaemonCfg(rate_hz=rate_hz))
        self.ground = hcan.GroundStation(key, hcan.CommandCounter(tmp_path / "ground.counter"), self.node)
        self.seq = 0
        self.daemon.cycle()  # the loop's first challenge goes out

    def send(self, frames, cycle=True) -> None:
        import can

        for can_id, data in frames:
            self.node.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        if cycle:
            time.sleep(0.01)
            self.daemon.cycle()

    def signed(self, command):
        while (msg := self.node.recv(timeout=0.0)) is not None:
            self.ground.hear(msg)
        return self.ground.frames(command)

    def state_frames(self, seq=None):
        if seq is None:
            self.seq = (self.seq + 1) & 0xFF
            seq = self.seq
        return self.hcan.encode_state([1.4, -0.6, 0.0], [np.cos(1.0), 0, 0, np.sin(1.0)], [0, 0, 0], [0, 0, 0], seq)

    def close(self) -> None:
        self.tr.close()
        self.node.shutdown()


@pytest.fixture
def canbus(policy, tmp_path):
    pytest.importorskip("can")
    made = []

    def make(**kw):
        made.append(CanBus(policy, tmp_path, **kw))
        return made[-1]

    yield make
    for b in made:
        b.close()


@pytest.mark.parametrize("variant", ["interleaved", "suppressed"])
def test_a_captured_can_command_does_not_act_later(canbus, variant):
    """Attack 2: on seeing the operator's ARM 0x130 a node sent its own 0x130 before the operator's 0x131; the daemon
    paired the genuine authenticator with the wrong command, the genuine pair was never consumed, and replayed
    later it armed the robot (counter-only freshness: the attacker chose *when*). Now the authenticator pairs with
    the newest waiting command it verifies for (the operator's command acts at once), and it is made under the
    loop's challenge, good for 2 * CHALLENGE_PERIOD_S at most: a capture replayed later is refused."""
    b = canbus()
    h = b.hcan
    arm = b.signed(h.CMD_ARM)
    if variant == "interleaved":
        b.send([arm[0], (h.ID_COMMAND, h.encode_command(h.CMD_DISARM)), arm[1]])
        assert b.daemon.armed, "the operator's ARM was paired with the attacker's frame and lost"
        b.send(b.signed(h.CMD_DISARM))
    # "suppressed": the attacker destroyed the 0x131 on the bus (error frames) and kept a copy: nothing arrived
    assert not b.daemon.armed
    time.sleep(2 * h.CHALLENGE_PERIOD_S + 0.1)
    for _ in range(2):
        b.daemon.cycle()
    b.send(arm)  # the replay, at a moment of the attacker's choosing
    assert not b.daemon.armed, "a captured ARM acted after its window"
    b.send(b.signed(h.CMD_ARM))
    assert b.daemon.armed, "control: the operator's fresh ARM acts"


def test_forged_challenges_do_not_mislead_the_ground_station(canbus):
    b = canbus()
    h = b.hcan
    b.send([(h.ID_CHALLENGE, h.seal(h.ID_CHALLENGE, b"\x01\x02\x03\x04" + b"\x00\x00\x00"))], cycle=False)
    b.send(b.signed(h.CMD_ARM))
    assert b.daemon.armed


def _flooder(b, pairs_per_s: float, stop: threading.Event) -> threading.Thread:
    """Bogus command + authenticator pairs (valid CRC, random MAC: ARMs and DISARMs) at ``pairs_per_s``."""
    import can

    h = b.hcan
    bus = can.Bus(channel=b.channel, interface="virtual")

    def run():
        k = 0
        t0 = time.monotonic()
        try:
            while not stop.is_set() and time.monotonic() - t0 < 20:
                k += 1
                cmd = h.CMD_ARM if k % 2 else h.CMD_DISARM
                for cid, data in ((h.ID_COMMAND, h.encode_command(cmd)),
                                  (h.ID_COMMAND_AUTH, h.seal(h.ID_COMMAND_AUTH, (k & 0xFFFFFF).to_bytes(3, "little")
                                                             + os.urandom(4)))):
                    bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
                wait = t0 + k / pairs_per_s - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
        finally:
            bus.shutdown()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_an_authenticated_can_disarm_acts_within_one_period_under_an_authenticator_flood(canbus):
    """Attack 3 (CAN): bogus 0x130 + 0x131 pairs used up the global 20/s verification budget and 5 authenticated
    DISARMs were ignored. A DISARM's authenticator is now always verified (the budget bounds ARM guessing only),
    and the loop reads the bus while it waits. Flood: 400 pairs/s, 10 % of a 1 Mbit/s bus."""
    b = canbus()
    h = b.hcan
    stop = threading.Event()
    thread = threading.Thread(target=b.daemon.run, kwargs={"duration_s": 10.0}, daemon=True)
    thread.start()
    flood = _flooder(b, 400, stop)
    lat = []
    try:
        time.sleep(0.5)
        for _ in range(3):
            b.daemon._arm(True)  # arming is not what is measured (the flood may well block an ARM)
            time.sleep(0.1)
            frames = b.signed(h.CMD_DISARM)
            t_sent = time.monotonic()
            b.send(frames, cycle=False)
            while b.daemon.armed and time.monotonic() - t_sent < 1.0:
                time.sleep(0.001)
            lat.append(time.monotonic() - t_sent if not b.daemon.armed else float("inf"))
    finally:
        stop.set()
        flood.join(timeout=5)
        b.daemon.stop()
        thread.join(timeout=5)
    assert max(lat) <= b.daemon.wall_period_s, f"DISARM latencies {lat} s"
    assert b.tr.counters["commands_rejected"] > 100, "control: the flood reached the loop"


def test_a_can_state_backlog_is_aged_by_bus_arrival_and_old_seqs_are_dropped(canbus):
    """Attack 5 (CAN): states were stamped when the loop read them: after a stall a backlog 1.7-2.3 s old was flown
    for cycles. Now a state is as old as its first frame's bus time, and a seq not ahead of the newest is dropped."""
    b = canbus()
    b.daemon._arm(True)
    b.send(b.state_frames())
    assert np.any(b.daemon.cycle() != 0), "control: a fresh state fires"
    b.send(b.state_frames(), cycle=False)
    time.sleep(b.daemon.cfg.stale_periods * b.daemon.wall_period_s + 0.2)  # the loop stalls
    cmd = b.daemon.cycle()
    assert b.daemon.state.stamp == b.seq, "the backlog was read"
    assert not np.any(cmd != 0) and b.daemon.safe_reason == "no fresh state"
    b.send(b.state_frames())
    newest = b.seq
    b.send(b.state_frames(seq=(newest - 1) & 0xFF))
    assert b.daemon.state.stamp == newest and b.tr.counters["old_states_dropped"] == 1


# ---------------------------------------------------------------------------------------------- ROS 2
@pytest.fixture
def ros2(policy):
    """make(key=...) -> (daemon, transport, plant with the key, stranger without): one fresh loopback DDS domain."""
    pytest.importorskip("cyclonedds")
    import uuid

    from hypergnc.hil.ros2_plant import Ros2PlantLink
    from hypergnc.links.ros2 import Ros2Transport

    made = []

    def make(key=None, rate_hz=None):
        domain = 100 + uuid.uuid4().int % 100
        ns = f"r3_{uuid.uuid4().hex[:8]}"
        tr = Ros2Transport(3, 8, domain, ns, localhost=True, key=key)
        plant = Ros2PlantLink(8, domain, ns, key=key)
        stranger = Ros2PlantLink(8, domain, ns)
        made.extend((tr, plant, stranger))
        d = Daemon(policy, tr, DOCK, DaemonCfg(rate_hz=rate_hz))
        # discovery: until the daemon hears the plant's odometry
        t0 = time.monotonic()
        while d.state is None and time.monotonic() - t0 < 5:
            plant.send_odometry([1.4, -0.6], yaw_quat(2.0), [0, 0], [0])
            time.sleep(0.05)
            d.cycle()
        assert d.state is not None, "DDS discovery"
        return d, tr, plant, stranger

    yield make
    for x in made:
        x.close()


def _cycles(d, plant, n, odom=True):
    for _ in range(n):
        if odom:
            plant.send_odometry([1.4, -0.6], yaw_quat(2.0), [0, 0], [0])
        time.sleep(0.03)
        plant.poll(time.monotonic())
        d.cycle()


def test_ros2_with_a_key_only_authenticated_commands_act_and_a_capture_dies(ros2):
    """Attack 8: any DDS participant on the domain armed and steered the robot. With --key only /NS/command lines
    authenticated under the daemon's challenge act; the plain topics are not read, and a captured command is
    refused after its window (and after a restart: new challenges)."""
    key = os.urandom(32)
    d, tr, plant, stranger = ros2(key=key)
    stranger.arm()  # the plain /NS/arm topic
    stranger.io.writers["mission"].write(stranger.m.Float32MultiArray(data=[0.9, 0.9, 0.0, 0.9, 0.0, 1.0]))
    _cycles(d, plant, 10)
    assert not d.armed and not any("mission switch" in e for _, e in d.events)
    stranger.io.writers["command"].write(stranger.m.String("hgnc1 1 00 arm " + "0" * 32))  # a guessed MAC
    _cycles(d, plant, 5)
    assert not d.armed and "bad authenticator" in tr.last_error
    captured = None
    for _ in range(20):
        plant.poll(time.monotonic())
        captured = plant.command("arm")
        if captured:
            break
        _cycles(d, plant, 1)
    _cycles(d, plant, 10)
    assert d.armed, "control: the operator's authenticated ARM acts"
    plant.command("disarm")
    _cycles(d, plant, 10)
    assert not d.armed
    from hypergnc.links.ros2 import command_text

    held = command_text(key, plant.counter + 100, plant.nonce, "arm")  # made now, suppressed, never delivered
    time.sleep(1.1)
    stranger.io.writers["command"].write(stranger.m.String(captured))  # the replay of a heard command, later
    _cycles(d, plant, 10)
    assert not d.armed and "replayed" in tr.last_error
    stranger.io.writers["command"].write(stranger.m.String(held))  # the held-back capture, later
    _cycles(d, plant, 10)
    assert not d.armed and "expired" in tr.last_error


def test_ros2_odometry_is_aged_by_reception_and_header_stamp_and_kept_in_order(ros2):
    """Attack 5 (ROS 2): odometry stamped an hour ago was flown; a state was as old as when the loop took it, not
    when it arrived; and there was no order check."""
    d, tr, plant, stranger = ros2()
    d._arm(True)
    _cycles(d, plant, 3)
    assert np.any(d.cycle() != 0), "control: fresh odometry fires"
    stranger.send_odometry([1.4, -0.6], yaw_quat(2.0), [0, 0], [0], t_wall=time.time() - 3600)
    time.sleep(0.2)
    assert not np.any(d.cycle() != 0) and "old" in (d.safe_reason or ""), d.safe_reason
    _cycles(d, plant, 3)
    now = time.time()
    plant.send_odometry([1.4, -0.6], yaw_quat(2.0), [0, 0], [0], t_wall=now)
    plant.send_odometry([0.0, 0.0], yaw_quat(0.0), [0, 0], [0], t_wall=now - 0.05)  # older: dropped
    time.sleep(0.2)
    d.cycle()
    assert tr.counters["old_states_dropped"] >= 1 and d.state.pos_w[0] == pytest.approx(1.4)
    # a backlog: taken from DDS only after the loop stalled; its reception time makes it stale
    plant.send_odometry([1.4, -0.6], yaw_quat(2.0), [0, 0], [0])
    time.sleep(d.cfg.stale_periods * d.wall_period_s + 0.2)
    assert not np.any(d.cycle() != 0) and d.safe_reason is not None


def test_ros2_huge_mission_messages_do_not_stall_the_loop(ros2):
    """Attack 8: eight 1 M-float /mission messages stalled the loop 1-1.9 s and tripped the watchdog. Samples over
    MAX_SAMPLE_BYTES are dropped by DDS before anything decodes them."""
    d, tr, plant, stranger = ros2()
    thread = threading.Thread(target=d.run, kwargs={"duration_s": 3.0}, daemon=True)
    thread.start()
    time.sleep(0.5)
    big = stranger.m.Float32MultiArray(data=[0.5] * 1_000_000)
    for _ in range(8):
        try:
            stranger.io.writers["mission"].write(big)
        except Exception:  # noqa: BLE001 - refused by the domain's size limit on this side too
            pass
    thread.join(timeout=10)
    # The attack held a cycle 1-1.9 s (5-9 periods); a loaded machine may preempt one for a period (100 ms seen
    # beside two trainings), never for three.
    assert d.counters["watchdog_trips"] == 0 and d.counters["cycle_slips"] <= 2, d.counters
    assert max(d.work_us) < 3 * d.wall_period_s * 1e6, f"a cycle worked {max(d.work_us) / 1e3:.0f} ms"


# ---------------------------------------------------------------------------------------------- the outside review
# An independent attack on the round-3 daemon, from outside its process, found five more ways through; each test
# below fails on the code it attacked.
def _ros2_armed(d, plant):
    for _ in range(20):
        plant.poll(time.monotonic())
        if plant.command("arm"):
            break
        _cycles(d, plant, 1)
    _cycles(d, plant, 10)
    assert d.armed, "control: the operator's authenticated ARM acts"


def test_a_poll_parses_a_batchs_leftovers_within_its_budget(udp, monkeypatch):
    """recvmmsg reads a batch of datagrams in one call; the ones left over from it were parsed by the next poll
    without a look at the clock (8 KB random datagrams at 100/s: one poll took 265 ms against its 5 ms budget, the
    watchdog tripped, the DISARM waited seconds). A poll now stops at its budget wherever its datagrams came from."""
    import hypergnc.links.mavlink as hm

    d, tr, port = udp(arm=True)
    if tr.endpoint._mmsg is None:
        pytest.skip("no recvmmsg here: no batches")
    parsed = []
    real = tr._parse_datagram
    monkeypatch.setattr(tr, "_parse_datagram", lambda data: parsed.append(len(data)) or real(data))
    rng = np.random.default_rng(7)
    peer = Peer(port)
    try:
        peer.send(*[rng.integers(0, 256, 8000, dtype=np.uint8).tobytes() for _ in range(20)])
        time.sleep(0.05)
        monkeypatch.setattr(hm, "POLL_BUDGET_S", -1.0)  # spent at once: one datagram per poll
        for k in range(1, 4):
            tr.poll()
            assert len(parsed) == k, f"after poll {k}: {len(parsed)} datagrams parsed"
    finally:
        peer.close()


def test_random_datagrams_never_reach_the_parser_and_the_disarm_behind_them_acts(udp, monkeypatch):
    """pymavlink's robust parser scanned each random 8 KB datagram byte by byte in Python (~10 ms each): 1,500 a
    second and the signed DISARM never acted. Frames are now found by their headers (O(1) each) and only the
    messages the link acts on are decoded; the operator's DISARM in the same flood acts at once."""
    key = os.urandom(32)
    d, tr, port = udp(key=key)
    parsers = []
    real = tr._new_parser
    monkeypatch.setattr(tr, "_new_parser", lambda: parsers.append(1) or real())
    ground = Peer(port)
    rng = np.random.default_rng(11)
    try:
        ground.send(arm_packet(key=key))
        assert _cycle_until(d, lambda: d.armed), "control: the signed ARM acts"
        n0 = len(parsers)
        junk = [rng.integers(0, 256, 8000, dtype=np.uint8).tobytes() for _ in range(50)]
        ground.send(*junk[:25], arm_packet(arm=False, key=key), *junk[25:])
        assert _cycle_until(d, lambda: not d.armed), "the signed DISARM behind the junk must act"
        _cycle_until(d, lambda: tr.counters["frames_rejected"] >= 50)  # the junk after it: read, rejected
        assert tr.counters["frames_rejected"] >= 50
        # the old code ran the parser on every datagram, some several times (>= 51 here); now only a header that
        # names a message the link acts on, with a frame that fits, is decoded (a few in 50 random 8 KB datagrams)
        assert len(parsers) - n0 <= 15, f"{len(parsers) - n0} parser runs for 50 junk datagrams and one DISARM"
    finally:
        ground.close()


def test_a_rolled_back_replay_state_does_not_reopen_replay(udp, tmp_path):
    """The replay state file rolled back to an older sealed copy (no clock change): an ARM captured before two
    restarts armed the daemon, because the 'not before this daemon started' floor applied to new streams only."""
    import shutil

    key = os.urandom(32)
    state = tmp_path / "k.state"
    d, tr, port = udp(key=key, signing_state_path=state, new_key=True)
    ground = Peer(port)
    try:
        ground.send(arm_packet(key=key))
        assert _cycle_until(d, lambda: d.armed)
        shutil.copy(state, tmp_path / "old.state")  # the attacker's copy of the file
        ground.send(arm_packet(arm=False, key=key))
        assert _cycle_until(d, lambda: not d.armed)
        captured = arm_packet(key=key)  # the operator's next ARM, captured
        ground.send(captured)
        assert _cycle_until(d, lambda: d.armed)
        tr.close()
        shutil.copy(tmp_path / "old.state", state)  # rolled back: the capture is newer than its stream's entry
        d2, tr2, port2 = udp(key=key, signing_state_path=state)
        ground2 = Peer(port2)
        ground2.send(captured)
        _cycle_until(d2, lambda: d2.armed, n=10)
        assert not d2.armed and "before this daemon started" in tr2.last_error
        ground2.send(arm_packet(key=key))
        assert _cycle_until(d2, lambda: d2.armed), "control: a fresh signed ARM acts on the rolled-back file"
        ground2.close()
    finally:
        ground.close()


def test_ros2_a_junk_command_flood_does_not_evict_the_disarm(ros2):
    """A keyless participant writing junk to /NS/command pushed the operator's DISARM out of the reader's 32-deep
    history before the loop verified it (1,000 junk/s: 4 of 4 DISARMs lost). Commands are now taken as they arrive
    and only authentic ones are queued."""
    key = os.urandom(32)
    d, tr, plant, stranger = ros2(key=key)
    _ros2_armed(d, plant)
    plant.command("disarm")
    for i in range(200):
        stranger.io.writers["command"].write(stranger.m.String(f"hgnc1 {i} 00 arm {'0' * 32}"))
    _cycles(d, plant, 10)
    assert not d.armed, "the DISARM was evicted by the flood"
    assert tr.counters["commands_rejected"] >= 1


def test_ros2_a_disarm_sent_during_a_loop_stall_acts(ros2):
    """A DISARM sent while the loop stalled for 2 s was verified after the stall, found 'expired' and dropped. A
    command is now judged by when it arrived, and a stop under any recent nonce."""
    key = os.urandom(32)
    d, tr, plant, stranger = ros2(key=key)
    _ros2_armed(d, plant)
    plant.command("disarm")
    time.sleep(2.0)  # the loop stalls: no cycle, no new challenge
    _cycles(d, plant, 5)
    assert not d.armed


def test_can_a_disarm_sent_during_a_loop_stall_acts(canbus):
    b = canbus()
    h = b.hcan
    b.send(b.signed(h.CMD_ARM))
    assert b.daemon.armed, "control"
    b.send(b.signed(h.CMD_DISARM), cycle=False)
    time.sleep(2 * h.CHALLENGE_PERIOD_S + 1.0)  # the loop stalls past the window an ARM would have
    for _ in range(3):
        b.daemon.cycle()
    assert not b.daemon.armed


def test_mission_file_with_yaml_aliases_is_refused(tmp_path):
    """365 bytes of nested YAML aliases (~10^9 shared elements) hung the daemon's start: the phase parser's error
    message expanded them."""
    from hypergnc.runtime.mission import MissionError, load_mission_file

    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]" for k in range(1, 10)]
    lines.append("phases: [*a9]")
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MissionError, match="aliases"):
        load_mission_file(path)


def test_a_deeply_nested_replay_state_refuses_arm_instead_of_crashing(tmp_path):
    from hypergnc.links.mavlink import SigningState

    state = tmp_path / "k.state"
    state.write_text("[" * 100_000)
    s = SigningState(state, os.urandom(32))
    assert "unreadable" in s.lost and s.arm_refusal()


def test_the_replay_state_is_never_written_through_a_planted_link(tmp_path):
    from hypergnc.links.mavlink import SigningState

    victim = tmp_path / "victim"
    victim.write_text("precious")
    state = tmp_path / "k.state"
    (tmp_path / "k.state.tmp").symlink_to(victim)
    s = SigningState(state, os.urandom(32), new_key=True)
    assert s.accept(0, 255, 1, s.start + 1)[0]
    s.save()
    assert victim.read_text() == "precious" and state.is_file() and not state.is_symlink()


def test_a_packed_datagram_of_other_messages_does_not_hide_the_command_behind_them(udp):
    """A sender that packs several messages in one datagram (PX4 does): frames the link does not act on are passed
    over by their declared length, so magic bytes inside their payloads are never taken for junk (twenty HEARTBEATs
    with 0xFDFDFDFD in a field used to spend the datagram's skips and drop the DISARM behind them)."""
    key = os.urandom(32)
    d, tr, port = udp(key=key)
    ground = Peer(port)
    try:
        ground.send(arm_packet(key=key))
        assert _cycle_until(d, lambda: d.armed), "control: the signed ARM acts"
        beats = b"".join(encode(lambda m: m.heartbeat_send(6, 8, 0, 0xFDFDFDFD, 0), sysid=255, compid=190)
                         for _ in range(20))
        ground.send(beats + arm_packet(arm=False, key=key))
        assert _cycle_until(d, lambda: not d.armed), "the DISARM behind the packed HEARTBEATs must act"
    finally:
        ground.close()


# ---------------------------------------------------------------------------------------------- px4/NED outside review
# An outside attack on the px4 link (`run --px4`) and MAVLink NED odometry, from another process on loopback DDS.
_UNDECODABLE_SENDER = r"""
import sys, time
from cyclonedds._clayer import ddspy_write
from hypergnc.links import ros2_msgs as m
from hypergnc.links.ros2 import Endpoints, command_text, decode_challenge, participant
domain, ns, key = int(sys.argv[1]), sys.argv[2], bytes.fromhex(sys.argv[3])
io = Endpoints(participant(domain, True), ns, reads={"challenge": m.String}, writes={"command": m.String})
nonce, t0 = None, time.monotonic()
while nonce is None and time.monotonic() - t0 < 20:
    for s in io.take("challenge", 100):
        nonce = decode_challenge(key, s.data)
    time.sleep(0.02)
time.sleep(1.0)  # the command writer matched
w = io.writers["command"]
junk = b"\x00\x01\x00\x00\x08\x00\x00\x00\xff\xfe\xfd\xfc\xfb\xfa\xf9\x00"  # a String of invalid UTF-8
for _ in range(100):
    ddspy_write(w._ref, junk)
w.write(m.String(command_text(key, 1, nonce, "disarm")))
for _ in range(100):
    ddspy_write(w._ref, junk)
print("queued", flush=True)
sys.stdin.readline()  # the listener is back
ddspy_write(w._ref, junk)
time.sleep(0.5)
print("sent")
"""


def test_px4_an_undecodable_command_sample_does_not_take_the_disarm_with_it():
    """Another process wrote /NS/command samples the reader cannot decode (a String of invalid UTF-8 in a valid
    CDR frame) around the operator's authenticated DISARM. cyclonedds decodes a batch after taking it, so one bad
    sample raised for the whole batch and the DISARM taken with it was lost (from another process, with the loop
    busy in Python: 7 of 20 DISARMs). Here the listener is held back while the samples arrive (it fell behind) so
    they are taken as one batch. Each sample is now decoded on its own; the junk is counted."""
    pytest.importorskip("cyclonedds")
    import uuid

    from hypergnc.links.ros2 import Ros2Transport
    from hypergnc.runtime.transport import ArmRequest

    key = os.urandom(32)
    domain, ns = 100 + uuid.uuid4().int % 100, f"x4_{uuid.uuid4().hex[:8]}"
    tr = Ros2Transport(3, 8, domain, ns, localhost=True, key=key, px4=True, px4_namespace=f"px4_{ns}")
    reader = tr.io.readers["command"]
    listener = reader.get_listener()
    reader.set_listener(None)  # the listener behind: what arrives waits in the reader
    sender = subprocess.Popen([sys.executable, "-c", _UNDECODABLE_SENDER, str(domain), ns, key.hex()],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    events = []
    try:
        t0 = time.monotonic()
        threading.Thread(target=lambda: events.append(sender.stdout.readline()), daemon=True).start()
        while not events and time.monotonic() - t0 < 30:
            tr.poll()  # publishes the challenge the sender waits for
            time.sleep(0.05)
        line = events.pop() if events else ""
        assert line.startswith("queued"), line
        time.sleep(0.5)
        reader.set_listener(listener)
        sender.stdin.write("go\n")
        sender.stdin.flush()
        out = sender.communicate(timeout=20)[0]
        time.sleep(0.2)
        events = tr.poll()
    finally:
        if sender.poll() is None:
            sender.kill()
        tr.close()
    assert "sent" in out, out
    assert any(isinstance(e, ArmRequest) and not e.arm for e in events), "the DISARM was lost with the junk"
    assert tr.counters["commands_rejected"] >= 200


def _ned_odometry(time_usec, quality):
    from hypergnc.links.mavlink import MAV_FRAME_LOCAL_NED

    return encode(lambda m: m.odometry_send(int(time_usec), MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, 0.6, -1.4, 0.0,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [float("nan")] * 21,
                                            [float("nan")] * 21, 0, 0, quality), sysid=2, compid=1)


def test_odometry_whose_source_says_it_has_failed_is_not_flown(udp):
    """MAVLink ODOMETRY's quality -1 means "odometry has failed" (a VIO camera that lost track sends it with its last
    pose); the daemon flew it as any other state, from a plant on UDP loopback. It is now refused and counted; the
    same packet with quality 100, or 0 (unknown, what a sender without the field gives), is flown."""
    d, tr, port = udp(arm=True)
    peer = Peer(port)
    try:
        peer.send(_ned_odometry(1000, 100))
        assert _cycle_until(d, lambda: d.counters["states"] == 1), "control: a good NED state is flown"
        assert _thrust(peer.received()), "control: the good state is flown"
        peer.send(_ned_odometry(2000, -1))
        assert _cycle_until(d, lambda: tr.counters["frames_rejected"] == 1), "the failed odometry was taken"
        assert d.counters["states"] == 1 and "failed" in tr.last_error
        peer.send(_ned_odometry(3000, 0))
        assert _cycle_until(d, lambda: d.counters["states"] == 2)
    finally:
        peer.close()


def test_px4_vehicle_odometry_whose_estimator_says_it_has_failed_is_not_flown():
    """px4_msgs/VehicleOdometry carries MAVLink's quality (PX4 copies ODOMETRY's into it): -1 is a failed estimate,
    refused over DDS as on MAVLink; the same sample with quality 0 is flown."""
    pytest.importorskip("cyclonedds")
    from hypergnc.hil.rig import px4_pair
    from hypergnc.runtime import Policy
    from hypergnc.runtime.transport import StateSample

    tr, plant = px4_pair(Policy.load(FP).spec)
    try:
        got = []
        for quality in (-1, 0):
            t0 = time.monotonic()
            seen = tr.counters["frames_rejected"] + tr.counters["states"]
            while tr.counters["frames_rejected"] + tr.counters["states"] == seen and time.monotonic() - t0 < 5:
                plant.send_vehicle_odometry([0.1, 0.2, 0.0], [1.0, 0, 0, 0], [0, 0, 0], [0, 0, 0], quality=quality)
                time.sleep(0.05)
                got += [e for e in tr.poll() if isinstance(e, StateSample)]
            if quality < 0:
                assert not got and tr.counters["frames_rejected"] >= 1 and "failed" in tr.last_error, tr.last_error
        assert got, "control: quality 0 is flown"
    finally:
        tr.close()
        plant.close()


def test_a_frozen_stamp_is_not_flown_again_after_the_resync_time(udp):
    """A source whose stamp froze (PX4's timestamp_sample stuck at 2^64 - 1, a duplicated or replayed last sample)
    sent the same stamp again and again: dropped as not newer, but after 1 s without an accepted state "any stamp
    resyncs" took it again, and the daemon flew it as fresh for three periods of every second. The newest accepted
    stamp itself never resyncs now; another stamp (here an older one, a restarted source) still does."""
    d, tr, port = udp(arm=True)
    peer = Peer(port)
    frozen = 2 ** 64 - 1
    try:
        peer.send(_ned_odometry(frozen, 100))
        assert _cycle_until(d, lambda: d.counters["states"] == 1), "control: the first sample is flown"
        time.sleep(1.2)  # past the 1 s resync time
        peer.send(_ned_odometry(frozen, 100))
        assert _cycle_until(d, lambda: tr.counters["old_states_dropped"] == 1), "the same sample was taken again"
        assert d.counters["states"] == 1
        time.sleep(1.2)
        peer.send(_ned_odometry(5000, 100))
        assert _cycle_until(d, lambda: d.counters["states"] == 2), "control: another stamp resyncs"
    finally:
        peer.close()
